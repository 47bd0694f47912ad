"""Checkpoint I/O: round trip, atomic writes, refusing foreign or mismatching checkpoints."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from ego3rt.config.loader import from_dict
from ego3rt.config.schema import Config
from ego3rt.errors import UserError
from ego3rt.train import checkpoint as ckpt


def _save(run: Path, step: int, value: float, **kwargs) -> Path:
    cfg = from_dict(Config, {"train": {"epochs": 3}})
    model = {"w": torch.full((2, 3), value), "b": torch.arange(3.0)}
    model["tied"] = model["w"]  # shared storage, which safetensors refuses unless copied
    state = {"step": step, "optimizer": {"state": {0: {"exp_avg": torch.ones(2)}}, "param_groups": [{"lr": 1e-3}]},
             "rng": [ckpt.capture_rng()]}
    return ckpt.save_checkpoint(run, model, state, cfg, step=step, epoch=0, **kwargs)


def test_round_trip_and_pointers(tmp_path: Path) -> None:
    _save(tmp_path, 5, 1.0, best=True, metrics={"nds": 0.3})
    path = _save(tmp_path, 10, 2.0)
    cfg, state = ckpt.load_checkpoint(tmp_path, prefer="last")
    assert state["path"] == path and state["step"] == 10 and cfg.train.epochs == 3
    assert torch.equal(state["model"]["w"], torch.full((2, 3), 2.0))
    assert torch.equal(state["model"]["tied"], state["model"]["w"])
    assert torch.equal(state["train"]["optimizer"]["state"][0]["exp_avg"], torch.ones(2))
    _, best = ckpt.load_checkpoint(tmp_path)  # a run directory means its best checkpoint
    assert best["step"] == 5 and best["metrics"] == {"nds": 0.3}


def test_pruning_keeps_best_and_recent(tmp_path: Path) -> None:
    _save(tmp_path, 1, 0.0, best=True)
    for step in range(2, 6):
        _save(tmp_path, step, 0.0, keep=2)
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["step_00000001", "step_00000004", "step_00000005"]


def test_crash_mid_save_leaves_previous_loadable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    _save(tmp_path, 1, 1.0)
    real_write = ckpt._fsync_write

    def disk_full(path, data):
        if Path(path).name == ckpt.STATE:
            Path(path).write_bytes(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(path, data)

    monkeypatch.setattr(ckpt, "_fsync_write", disk_full)
    with pytest.raises(UserError, match=r"step_00000002: cannot save the checkpoint \(No space left on device\)"):
        _save(tmp_path, 2, 2.0)
    monkeypatch.undo()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_00000001"]  # no debris
    _, state = ckpt.load_checkpoint(tmp_path / "last")
    assert state["step"] == 1 and torch.equal(state["model"]["w"], torch.full((2, 3), 1.0))
    (tmp_path / "checkpoints" / ".tmp-step_00000002-123").mkdir()  # left by a process killed mid-save
    _save(tmp_path, 2, 2.0)  # the next save cleans the debris
    assert not list((tmp_path / "checkpoints").glob(".tmp-*"))


def test_foreign_checkpoints_are_refused(tmp_path: Path) -> None:
    torch.save({"state_dict": {}}, tmp_path / "model.pth")
    with pytest.raises(UserError, match="not an ego3rt checkpoint"):
        ckpt.load_checkpoint(tmp_path / "model.pth")
    with pytest.raises(UserError, match="not an ego3rt checkpoint"):
        ckpt.load_checkpoint(tmp_path)
    folder = _save(tmp_path / "run", 1, 0.0)
    (folder / ckpt.MARKER).write_text(json.dumps({"format": "mmdet3d"}))
    with pytest.raises(UserError, match="not an ego3rt checkpoint"):
        ckpt.load_checkpoint(folder)
    with pytest.raises(UserError, match="not found"):
        ckpt.load_checkpoint(tmp_path / "nowhere")


class _Boom:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def _forge(folder: Path, name: str, data: bytes) -> None:
    """Replace a tensor file and its checksum in the marker, as someone handing out a crafted checkpoint would."""
    import hashlib

    (folder / name).write_bytes(data)
    marker = json.loads((folder / ckpt.MARKER).read_text())
    marker["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    (folder / ckpt.MARKER).write_text(json.dumps(marker))


def test_pickled_code_in_state_is_not_executed(tmp_path: Path) -> None:
    import io

    folder = _save(tmp_path, 1, 0.0)
    buffer = io.BytesIO()
    torch.save({"evil": _Boom()}, buffer)
    _forge(folder, ckpt.STATE, buffer.getvalue())
    with pytest.raises(UserError, match="unreadable training state") as info:
        ckpt.load_checkpoint(folder)
    assert "weights_only" not in str(info.value) and "\n" not in str(info.value)  # no advice to run the payload
    _, state = ckpt.load_checkpoint(folder, with_train_state=False)  # the weights alone still load
    assert "w" in state["model"]


def test_config_mismatch_names_the_keys() -> None:
    a = from_dict(Config, {"train": {"lr": 1e-3, "workers": 0}})
    b = from_dict(Config, {"train": {"lr": 2e-3, "workers": 4, "accumulate": 2}})
    assert ckpt.config_differences(a, b) == ["train.accumulate", "train.lr"]  # workers may differ
    with pytest.raises(UserError, match=r"train\.accumulate: 1 here, 2 in the checkpoint; train\.lr"):
        ckpt.check_config_matches(a, b, Path("ckpt"))
    ckpt.check_config_matches(a, a, Path("ckpt"))


def test_rng_round_trip() -> None:
    import random

    import numpy as np

    state = ckpt.capture_rng()
    first = (torch.rand(3), np.random.rand(2), random.random())
    ckpt.restore_rng(state)
    again = (torch.rand(3), np.random.rand(2), random.random())
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1]) and first[2] == again[2]
