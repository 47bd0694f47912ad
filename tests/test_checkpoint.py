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
    _save(tmp_path, 1, 1.0)

    def crash(obj, path, *args, **kwargs):
        Path(path).write_bytes(b"half a fi")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", crash)
    with pytest.raises(OSError):
        _save(tmp_path, 2, 2.0)
    monkeypatch.undo()
    _, state = ckpt.load_checkpoint(tmp_path / "last")
    assert state["step"] == 1 and torch.equal(state["model"]["w"], torch.full((2, 3), 1.0))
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


def test_pickled_code_in_state_is_not_executed(tmp_path: Path) -> None:
    folder = _save(tmp_path, 1, 0.0)
    torch.save({"evil": _Boom()}, folder / ckpt.STATE)
    with pytest.raises(UserError, match="unreadable training state"):
        ckpt.load_checkpoint(folder)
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
