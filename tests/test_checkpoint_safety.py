"""Checkpoints that cannot mislead: pointer files, checksums, finite weights, weights that fit, file modes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from ego3rt.errors import UserError
from ego3rt.train import checkpoint as ckpt
from ego3rt.train.pointers import read_pointer, resolve_checkpoint
from ego3rt.train.weights import load_weights
from tests.test_checkpoint import _forge, _save


def test_pointers_are_plain_files_naming_the_checkpoint(tmp_path: Path) -> None:
    _save(tmp_path, 1, 1.0, best=True)
    path = _save(tmp_path, 2, 2.0)
    for name, step in (("last", 2), ("best", 1)):
        pointer = tmp_path / name
        assert pointer.is_file() and not pointer.is_symlink()
        assert pointer.read_text() == f"checkpoints/step_{step:08d}\n"
    assert read_pointer(tmp_path, "last") == path
    assert resolve_checkpoint(tmp_path / "last") == path.resolve()  # a pointer file can be passed as a checkpoint


def test_removed_or_dangling_last_falls_back_to_the_newest_checkpoint(tmp_path: Path) -> None:
    import shutil

    _save(tmp_path, 1, 1.0)
    second = _save(tmp_path, 2, 2.0)
    third = _save(tmp_path, 3, 3.0, keep=3)
    shutil.rmtree(third)  # `last` now dangles
    with pytest.warns(UserWarning, match="does not name a complete checkpoint; using the newest one"):
        _, state = ckpt.load_for_resume(tmp_path)
    assert state["path"] == second and state["step"] == 2
    (tmp_path / "last").unlink()
    assert ckpt.load_checkpoint(tmp_path, prefer="last")[1]["step"] == 2
    assert ckpt.load_checkpoint(tmp_path / "last")[1]["step"] == 2  # RUN/last itself is gone: still the newest


def test_legacy_symlink_pointers_are_read(tmp_path: Path) -> None:
    path = _save(tmp_path, 1, 1.0)
    (tmp_path / "last").unlink()
    os.symlink("checkpoints/step_00000001", tmp_path / "last")
    assert read_pointer(tmp_path, "last") == path
    assert ckpt.load_checkpoint(tmp_path / "last")[1]["step"] == 1
    _save(tmp_path, 2, 2.0)  # replaced by a pointer file
    assert not (tmp_path / "last").is_symlink() and read_pointer(tmp_path, "last").name == "step_00000002"


def test_random_bytes_in_the_weights_are_refused(tmp_path: Path) -> None:
    folder = _save(tmp_path, 1, 1.0)
    data = bytearray((folder / ckpt.WEIGHTS).read_bytes())
    data[-8:] = os.urandom(8)  # the header still parses: only the checksum tells
    (folder / ckpt.WEIGHTS).write_bytes(bytes(data))
    with pytest.raises(UserError, match=r"model\.safetensors: corrupted \(its sha256 or size differs"):
        ckpt.load_checkpoint(folder, with_train_state=False)
    other = _save(tmp_path, 2, 1.0)
    state = (other / ckpt.STATE).read_bytes()
    (other / ckpt.STATE).write_bytes(state[:-1] + bytes([state[-1] ^ 1]))
    assert ckpt.load_checkpoint(other, with_train_state=False)[1]["step"] == 2  # evaluation needs the weights only
    with pytest.raises(UserError, match=r"state\.pt: corrupted"):
        ckpt.load_checkpoint(other)


def test_non_finite_weights_are_refused_even_with_a_matching_checksum(tmp_path: Path) -> None:
    from safetensors.torch import save

    folder = _save(tmp_path, 1, 1.0)
    _forge(folder, ckpt.WEIGHTS, save({"w": torch.tensor([1.0, float("nan")]), "b": torch.zeros(3)}))
    with pytest.raises(UserError, match=r"weight w holds NaN or infinite values"):
        ckpt.load_checkpoint(folder, with_train_state=False)


def test_resume_passes_over_a_corrupted_newest_checkpoint(tmp_path: Path) -> None:
    _save(tmp_path, 1, 1.0)
    newest = _save(tmp_path, 2, 2.0)
    (newest / ckpt.WEIGHTS).write_bytes(b"\0" * 100)
    with pytest.warns(UserWarning, match=r"resuming from .*step_00000001: 1 newer checkpoint\(s\) do not load"):
        _, state = ckpt.load_for_resume(tmp_path)
    assert state["step"] == 1


def test_checkpoints_of_version_1_without_checksums_still_load(tmp_path: Path) -> None:
    folder = _save(tmp_path, 1, 1.0)
    marker = json.loads((folder / ckpt.MARKER).read_text())
    del marker["files"], marker["evaluation"]
    marker["version"] = 1
    (folder / ckpt.MARKER).write_text(json.dumps(marker))
    _, state = ckpt.load_checkpoint(folder)
    assert state["step"] == 1 and state["evaluation"] == "none"
    marker["version"] = 2
    (folder / ckpt.MARKER).write_text(json.dumps(marker))
    with pytest.raises(UserError, match="has no checksums"):
        ckpt.load_checkpoint(folder)


def test_record_evaluation_updates_marker_and_best(tmp_path: Path) -> None:
    folder = _save(tmp_path, 1, 1.0, evaluation="pending")
    assert ckpt.load_checkpoint(folder)[1]["evaluation"] == "pending" and not (tmp_path / "best").exists()
    ckpt.record_evaluation(tmp_path, folder, {"nds": 0.5}, best=True, best_score=0.5)
    _, state = ckpt.load_checkpoint(tmp_path)
    assert state["path"] == folder and state["metrics"] == {"nds": 0.5} and state["evaluation"] == "done"
    assert state["best_score"] == 0.5


def test_files_get_the_umask_mode(tmp_path: Path) -> None:
    from ego3rt.eval.results import write_json

    old = os.umask(0o027)
    try:
        folder = _save(tmp_path, 1, 1.0)
        results = write_json(tmp_path / "results.json", {"a": 1})
    finally:
        os.umask(old)
    for path in (folder / ckpt.WEIGHTS, folder / ckpt.STATE, folder / ckpt.MARKER, tmp_path / "last", results):
        assert path.stat().st_mode & 0o777 == 0o640, path


def test_weights_that_do_not_fit_name_keys_and_shapes() -> None:
    model = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.Linear(3, 2))
    weights = {k: v.clone() for k, v in model.state_dict().items()}
    weights["0.weight"] = torch.zeros(5, 4)
    weights["extra.bias"] = torch.zeros(1)
    del weights["1.bias"]
    with pytest.raises(UserError) as info:
        load_weights(model, weights, "ckpt")
    message = str(info.value)
    assert message.startswith("ckpt: weights do not fit the model of the config: 1 shape(s) differ: "
                              "0.weight is (5, 4) in the checkpoint, (3, 4) in the model")
    assert "1 weight(s) the model lacks: extra.bias" in message and "missing from the checkpoint: 1.bias" in message
    assert "\n" not in message
    fitting = {k: v for k, v in model.state_dict().items() if k != "1.bias"}
    assert load_weights(model, fitting, "ckpt", allow_missing=True) == ["1.bias"]


def test_save_into_an_unwritable_run_directory_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match=r"file/checkpoints/step_00000001: cannot save the checkpoint \(Not a directory\)"):
        _save(tmp_path / "file", 1, 1.0)


def test_a_checkpoint_renamed_into_place_before_the_pointer_moved_is_the_last(tmp_path: Path) -> None:
    from ego3rt.train.pointers import write_pointer

    first = _save(tmp_path, 1, 1.0)
    _save(tmp_path, 2, 2.0)
    write_pointer(tmp_path, "last", first)  # as if killed between the rename and the pointer update
    assert ckpt.load_for_resume(tmp_path)[1]["step"] == 2
    assert ckpt.load_checkpoint(tmp_path / "last")[1]["step"] == 2
