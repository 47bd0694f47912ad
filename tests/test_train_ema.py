"""The moving average of the weights (train.ema_decay): the maths against a plain loop, what a run saves and evaluates, exact resume."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from ego3rt.config.loader import from_dict
from ego3rt.config.schema import Config
from ego3rt.errors import UserError
from ego3rt.train.checkpoint import load_checkpoint
from ego3rt.train.ema import WeightAverage, warmed_decay
from ego3rt.train.loop import train
from tests.test_train_loop import CFG, ROOT, _crash_after
from tests.test_train_standin import StandIn, dataset, standin_config, standin_parts


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), nn.ReLU(), nn.Conv2d(4, 2, 1))


def test_average_equals_a_plain_loop_over_parameters_and_buffers() -> None:
    model, decay = _net(), 0.9
    average = WeightAverage(model, decay)
    reference: dict[str, torch.Tensor] | None = None
    optimiser = torch.optim.SGD(model.parameters(), lr=0.1)
    for step in range(12):
        x = torch.randn(2, 3, 6, 6)
        optimiser.zero_grad()
        model(x).square().mean().backward()
        optimiser.step()
        average.update(model)
        live = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if reference is None:
            reference = live  # the first update copies
        else:
            d = min(decay, (1 + step) / (10 + step))  # `step` updates came before this one
            reference = {k: (d * reference[k] + (1 - d) * v if v.is_floating_point() else v) for k, v in live.items()}
    got = average.module.state_dict()
    assert got.keys() == reference.keys() and average.updates == 12
    for key, value in reference.items():
        torch.testing.assert_close(got[key], value, rtol=1e-6, atol=1e-7, msg=key)
    assert got["1.num_batches_tracked"].item() == 12  # an integer buffer is the live one's
    assert not torch.equal(got["0.weight"], model[0].weight)  # an average, not a copy
    assert all(not p.requires_grad for p in average.module.parameters())


def test_warm_up_forgets_the_start() -> None:
    assert warmed_decay(0.999, 0) == pytest.approx(0.1)
    assert warmed_decay(0.999, 90) == pytest.approx(0.91)
    assert warmed_decay(0.99, 10_000) == 0.99


@pytest.mark.parametrize("value", [1.0, -0.1, float("nan")])
def test_decay_out_of_range_is_refused_at_load(value: float) -> None:
    with pytest.raises(UserError, match=r"'train\.ema_decay': expected a (number in \[0, 1\)|finite number)"):
        from_dict(Config, {"train": {"ema_decay": value}})


def test_run_saves_and_evaluates_the_average_and_resumes_exactly(tmp_path: Path) -> None:
    cfg = standin_config(**CFG, ema_decay=0.8)
    train(cfg, tmp_path / "straight", parts=standin_parts())
    with pytest.raises(RuntimeError, match="killed"):  # killed during step 7; the last checkpoint is step 6
        train(cfg, tmp_path / "resumed", parts=standin_parts(losses_fn=_crash_after(13)))
    train(cfg, tmp_path / "resumed", resume=True, parts=standin_parts())
    _, a = load_checkpoint(tmp_path / "straight" / "last")
    _, b = load_checkpoint(tmp_path / "resumed" / "last")
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
        assert torch.equal(a["train"]["live_model"][key], b["train"]["live_model"][key]), key
    assert a["step"] == b["step"] == 12  # the average's count: one update per step (a wrong count on resume
    # would change the warm-up's decays, and with them the averaged weights compared above)
    # The weights file holds the average, the training state the live weights, and they differ.
    assert not torch.equal(a["model"]["head.3.weight"], a["train"]["live_model"]["head.3.weight"])
    # The evaluation recorded in the marker is the average's.
    model = StandIn(0.0)
    model.load_state_dict(a["model"])
    x, y = dataset("val").tensors
    with torch.no_grad():
        assert a["metrics"]["neg_mse"] == pytest.approx(-((model.eval()(x) - y) ** 2).mean().item(), rel=1e-6)
    # Without the average the same seed trains the same live weights: the average changes nothing of the training.
    train(standin_config(**CFG), tmp_path / "plain", parts=standin_parts())
    _, plain = load_checkpoint(tmp_path / "plain" / "last")
    assert all(torch.equal(plain["model"][k], a["train"]["live_model"][k]) for k in plain["model"])
    assert "live_model" not in plain["train"]


def test_resume_with_another_decay_is_refused(tmp_path: Path) -> None:
    train(standin_config(epochs=1, ema_decay=0.8), tmp_path, parts=standin_parts())
    with pytest.raises(UserError, match=r"train\.ema_decay: 0\.9 here, 0\.8 in the checkpoint"):
        train(standin_config(epochs=1, ema_decay=0.9), tmp_path, resume=True, parts=standin_parts())



@pytest.mark.slow
def test_torchrun_two_processes_average_as_one_with_accumulation(tmp_path: Path) -> None:
    """Each rank averages the same DDP weights: 2 ranks x 1 sample == 1 process x 2 micro-batches, average and live."""
    script = str(ROOT / "tests" / "test_train_standin.py")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    two = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", script,
           str(tmp_path / "two"), "epochs=2", "accumulate=1", "ema_decay=0.8"]
    one = [sys.executable, script, str(tmp_path / "one"), "epochs=2", "accumulate=2", "ema_decay=0.8"]
    for command in (two, one):
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr[-2000:]
    _, a = load_checkpoint(tmp_path / "two" / "last")
    _, b = load_checkpoint(tmp_path / "one" / "last")
    assert a["step"] == b["step"] == 8
    for key in a["model"]:
        assert torch.allclose(a["model"][key], b["model"][key], atol=1e-5), key
        assert torch.allclose(a["train"]["live_model"][key], b["train"]["live_model"][key], atol=1e-5), key
    assert not torch.equal(a["model"]["head.3.weight"], a["train"]["live_model"]["head.3.weight"])
