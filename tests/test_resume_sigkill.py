"""`ego3rt train` killed with SIGKILL mid-run, then `--resume`: bit-identical to the uninterrupted run, for 0, 1 and 2 workers, in fp32 and (on a CPU with bf16 units) bf16.

A synthetic world with 5 training samples, batch 2 (2 steps per epoch, one sample left out, so
the shuffle matters), 6 steps over 3 epochs, random crops, photometric distortion and the BEV
augmentation on, a checkpoint after every step. Each run is a real `python -m ego3rt train`
process; the interrupted one is killed as soon as the checkpoint of step 3 (mid epoch 1) is
complete, so it resumes from step 3 or 4. Tensors are compared, not files (the safetensors header
orders its metadata differently from run to run).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ego3rt.precision import cpu_bf16_features
from ego3rt.train.checkpoint import load_checkpoint
from tests.train_helpers import start_until_checkpoint

pytestmark = pytest.mark.slow

STEPS = 6
SETTINGS = ["data.cameras=[CAM_FRONT, CAM_BACK]", "data.resize_hw=[64, 96]", "data.crop_hw=[56, 88]",
            "data.random_crop=true", "data.photometric=true", "train.augment.enabled=true", "model.seg_head=true",
            "train.mode=joint", "train.batch_size=2", f"train.max_steps={STEPS}", "train.checkpoint_every=1",
            "train.keep_checkpoints=10", "train.eval_every=0", "train.progress=false", "train.log_every=1",
            "train.warmup_steps=2", "train.precision=fp32"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ego3rt.synth import generate, load_synth_config

    root = tmp_path_factory.mktemp("sigkill") / "world"
    cfg = load_synth_config("tiny", ["scenes=2", "val_scenes=1", "samples_per_scene=5", "image_size=[96, 54]"])
    generate(root, cfg)
    return root


def _command(world: Path, out: Path, workers: int, *extra: str) -> list[str]:
    sets = [a for item in [*SETTINGS, f"train.workers={workers}"] for a in ("--set", item)]
    return [sys.executable, "-m", "ego3rt", "train", "--config", "tiny", "--data", str(world), "--out", str(out),
            *sets, *extra]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}


def _train(world: Path, out: Path, workers: int, *extra: str) -> None:
    done = subprocess.run(_command(world, out, workers, *extra), env=_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


def _kill_after_step(world: Path, out: Path, workers: int, step: int, *extra: str) -> None:
    """Start training and SIGKILL the whole process group once checkpoint ``step`` is complete."""
    process = start_until_checkpoint(_command(world, out, workers, *extra), _env(), out, step, timeout=600)
    os.killpg(process.pid, signal.SIGKILL)  # the loader workers too, as when a machine goes down
    process.wait()
    process.stderr.close()


def _tensors(run: Path) -> dict[str, torch.Tensor]:
    """Every tensor of the final checkpoint: weights and the optimiser's state."""
    _, state = load_checkpoint(run, prefer="last")
    assert state["step"] == STEPS
    optimizer = state["train"]["optimizer"]["state"]
    flat = {f"model.{k}": v for k, v in state["model"].items()}
    flat.update({f"optimizer.{i}.{k}": v for i, entry in optimizer.items() for k, v in entry.items() if torch.is_tensor(v)})
    return flat


def _identical(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> list[str]:
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


@pytest.fixture(scope="module")
def straight(world: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict[str, torch.Tensor]]:
    runs = tmp_path_factory.mktemp("straight")
    out = {}
    for workers in (0, 1, 2):
        _train(world, runs / f"w{workers}", workers)
        out[workers] = _tensors(runs / f"w{workers}")
    return out


def test_zero_one_and_two_workers_give_identical_weights(straight) -> None:
    assert _identical(straight[0], straight[1]) == []
    assert _identical(straight[0], straight[2]) == []


@pytest.mark.parametrize("workers", [0, 1, 2])
def test_sigkill_then_resume_is_bit_identical(world: Path, straight, tmp_path: Path, workers: int) -> None:
    run = tmp_path / "run"
    _kill_after_step(world, run, workers, step=3)
    _, state = load_checkpoint(run, prefer="last", with_train_state=False)
    assert 3 <= state["step"] < STEPS  # killed mid-run, in epoch 1 (or at the start of epoch 2)
    _train(world, run, workers, "--resume")
    assert _identical(straight[0], _tensors(run)) == []
    assert not list((run / "checkpoints").glob(".tmp-*"))


@pytest.mark.skipif(not cpu_bf16_features(), reason="this CPU has no bf16 units (precision auto is fp32 here)")
def test_bf16_is_bit_identical_for_any_workers_and_after_a_sigkill(world: Path, straight, tmp_path: Path) -> None:
    """bf16, the default on a CPU with bf16 units: at a fixed thread count, reproducible like fp32."""
    bf16 = ("--set", "train.precision=bf16")
    _train(world, tmp_path / "w0", 0, *bf16)
    reference = _tensors(tmp_path / "w0")
    assert _identical(straight[0], reference) != []  # bf16 really ran: not the fp32 weights
    _train(world, tmp_path / "w2", 2, *bf16)
    assert _identical(reference, _tensors(tmp_path / "w2")) == []
    run = tmp_path / "killed"
    _kill_after_step(world, run, 2, 3, *bf16)
    _train(world, run, 2, "--resume", *bf16)
    assert _identical(reference, _tensors(run)) == []
