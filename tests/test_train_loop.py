"""The training loop on the stand-in: exact resume, NaN stop, refusals, best checkpoint, logs, torchrun."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ego3rt.errors import UserError
from ego3rt.train.checkpoint import load_checkpoint
from ego3rt.train.logging import read_log
from ego3rt.train.loop import train
from tests.test_train_standin import losses, standin_config, standin_parts, weights

ROOT = Path(__file__).resolve().parents[1]
# 8 samples, batch 1, 2 micro-batches per step: 4 steps per epoch, 12 in all; checkpoints every 3.
CFG = dict(epochs=3, accumulate=2, checkpoint_every=3)


def _crash_after(calls: int):
    count = {"n": 0}

    def crashing(model, batch, device, cfg):
        count["n"] += 1
        if count["n"] > calls:
            raise RuntimeError("killed")
        return losses(model, batch, device, cfg)

    return crashing


def _train_records(run: Path) -> list[dict]:
    return read_log(run / "log.jsonl")


def test_resume_gives_identical_weights(tmp_path: Path) -> None:
    cfg = standin_config(**CFG)
    straight = train(cfg, tmp_path / "straight", parts=standin_parts())
    # Killed during step 7 (mid epoch 2; the last checkpoint is step 6), then resumed.
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path / "resumed", parts=standin_parts(losses_fn=_crash_after(13)))
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 6
    resumed = train(cfg, tmp_path / "resumed", resume=True, parts=standin_parts())
    a, b = weights(tmp_path / "straight" / "last"), weights(tmp_path / "resumed" / "last")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 12
    assert straight.name == resumed.name  # the same best step
    # The log reads as one run: same records, same values (except the measured speed).
    def strip(records):
        return [{k: v for k, v in r.items() if k != "samples_per_s"} for r in records]
    assert strip(_train_records(tmp_path / "straight")) == strip(_train_records(tmp_path / "resumed"))


def test_resume_from_epoch_boundary(tmp_path: Path) -> None:
    cfg = standin_config(epochs=2, accumulate=1)  # 8 steps per epoch, checkpoint at each epoch end only
    train(cfg, tmp_path / "straight", parts=standin_parts())
    with pytest.raises(RuntimeError):
        train(cfg, tmp_path / "resumed", parts=standin_parts(losses_fn=_crash_after(11)))
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 8
    train(cfg, tmp_path / "resumed", resume=True, parts=standin_parts())
    a, b = weights(tmp_path / "straight" / "last"), weights(tmp_path / "resumed" / "last")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_fractional_epochs_are_that_many_steps_and_resume_exactly(tmp_path: Path) -> None:
    """epochs=2.75 at 4 steps per epoch: 11 steps, the same run as max_steps=11, ending within its third epoch."""
    by_epochs = standin_config(epochs=2.75, accumulate=2, checkpoint_every=3)
    train(by_epochs, tmp_path / "epochs", parts=standin_parts())
    train(standin_config(epochs=1, max_steps=11, accumulate=2, checkpoint_every=3), tmp_path / "steps", parts=standin_parts())
    a, b = weights(tmp_path / "epochs" / "last"), weights(tmp_path / "steps" / "last")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert load_checkpoint(tmp_path / "epochs" / "last")[1]["step"] == 11
    # Killed during step 10 of the short last epoch (last checkpoint: step 9), then resumed to the same weights.
    with pytest.raises(RuntimeError, match="killed"):
        train(by_epochs, tmp_path / "resumed", parts=standin_parts(losses_fn=_crash_after(19)))
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 9
    train(by_epochs, tmp_path / "resumed", resume=True, parts=standin_parts())
    c = weights(tmp_path / "resumed" / "last")
    assert all(torch.equal(a[k], c[k]) for k in a)


@pytest.mark.parametrize("first, then", [(torch.bfloat16, None), (None, torch.bfloat16), (None, None)])
def test_resuming_in_another_precision_warns(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, recwarn, first, then) -> None:
    """train.precision=auto started on a machine with bf16 and resumed on one without (or back): one warning."""
    import ego3rt.train.loop as loop

    cfg = standin_config(**CFG, precision="auto")
    monkeypatch.setattr(loop, "autocast_dtype", lambda *args: first)
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path / "run", parts=standin_parts(losses_fn=_crash_after(13)))
    monkeypatch.setattr(loop, "autocast_dtype", lambda *args: then)
    recwarn.clear()
    train(cfg, tmp_path / "run", resume=True, parts=standin_parts())
    said = [str(w.message) for w in recwarn if "resumes in" in str(w.message)]
    names = {torch.bfloat16: "bf16", None: "fp32"}
    if first == then:
        assert said == []
    else:
        assert len(said) == 1 and f"trained in {names[first]}, resumes in {names[then]} here (train.precision=auto)" in said[0]
    assert load_checkpoint(tmp_path / "run" / "last")[1]["train"]["precision"] == names[then]


def test_nan_loss_stops_naming_the_step_and_keeps_last_good(tmp_path: Path) -> None:
    def nan_at_step_5(model, batch, device, cfg, count={"n": 0}):
        count["n"] += 1
        named = losses(model, batch, device, cfg)
        if count["n"] == 9:  # first micro-batch of step 5
            named["mse"] = named["mse"] * float("nan")
        return named

    cfg = standin_config(**CFG)
    with pytest.raises(UserError, match=r"step 5: loss is not finite \(.*mse=nan.*last good checkpoint is .*step_00000004"):
        train(cfg, tmp_path, parts=standin_parts(losses_fn=nan_at_step_5))
    _, state = load_checkpoint(tmp_path / "last")
    assert state["step"] == 4 and all(torch.isfinite(v).all() for v in state["model"].values())


def test_refusals(tmp_path: Path) -> None:
    cfg = standin_config(epochs=1)
    with pytest.raises(UserError, match="nothing to resume"):
        train(cfg, tmp_path, resume=True, parts=standin_parts())
    train(cfg, tmp_path, parts=standin_parts())
    with pytest.raises(UserError, match="already holds a run"):
        train(cfg, tmp_path, parts=standin_parts())
    with pytest.raises(UserError, match=r"config does not match the checkpoint: train\.lr: 0\.02 here, 0\.01"):
        train(standin_config(epochs=1, lr=2e-2), tmp_path, resume=True, parts=standin_parts())
    train(standin_config(epochs=1, workers=1), tmp_path, resume=True, parts=standin_parts())  # finished: no-op
    import ego3rt.precision

    ego3rt.precision.cpu_bf16_features.cache_clear()
    with pytest.MonkeyPatch.context() as patch:  # a CPU without bf16 units
        patch.setattr(ego3rt.precision.torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)  # absent from torch 2.4
        patch.setattr(ego3rt.precision.torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
        with pytest.raises(UserError, match="train.precision: bf16 needs a CPU with AMX-BF16 or AVX512-BF16"):
            train(standin_config(epochs=1, precision="bf16", device="cpu"), tmp_path / "b", parts=standin_parts())
    ego3rt.precision.cpu_bf16_features.cache_clear()


def test_best_checkpoint_and_log_records(tmp_path: Path) -> None:
    cfg = standin_config(epochs=4, eval_every=1)
    best = train(cfg, tmp_path, parts=standin_parts())
    records = read_log(tmp_path / "log.jsonl")
    evals = [r for r in records if r["kind"] == "eval"]
    steps = [r for r in records if r["kind"] == "train"]
    assert [r["epoch"] for r in evals] == [0, 1, 2, 3]
    top = max(evals, key=lambda r: r["neg_mse"])
    _, state = load_checkpoint(best)
    assert state["step"] == top["step"] and state["metrics"]["neg_mse"] == pytest.approx(top["neg_mse"])
    assert [r["step"] for r in steps] == list(range(1, 33))
    assert {"step", "epoch", "lr", "loss", "mse", "l1", "grad_norm", "samples_per_s"} <= set(steps[0])
    assert steps[0]["loss"] == pytest.approx(steps[0]["mse"] + steps[0]["l1"])
    assert steps[0]["lr"] == pytest.approx(1e-2 / 3)  # the lr the first step used: warm-up from 1/3
    assert steps[-1]["lr"] < steps[3]["lr"]
    assert (tmp_path / "tensorboard").is_dir()


def test_torchrun_two_gloo_processes_match_one_with_accumulation(tmp_path: Path) -> None:
    """DDP over 2 ranks x 1 sample == 1 process x 2 micro-batches of 1 (same samples per step)."""
    script = str(ROOT / "tests" / "test_train_standin.py")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    two = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", script,
           str(tmp_path / "two"), "epochs=2", "accumulate=1"]
    one = [sys.executable, script, str(tmp_path / "one"), "epochs=2", "accumulate=2"]
    for command in (two, one):
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
    a, b = weights(tmp_path / "two" / "last"), weights(tmp_path / "one" / "last")
    assert load_checkpoint(tmp_path / "two" / "last")[1]["step"] == 8
    assert all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)
    logged = [[r["loss"] for r in read_log(tmp_path / run / "log.jsonl") if r["kind"] == "train"] for run in ("two", "one")]
    assert len(logged[0]) == 8 and logged[0] == pytest.approx(logged[1], rel=1e-5)  # rank-averaged losses
