"""`torchrun --nproc_per_node=2` (gloo, CPU) as a cluster job runs it: a cold index, evaluation every epoch,
SIGKILL and `--resume` giving the uninterrupted run's weights bit for bit, a required index that is missing.

A synthetic world with 5 training samples (2 ranks x batch 1: 2 steps per epoch, one sample left
out), 6 steps over 3 epochs, each epoch's checkpoint evaluated (inference sharded over both
ranks, the devkit on rank 0), random crops, photometric distortion and the BEV augmentation on.
The interrupted run loses both ranks (and torchrun) to SIGKILL right after the checkpoint of
step 3, in the middle of epoch 1, so its resumption skips a draw at the sampler.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ego3rt.train.checkpoint import load_checkpoint
from ego3rt.train.logging import read_log
from tests.test_resume_sigkill import SETTINGS as SINGLE_SETTINGS
from tests.test_resume_sigkill import _identical, _tensors
from tests.train_helpers import start_until_checkpoint

pytestmark = pytest.mark.slow

SETTINGS = [s for s in SINGLE_SETTINGS if not s.startswith(("train.batch_size", "train.eval_every"))] + \
    ["train.batch_size=1", "train.eval_every=1", "train.workers=0", "eval.batch_size=2"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ego3rt.synth import generate, load_synth_config

    root = tmp_path_factory.mktemp("dist") / "world"
    generate(root, load_synth_config("tiny", ["scenes=2", "val_scenes=1", "samples_per_scene=5", "image_size=[96, 54]"]))
    return root


def _command(world: Path, out: Path, cache: Path, *extra: str) -> list[str]:
    sets = [a for item in [*SETTINGS, f"data.cache_dir={cache}"] for a in ("--set", item)]
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "ego3rt", "train",
            "--config", "tiny", "--data", str(world), "--out", str(out), *sets, *extra]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}


def _run(command: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(command, env=_env(), capture_output=True, text=True, timeout=900)


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _kill_after_step(command: list[str], run: Path, step: int) -> None:
    """Start torchrun and SIGKILL both ranks (each its own session, with its loader workers), then torchrun."""
    process = start_until_checkpoint(command, _env(), run, step, timeout=900)
    for worker in _children(process.pid):
        try:
            os.killpg(worker, signal.SIGKILL)  # torchrun starts every rank in a session of its own
        except ProcessLookupError:
            pass
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    process.stderr.close()


@pytest.fixture(scope="module")
def straight(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("straight")
    done = _run(_command(world, runs / "run", runs / "cache"))
    assert done.returncode == 0, done.stderr[-3000:]
    return runs


def test_two_processes_evaluate_every_epoch_from_a_cold_index(straight: Path) -> None:
    run = straight / "run"
    evaluations = sorted((run / "eval").glob("step_*/metrics.json"))
    assert [p.parent.name for p in evaluations] == ["step_00000002", "step_00000004", "step_00000006"]
    for path in evaluations:
        metrics = json.loads(path.read_text())
        assert metrics["detection"]["num_samples"] == 5 and "mIoU" in metrics["segmentation"]  # every val sample, once
    records = read_log(run / "log.jsonl")
    assert [r["step"] for r in records if r["kind"] == "eval"] == [2, 4, 6]
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2, 3, 4, 5, 6]
    cache = sorted(p.name for p in (straight / "cache").iterdir())
    assert len(cache) == 2 and all(name.startswith("v1.0-synth_synth_") for name in cache)  # built once each, nothing else


def test_sigkill_both_ranks_then_resume_is_bit_identical(world: Path, straight: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    _kill_after_step(_command(world, run, tmp_path / "cache"), run, step=3)
    _, state = load_checkpoint(run, prefer="last", with_train_state=False)
    assert 3 <= state["step"] < 6
    done = _run(_command(world, run, tmp_path / "cache", "--resume"))
    assert done.returncode == 0, done.stderr[-3000:]
    assert _identical(_tensors(straight / "run"), _tensors(run)) == []
    assert [r["step"] for r in read_log(run / "log.jsonl") if r["kind"] == "train"] == [1, 2, 3, 4, 5, 6]


def test_a_required_index_that_is_missing_is_one_line_per_rank(world: Path, tmp_path: Path) -> None:
    done = _run(_command(world, tmp_path / "run", tmp_path / "cache", "--set", "data.index_required=true"))
    assert done.returncode != 0
    ours = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(ours) == 2 and len(set(ours)) == 1  # each rank's one line, the same (torchrun adds its own report)
    assert ours[0].startswith("error: data.index_required: no index of split 'synth_train'") and "ego3rt index" in ours[0]
    frames = [line for line in done.stderr.splitlines() if line.strip().startswith('File "')]
    assert not any("/ego3rt/" in line for line in frames)  # torchrun's own report only: no traceback of ours
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())
