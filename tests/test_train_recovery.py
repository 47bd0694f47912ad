"""The loop on the stand-in when things go wrong: a failing evaluation, a removed `last`, a reused folder, bad init weights."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from ego3rt.errors import UserError
from ego3rt.train.checkpoint import load_checkpoint, save_checkpoint
from ego3rt.train.logging import read_log
from ego3rt.train.loop import train
from tests.test_train_standin import evaluate, standin_config, standin_parts, weights

# 8 samples, batch 1: 8 steps per epoch; an evaluation after every epoch.
CFG = dict(epochs=3, eval_every=1)


def _strip(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "samples_per_s"} for r in records]


def _same_weights(a: Path, b: Path) -> bool:
    x, y = weights(a), weights(b)
    return x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)


def test_a_failing_evaluation_keeps_the_epoch_and_resume_evaluates_it(tmp_path: Path) -> None:
    cfg = standin_config(**CFG)
    straight = train(cfg, tmp_path / "straight", parts=standin_parts())
    calls = {"n": 0}

    def second_fails(model, cfg, info, run_dir, step):
        calls["n"] += 1
        if calls["n"] == 2:
            raise UserError("val: corrupt image")
        return evaluate(model, cfg, info, run_dir, step)

    with pytest.raises(UserError, match="val: corrupt image"):
        train(cfg, tmp_path / "resumed", parts=replace(standin_parts(), evaluate=second_fails))
    _, state = load_checkpoint(tmp_path / "resumed" / "last")
    assert state["step"] == 16 and state["evaluation"] == "pending"  # epoch 2's training is kept
    resumed = train(cfg, tmp_path / "resumed", resume=True, parts=standin_parts())
    assert _same_weights(tmp_path / "straight", tmp_path / "resumed")
    assert straight.name == resumed.name  # the same best step, with the re-run evaluation counted
    assert _strip(read_log(tmp_path / "straight" / "log.jsonl")) == _strip(read_log(tmp_path / "resumed" / "log.jsonl"))


def test_evaluation_settings_are_checked_before_the_first_step(tmp_path: Path) -> None:
    def no_val_split(cfg, info):
        raise UserError("data.val_split nope: not a split")

    with pytest.raises(UserError, match="data.val_split nope"):
        train(standin_config(**CFG), tmp_path, parts=replace(standin_parts(), check_evaluation=no_val_split))
    assert not (tmp_path / "checkpoints").exists() and not (tmp_path / "log.jsonl").exists()
    train(standin_config(epochs=1, eval_every=0), tmp_path, parts=replace(standin_parts(), check_evaluation=no_val_split))


def test_a_folder_holding_checkpoints_is_never_overwritten(tmp_path: Path) -> None:
    cfg = standin_config(epochs=2, eval_every=0)
    train(cfg, tmp_path, parts=standin_parts())
    (tmp_path / "last").unlink()  # as if someone removed the pointer
    log = (tmp_path / "log.jsonl").read_text()
    before = {p.name: (p / "model.safetensors").read_bytes() for p in (tmp_path / "checkpoints").iterdir()}
    with pytest.raises(UserError, match=r"already holds a run \(checkpoints/, log\.jsonl\); pass --resume"):
        train(cfg, tmp_path, parts=standin_parts())
    assert (tmp_path / "log.jsonl").read_text() == log
    assert {p.name: (p / "model.safetensors").read_bytes() for p in (tmp_path / "checkpoints").iterdir()} == before
    (tmp_path / "checkpoints" / "step_00000016" / "ego3rt.json").unlink()  # now incomplete: step 8 is the newest
    (tmp_path / "log.jsonl").unlink()
    with pytest.raises(UserError, match=r"already holds a run \(checkpoints/\)"):
        train(cfg, tmp_path, parts=standin_parts())


def test_resume_after_the_newest_checkpoint_was_deleted(tmp_path: Path) -> None:
    cfg = standin_config(epochs=3, eval_every=0, checkpoint_every=3, keep_checkpoints=3)
    train(cfg, tmp_path / "straight", parts=standin_parts())
    crashed = standin_parts(losses_fn=_crash_after(14))
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path / "resumed", parts=crashed)
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 12
    shutil.rmtree(tmp_path / "resumed" / "checkpoints" / "step_00000012")  # `last` dangles; step 9 is the newest
    with pytest.warns(UserWarning, match="does not name a complete checkpoint"):
        train(cfg, tmp_path / "resumed", resume=True, parts=standin_parts())
    assert _same_weights(tmp_path / "straight", tmp_path / "resumed")


def _crash_after(calls: int):
    from tests.test_train_standin import losses

    count = {"n": 0}

    def crashing(model, batch, device, cfg):
        count["n"] += 1
        if count["n"] > calls:
            raise RuntimeError("killed")
        return losses(model, batch, device, cfg)

    return crashing


def test_init_from_weights_of_other_shapes_names_them(tmp_path: Path) -> None:
    other = {"backbone.weight": torch.zeros(8, 4), "backbone.bias": torch.zeros(8)}
    source = save_checkpoint(tmp_path / "other", other, {}, standin_config(), step=1, epoch=0)
    with pytest.raises(UserError) as info:
        train(standin_config(epochs=1, init_from=str(source)), tmp_path / "run", parts=standin_parts())
    message = str(info.value)
    assert message.startswith(f"train.init_from: {source}: weights do not fit the model of the config: 2 shape(s) differ: ")
    assert "backbone.weight is (8, 4) in the checkpoint, (16, 4) in the model" in message and "\n" not in message
    with pytest.raises(UserError, match=r"train.init_from: .*nowhere: checkpoint not found"):
        train(standin_config(epochs=1, init_from=str(tmp_path / "nowhere")), tmp_path / "run2", parts=standin_parts())


def test_a_run_that_failed_before_its_first_checkpoint_can_be_started_again(tmp_path: Path) -> None:
    cfg = standin_config(epochs=1, eval_every=0)
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path, parts=standin_parts(losses_fn=_crash_after(3)))
    assert (tmp_path / "log.jsonl").is_file() and not (tmp_path / "checkpoints").exists()
    train(cfg, tmp_path, parts=standin_parts())
    assert load_checkpoint(tmp_path / "last")[1]["step"] == 8
