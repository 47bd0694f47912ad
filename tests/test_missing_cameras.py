"""Roots whose samples lack some of the trained cameras: eval, predict and visualize mask those slots (one
warning naming them) and compute the metrics as usual; training still refuses them; the degradation is graceful."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego3rt.cli import main
from ego3rt.errors import UserError
from inference_helpers import VAL, drop_camera, make_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("six_camera_run"), tiny_world)


@pytest.fixture(scope="module")
def five_cameras(tiny_world, tmp_path_factory) -> Path:
    """The tiny world as if written with the n008 rig without CAM_BACK."""
    return drop_camera(Path(tiny_world.dataroot), tiny_world.version, "CAM_BACK", tmp_path_factory.mktemp("five") / "root")


def warnings_of(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("warning:")]


def test_eval_predict_and_visualize_mask_the_missing_camera(checkpoint, five_cameras, tiny_world, tmp_path, capsys) -> None:
    out = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(checkpoint), "--data", str(five_cameras), "--split", VAL, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    lines = [w for w in warnings_of(captured.err) if "CAM_BACK" in w]
    assert len(lines) == 1 and "4 of 4 samples lack camera(s) CAM_BACK" in lines[0] and "masked" in lines[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert 0.0 <= metrics["detection"]["NDS"] <= 1.0 and metrics["segmentation"]["num_samples"] == 4

    masked, full = tmp_path / "masked.json", tmp_path / "full.json"
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", str(five_cameras), "--split", VAL, "--out", str(masked)]) == 0
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", str(tiny_world.dataroot), "--split", VAL, "--out", str(full)]) == 0
    a, b = json.loads(masked.read_text())["results"], json.loads(full.read_text())["results"]
    assert a.keys() == b.keys() and a != b  # the same samples, predicted without CAM_BACK

    from ego3rt.viz.visualize import visualize_checkpoint

    result = visualize_checkpoint(checkpoint, five_cameras, tmp_path / "pictures", split=VAL, device="cpu", stats=False, pca=False)
    assert result["pictures"]["cameras"].stat().st_size > 0


def test_training_still_refuses_a_sample_without_a_configured_camera(checkpoint, five_cameras) -> None:
    from ego3rt.data import NuScenesDataset
    from ego3rt.train.checkpoint import load_checkpoint

    cfg, _ = load_checkpoint(checkpoint, with_train_state=False)
    from dataclasses import replace

    cfg = replace(cfg, data=replace(cfg.data, dataroot=str(five_cameras)))
    with pytest.raises(UserError, match="has no CAM_BACK"):
        NuScenesDataset(cfg, VAL, train=True)
    masked = NuScenesDataset(cfg, VAL, train=False, allow_missing_cameras=True)
    sample = masked[0]
    assert sample.images.shape[0] == 6 and sample.cameras.valid.tolist() == [[True, True, True, False, True, True]]
    assert sample.camera_names == list(cfg.data.cameras) and float(sample.images[3].abs().sum()) == 0.0


@pytest.mark.slow
def test_one_camera_dropped_degrades_gracefully(tmp_path_factory, tmp_path, capsys) -> None:
    """A model that memorised one sample, scored by the devkit on it with all six cameras and without CAM_BACK.

    We require the five-camera NDS to keep at least half of the six-camera one (printed with ``-s``). On the
    demo world's 30 validation samples, the demo-budget tiny model (450 steps) measured NDS 0.262 with six
    cameras and 0.213 without CAM_BACK (0.81 of it; mAP 0.160 -> 0.126, drivable IoU 0.663 -> 0.627).
    """
    from ego3rt.config import load_run_config
    from ego3rt.synth import generate, load_synth_config
    from ego3rt.train.loop import train

    synth = load_synth_config("tiny", ["samples_per_scene=1", "agent_density=0.1"])
    world = generate(tmp_path_factory.mktemp("one") / "world", synth)
    cfg = load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}",
                                   f"data.train_split={synth.train_split}", f"data.val_split={synth.train_split}",
                                   "data.resize_hw=[112, 200]", "data.photometric=false", "train.augment.enabled=false",
                                   "model.seg_head=false", "train.mode=det", "train.batch_size=1", "train.workers=0",
                                   "train.progress=false", "train.log_every=50", "train.warmup_steps=5", "train.lr=2e-3",
                                   "train.min_lr=2e-4", "train.max_steps=150", "train.eval_every=0", "eval.precision=fp32"])
    train(cfg, tmp_path / "run")
    five = drop_camera(Path(world.dataroot), world.version, "CAM_BACK", tmp_path / "five")
    nds = {}
    for name, root in (("six", world.dataroot), ("five", five)):
        out = tmp_path / f"eval_{name}"
        assert main(["eval", "--checkpoint", str(tmp_path / "run"), "--data", str(root), "--split", synth.train_split,
                     "--out", str(out)]) == 0
        nds[name] = json.loads((out / "metrics.json").read_text())["detection"]["NDS"]
    capsys.readouterr()
    with capsys.disabled():
        print(f"\nNDS with six cameras {nds['six']:.3f}, without CAM_BACK {nds['five']:.3f} ({nds['five'] / nds['six']:.2f} of it)")
    assert nds["six"] > 0.3, nds
    assert nds["five"] >= 0.5 * nds["six"], nds
