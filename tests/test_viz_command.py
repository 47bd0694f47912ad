"""``ego3rt visualize`` end to end on the synthetic world with an (untrained) tiny checkpoint; image inversion."""

from __future__ import annotations

import json

import pytest
import torch
from matplotlib.image import imread

from ego3rt.cli import main
from ego3rt.data.images import normalize
from ego3rt.viz.images import content_size, denormalize


@pytest.mark.parametrize("style", ["caffe", "imagenet"])
def test_denormalize_inverts_normalize(style: str) -> None:
    images = torch.randint(0, 256, (2, 3, 5, 7), dtype=torch.uint8)
    back = denormalize(normalize(images, style), style)
    assert torch.allclose(back * 255, images.float(), atol=1e-3)


def test_content_size_trims_zero_padding() -> None:
    images = torch.zeros(2, 3, 32, 64)
    images[0, :, :20, :50] = torch.randn(3, 20, 50)
    images[1, 1, 25, 3] = 1.0
    assert content_size(images) == (26, 50)
    assert content_size(torch.zeros(1, 3, 4, 4)) == (4, 4)


def val_split(world) -> str:
    return next(name for name in world.splits if name.endswith("val"))


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory):
    from ego3rt.config import load_run_config
    from ego3rt.model import build_model
    from ego3rt.train.checkpoint import save_checkpoint

    run = tmp_path_factory.mktemp("viz_run")
    cfg = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}",
                                   f"data.val_split={val_split(tiny_world)}", "data.resize_hw=[112,200]",
                                   "model.seg_head=true", f"data.cache_dir={run / 'cache'}"])
    torch.manual_seed(0)
    save_checkpoint(run, build_model(cfg).state_dict(), {}, cfg, step=3, epoch=0)
    records = [{"kind": "train", "step": s, "epoch": 0, "lr": 1e-3, "loss": 2.0 / s, "heatmap": 1.0 / s,
                "samples_per_s": 1.0} for s in (1, 2, 3)]
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return run


@pytest.mark.slow
def test_visualize_command_writes_every_picture(tiny_world, checkpoint, tmp_path, capsys) -> None:
    out = tmp_path / "pictures"
    code = main(["visualize", "--checkpoint", str(checkpoint), "--data", str(tiny_world.dataroot),
                 "--split", val_split(tiny_world), "--index", "1", "0", "--out", str(out), "--device", "cpu",
                 "--score-threshold", "0.0"])
    assert code == 0
    printed = capsys.readouterr().out
    for name in ("bev", "bev_ground_truth", "cameras", "representation", "stats", "curves"):
        image = imread(out / f"{name}.png")
        assert image[..., :3].std() > 0.02, name
        assert f"wrote {out / name}.png" in printed
    assert imread(out / "bev.png").shape[:2] == (700, 900)
    for name in ("bev", "bev_ground_truth", "cameras", "representation"):  # the second sample, prefixed
        assert (out / f"index0_{name}.png").is_file()
    assert "index 1 of split" in printed


def test_visualize_rejects_unknown_sample(tiny_world, checkpoint, tmp_path, capsys) -> None:
    code = main(["visualize", "--checkpoint", str(checkpoint), "--data", str(tiny_world.dataroot), "--split",
                 val_split(tiny_world), "--sample", "nope", "--out", str(tmp_path), "--device", "cpu", "--no-stats"])
    assert code == 2
    assert "--sample nope: not a sample of split" in capsys.readouterr().err


def test_render_sample_on_synthetic_ground_truth(tiny_world, checkpoint, tmp_path) -> None:
    """Every per-sample picture from a real Batch of the synthetic world, with hand-made model outputs."""
    from ego3rt.data.batch import collate
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.geometry.grid import PolarGrid
    from ego3rt.train.checkpoint import load_checkpoint
    from ego3rt.viz.sample import render_sample

    cfg, _ = load_checkpoint(checkpoint, with_train_state=False)
    batch = collate([NuScenesDataset(cfg, val_split(tiny_world), train=False)[0]])
    boxes = batch.boxes[0]
    detections = {"boxes": boxes + 0.2, "scores": torch.linspace(1.0, 0.0, len(boxes)), "labels": batch.labels[0]}
    polar_grid = PolarGrid(8, 16, cfg.grid.rho_max, 0.8)
    polar = torch.randn(6, 8, 16)
    seg = torch.logit(batch.maps[0].clamp(0.05, 0.95))  # logits of the true map
    written = render_sample(tmp_path, cfg, batch, 0, detections=detections, seg_logits=seg, polar=polar,
                            polar_grid=polar_grid, prefix="s0_")
    assert [p.name for p in written] == ["s0_bev.png", "s0_bev_ground_truth.png", "s0_cameras.png", "s0_representation.png"]
    h, w = batch.images.shape[-2:]
    cameras = imread(tmp_path / "s0_cameras.png")
    assert cameras.shape[1] == 3 * 480 and cameras[..., :3].std() > 0.05
    # Tiles show the content without the padding: 480 px wide tiles of the 112 x 200 picture.
    assert cameras.shape[0] == 2 * (round(480 * 112 / 200) + 24)
    for path in written:
        assert imread(path)[..., :3].std() > 0.02


def test_devkit_global_style_does_not_leak_into_pictures(tmp_path) -> None:
    """Importing the devkit's map API switches pyplot to seaborn-whitegrid; our pictures stay the same."""
    from ego3rt.geometry.grid import BevGrid
    from ego3rt.viz.bev import render_bev

    grid = BevGrid.square(10.0, 0.5)
    boxes = torch.tensor([[3.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    before = imread(render_bev(tmp_path / "a.png", grid, boxes=boxes, labels=torch.tensor([0]), size_px=(300, 200)))
    import matplotlib.pyplot as plt
    import nuscenes.map_expansion.map_api  # noqa: F401

    plt.style.use("seaborn-v0_8-whitegrid")  # what that import does (a no-op if it ran before)
    try:
        after = imread(render_bev(tmp_path / "b.png", grid, boxes=boxes, labels=torch.tensor([0]), size_px=(300, 200)))
    finally:
        plt.style.use("default")
    assert (before == after).all()


@pytest.mark.slow
def test_readme_figures_writes_the_five_pictures(tiny_world, checkpoint, tmp_path) -> None:
    from ego3rt.viz.readme_figures import README_PICTURES, main as readme_main

    assert readme_main(["--checkpoint", str(checkpoint), "--data", str(tiny_world.dataroot), "--split",
                        val_split(tiny_world), "--device", "cpu", "--out", str(tmp_path / "docs")]) == 0
    assert sorted(p.name for p in (tmp_path / "docs").iterdir()) == sorted(f"{n}.png" for n in README_PICTURES)


def test_readme_figures_refuses_an_eval_folder_without_the_devkit_files(tmp_path, capsys) -> None:
    from ego3rt.viz.readme_figures import main as readme_main

    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "metrics_summary.json").write_text("{}")
    code = readme_main(["--checkpoint", str(tmp_path / "run"), "--data", str(tmp_path), "--eval", str(tmp_path / "eval"),
                        "--out", str(tmp_path / "docs")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "metrics_details.json" in err[0] and not (tmp_path / "docs").exists()
