"""The training loop on the real model, data, losses and evaluation (tiny shapes, the hand-made world)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.train_helpers import crashing_at_step
import torch

from ego3rt.cli import main
from ego3rt.config import load_run_config
from ego3rt.train.checkpoint import load_checkpoint
from ego3rt.train.logging import read_log
from ego3rt.train.loop import seed_everything, train
from tests.test_data_world import OVERRIDES, make_world

# Smaller than the tiny preset: 16 x 16 BEV, 64 x 112 images, 3 cameras.
SMALL = [*OVERRIDES, "data.resize_hw=[64, 112]", "grid.det_resolution=2.0", "grid.seg_resolution=1.0",
         "train.workers=0", "train.progress=false", "train.log_every=1", "train.warmup_steps=2", "train.lr=1e-3",
         "train.min_lr=1e-4", "train.batch_size=1"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("handmade"))


def test_train_command_writes_checkpoint_and_log(world: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    args = ["train", "--config", "tiny", "--data", str(world), "--out", str(out),
            *sum((["--set", item] for item in SMALL if not item.startswith("data.version")), []),  # version guessed
            "--set", "train.max_steps=2",
            "--set", "train.eval_every=0"]
    assert main(args) == 0
    assert "checkpoint:" in capsys.readouterr().out
    cfg, state = load_checkpoint(out)
    assert state["step"] == 2 and cfg.train.max_steps == 2 and cfg.data.dataroot == str(world)
    assert cfg.data.version == "v1.0-handmade"
    records = [r for r in read_log(out / "log.jsonl") if r["kind"] == "train"]
    assert [r["step"] for r in records] == [1, 2]
    assert {"det.car.heatmap", "det.car.box", "loss", "lr", "samples_per_s"} <= set(records[0])
    from ego3rt.eval.model_io import load_trained_model  # what `ego3rt eval` does with it

    model, _, _ = load_trained_model(out, str(world), torch.device("cpu"))
    assert not model.training
    assert main([*args, "--resume", "--set", "train.lr=5e-4"]) == 2  # config differs from the checkpoint
    assert "train.lr: 0.0005 here, 0.001 in the checkpoint" in capsys.readouterr().err


def test_seg_frozen_stage_starts_from_detection_and_trains_the_segmentation_head_only(world: Path, tmp_path: Path) -> None:
    base = [*SMALL, f"data.dataroot={world}", "train.max_steps=1", "train.eval_every=0"]
    detection = train(load_run_config("tiny", [*base, "model.seg_head=false", "train.mode=det"]), tmp_path / "det")
    cfg = load_run_config("tiny", [*base, "model.seg_head=true", "train.mode=seg_frozen", f"train.init_from={detection}"])
    trained = load_checkpoint(train(cfg, tmp_path / "seg"))[1]["model"]
    initial = load_checkpoint(detection)[1]["model"]
    assert set(trained) - set(initial) and all(k.startswith("seg_head.") for k in set(trained) - set(initial))
    assert all(torch.equal(initial[k], trained[k]) for k in initial)  # frozen, BatchNorm statistics included
    from ego3rt.model import build_model

    seed_everything(cfg.train.seed)  # the loop builds the model right after this seeding
    fresh = build_model(cfg).state_dict()
    assert any(not torch.equal(fresh[k], trained[k]) for k in trained if k.startswith("seg_head.") and k.endswith("weight"))


def test_mode_without_its_head_is_refused(world: Path, tmp_path: Path) -> None:
    from ego3rt.errors import UserError

    cfg = load_run_config("tiny", [*SMALL, f"data.dataroot={world}", "model.seg_head=false", "train.mode=joint",
                                   "train.max_steps=1"])
    with pytest.raises(UserError, match="train.mode 'joint': needs a segmentation head"):
        train(cfg, tmp_path)


@pytest.fixture(scope="module")
def one_sample_world(tmp_path_factory: pytest.TempPathFactory):
    """A synthetic world whose training split is ONE sample (of every class), sparse enough to memorise."""
    from ego3rt.synth import generate, load_synth_config

    synth = load_synth_config("tiny", ["samples_per_scene=1", "agent_density=0.1"])
    return generate(tmp_path_factory.mktemp("one") / "world", synth), synth


OVERFIT_STEPS = 150


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_overfits_one_batch_to_devkit_map_near_one(one_sample_world, tmp_path: Path, precision: str) -> None:
    """One sample, every step; then the devkit scores the model on that same sample. bf16 autocast
    memorises it as fp32 does."""
    from ego3rt.precision import cpu_bf16_features

    if precision == "bf16" and not cpu_bf16_features():
        pytest.skip("this CPU has no bf16 units (train.precision=bf16 is refused there)")
    world, synth = one_sample_world
    cfg = load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}",
                                   f"data.train_split={synth.train_split}", f"data.val_split={synth.train_split}",
                                   "data.resize_hw=[112, 200]", "data.photometric=false", "train.augment.enabled=false",
                                   "data.min_train_visibility=0",  # every box the devkit scores is a target
                                   "model.seg_head=false", "train.mode=det", "train.batch_size=1",
                                   "train.workers=0", "train.progress=false", "train.log_every=10", "train.warmup_steps=5",
                                   f"train.precision={precision}", f"eval.precision={precision}",
                                   "train.lr=2e-3", "train.min_lr=2e-4", f"train.max_steps={OVERFIT_STEPS}",
                                   f"train.eval_every={OVERFIT_STEPS}"])
    best = train(cfg, tmp_path)
    assert load_checkpoint(best)[1]["step"] == OVERFIT_STEPS
    metrics = json.loads(next((tmp_path / "eval").glob("step_*/metrics.json")).read_text())["detection"]
    # mAP averages all 10 classes; the devkit gives a class without ground truth (after its range
    # filter) AP 0, so average the classes that have some. Traffic cones standing closer than a
    # heatmap cell share peaks, which caps their AP.
    with_gt = set().union(*(region["classes_with_gt"] for region in metrics["regions"].values()))
    aps = {name: metrics["per_class"][name]["AP"] for name in with_gt}
    assert len(with_gt) >= 6 and sum(aps.values()) / len(aps) > 0.9, aps
    records = [r for r in read_log(tmp_path / "log.jsonl") if r["kind"] == "train"]
    assert records[-1]["loss"] < 0.1 * records[0]["loss"]


@pytest.mark.slow
def test_torchrun_module_two_gloo_processes_match_one(world: Path, tmp_path: Path) -> None:
    """`torchrun --nproc_per_node=2 -m ego3rt train` (2 x 1 sample per step) == one process accumulating 2 x 1.

    The hand-made training split has 2 samples, so every step of both runs sees both of them. The
    world is fresh, so both ranks also meet an unbuilt index cache (rank 0 builds it first).
    """
    import os
    import subprocess
    import sys

    sets = sum((["--set", s] for s in [*SMALL, "data.photometric=false", "train.augment.enabled=false",
                                       "train.max_steps=3", "train.eval_every=0"]), [])
    common = ["train", "--config", "tiny", "--data", str(world), *sets]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    two = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "ego3rt",
           *common, "--out", str(tmp_path / "two")]
    one = [sys.executable, "-m", "ego3rt", *common, "--set", "train.accumulate=2", "--out", str(tmp_path / "one")]
    for command in (two, one):
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, "\n".join(line for line in done.stderr.splitlines() if "error" in line.lower())[:3000]
    a = load_checkpoint(tmp_path / "two", prefer="last")[1]
    b = load_checkpoint(tmp_path / "one", prefer="last")[1]
    assert a["step"] == b["step"] == 3
    # Parameters agree; BatchNorm running statistics cannot (accumulation updates them twice per step).
    learned = [k for k in a["model"] if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert all(torch.allclose(a["model"][k], b["model"][k], atol=1e-5, rtol=1e-4) for k in learned)
    logs = [[r[key] for r in read_log(tmp_path / run / "log.jsonl") if r["kind"] == "train" for key in ("loss", "grad_norm")]
            for run in ("two", "one")]
    assert len(logs[0]) == 6 and logs[0] == pytest.approx(logs[1], rel=1e-5)  # rank-averaged losses


@pytest.mark.parametrize("workers", [0, 1])
def test_resume_is_exact_with_augmentation_and_photometric_distortion(world: Path, tmp_path: Path, workers: int) -> None:
    """Real data pipeline, photometric distortion and BEV augmentation: 3 steps straight == 2, crash in the
    second epoch, resume; also with a (persistent) loader worker, whose draws must not carry over epochs."""

    from ego3rt.train.parts import ego3rt_parts

    cfg = load_run_config("tiny", [*SMALL, f"data.dataroot={world}", "data.photometric=true", "train.augment.enabled=true",
                                   f"train.workers={workers}", "train.max_steps=3", "train.checkpoint_every=1",
                                   "train.eval_every=0"])
    parts = ego3rt_parts()
    train(cfg, tmp_path / "straight", parts=parts)
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path / "resumed", parts=crashing_at_step(parts, 3))
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 2  # the start of epoch 1 (2 samples, batch 1)
    train(cfg, tmp_path / "resumed", resume=True, parts=parts)
    a = load_checkpoint(tmp_path / "straight" / "last")[1]["model"]
    b = load_checkpoint(tmp_path / "resumed" / "last")[1]["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
