"""The auxiliary depth head: lidar points read as the devkit reads them, targets against a loop and the
devkit's own projection, the soft-binned loss, gradients, training only, bad input."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ego3rt.cli import main
from ego3rt.config import load_run_config
from ego3rt.data.batch import collate
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.data.lidar import read_lidar_points
from ego3rt.errors import UserError
from ego3rt.model import build_model
from ego3rt.model.config import DepthHeadConfig
from ego3rt.train.depth import depth_loss, depth_targets
from ego3rt.train.parts import Ego3rtLosses
from tests.test_model import two_samples

DEPTH = ["model.depth_head.enabled=true"]


def world_config(world, *overrides: str):
    return load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}", *DEPTH, *overrides])


def slow_targets(points: list[torch.Tensor], cameras, feature_hw, content_hw) -> torch.Tensor:
    """One point and one camera at a time, straight from the pinhole model."""
    h, w = feature_hw
    height, width = cameras.image_size
    out = torch.zeros(cameras.batch_size, cameras.num_cameras, h, w)
    for b, cloud in enumerate(points):
        for n in range(cameras.num_cameras):
            if not cameras.valid[b, n]:
                continue
            cam_from_ego = torch.linalg.inv(cameras.ego_from_cam[b, n].double())
            k = cameras.intrinsics[b, n].double()
            for x, y, z in cloud.double().tolist():
                p = cam_from_ego @ torch.tensor([x, y, z, 1.0], dtype=torch.float64)
                if p[2] <= 1e-5:
                    continue
                u, v = (k @ p[:3])[:2] / p[2]
                if not (0 <= u < min(width, content_hw[b, n, 1]) and 0 <= v < min(height, content_hw[b, n, 0])):
                    continue
                iy, ix = int(v * h / height), int(u * w / width)
                if out[b, n, iy, ix] == 0 or p[2] < out[b, n, iy, ix]:
                    out[b, n, iy, ix] = float(p[2])
    return out


def test_targets_are_the_nearest_point_per_cell_inside_the_image_content():
    _, cameras = two_samples()  # sample 1 has two padding cameras
    g = torch.Generator().manual_seed(3)
    points = [torch.cat([torch.rand(400, 2, generator=g) * 60 - 30, torch.rand(400, 1, generator=g) * 3], 1) for _ in range(2)]
    height, width = cameras.image_size
    content = torch.tensor([height, width]).repeat(2, 6, 1)
    content[0, 1] = torch.tensor([height - 20, width - 30])  # a smaller image, padded
    fast = depth_targets(points, cameras, (8, 12), content)
    slow = slow_targets(points, cameras, (8, 12), content)
    assert (slow > 0).sum() > 100 and (fast[1, 4:] == 0).all()
    torch.testing.assert_close(fast, slow, rtol=0, atol=1e-4)
    whole = depth_targets(points, cameras, (8, 12))  # without content sizes the padding counts too
    assert (whole[0, 1] > 0).sum() > (fast[0, 1] > 0).sum()
    with torch.autocast("cpu", dtype=torch.bfloat16):  # as in a bf16 training step: the geometry stays fp32
        torch.testing.assert_close(depth_targets(points, cameras, (8, 12), content), fast, rtol=0, atol=0)
        logits = torch.randn(2, 6, 60, 8, 12)
        torch.testing.assert_close(depth_loss(logits, fast, DepthHeadConfig(enabled=True)),
                                   depth_loss(logits.double(), fast.double(), DepthHeadConfig(enabled=True)).float())


def test_targets_match_the_devkits_projection_of_the_key_frame(tiny_world):
    """The devkit's NuScenesExplorer.map_pointcloud_to_image (lidar -> ego -> global -> ego at the
    camera's time -> camera) gives the same pixels and depths as our BEV-frame points and cameras."""
    from nuscenes import NuScenes

    cfg = world_config(tiny_world, "data.resize_hw=null", "data.resize_scale=[1.0, 1.0]", "data.photometric=false")
    dataset = NuScenesDataset(cfg, "synth_train", train=True)
    batch = collate([dataset[0]])
    nusc = NuScenes(version=tiny_world.version, dataroot=str(tiny_world.dataroot), verbose=False)
    sample = nusc.get("sample", batch.sample_tokens[0])
    height, width = batch.cameras.image_size
    h, w = math.ceil(height / 8), math.ceil(width / 8)
    ours = depth_targets(batch.points, batch.cameras, (h, w), batch.content_hw)[0]
    compared = 0
    for n, channel in enumerate(batch.camera_names[0]):
        uv, depth, _ = nusc.explorer.map_pointcloud_to_image(sample["data"]["LIDAR_TOP"], sample["data"][channel], min_dist=1.0)
        devkit = torch.full((h * w,), float("inf"), dtype=torch.float64)
        cells = torch.from_numpy((uv[1] // 8).astype(np.int64) * w + (uv[0] // 8).astype(np.int64))
        devkit = devkit.scatter_reduce(0, cells, torch.from_numpy(depth.astype(np.float64)), "amin").view(h, w)
        # the devkit keeps 1 px < u < W - 1 and depth > 1 m: compare the cells off the image's border, beyond 1 m
        rows, columns = (math.ceil(int(x) / 8) - 1 for x in batch.content_hw[0, n])
        inner = ours[n, 1:rows, 1:columns]
        theirs = devkit[1:rows, 1:columns].float()
        assert (ours[n, rows + 1:] == 0).all() and (ours[n, :, columns + 1:] == 0).all()  # the padding has no target
        both = (inner > 1.0) & theirs.isfinite()
        assert torch.equal(inner > 1.0, theirs.isfinite())
        np.testing.assert_allclose(inner[both].numpy(), theirs[both].numpy(), atol=2e-3)
        compared += int(both.sum())
    assert compared > 200


def test_points_are_the_devkits_lidar_in_the_ego_frame(tiny_world):
    from nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud
    from pyquaternion import Quaternion

    nusc = NuScenes(version=tiny_world.version, dataroot=str(tiny_world.dataroot), verbose=False)
    dataset = NuScenesDataset(world_config(tiny_world), "synth_train", train=True)
    sample = dataset[2]
    sd = nusc.get("sample_data", nusc.get("sample", sample.sample_token)["data"]["LIDAR_TOP"])
    calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    cloud = LidarPointCloud.from_file(str(Path(tiny_world.dataroot) / sd["filename"]))
    cloud.rotate(Quaternion(calib["rotation"]).rotation_matrix)
    cloud.translate(np.array(calib["translation"]))
    np.testing.assert_allclose(sample.points.numpy(), cloud.points[:3].T, atol=1e-4)
    assert NuScenesDataset(world_config(tiny_world), "synth_train", train=False)[2].points is None  # training only
    plain = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", "model.depth_head.enabled=false"])
    assert NuScenesDataset(plain, "synth_train", train=True)[2].points is None


def soft_target(depth: float, cfg: DepthHeadConfig) -> torch.Tensor:
    centres = cfg.depth_min + (torch.arange(cfg.bins) + 0.5) * cfg.depth_step
    t = torch.zeros(cfg.bins)
    k = int(torch.searchsorted(centres, torch.tensor(depth), right=True)) - 1
    frac = (depth - centres[k]) / cfg.depth_step
    t[k], t[k + 1] = 1 - frac, frac
    return t


def test_loss_is_cross_entropy_with_the_depth_split_between_its_two_bin_centres():
    cfg = DepthHeadConfig(enabled=True, depth_min=2.0, depth_max=12.0, depth_step=2.0)  # centres 3, 5, 7, 9, 11
    logits = torch.randn(1, 2, cfg.bins, 2, 3, generator=torch.Generator().manual_seed(0))
    target = torch.tensor([[[[4.0, 0.0, 10.5], [7.0, 15.0, 1.0]], [[3.6, 0.0, 0.0], [0.0, 0.0, 0.0]]]])
    log_p = logits.log_softmax(2)
    expected = []
    for n, i, j in [(0, 0, 0), (0, 0, 2), (0, 1, 0), (1, 0, 0)]:  # 0, beyond 12 and under 2 m carry no loss
        soft = soft_target(float(target[0, n, i, j]), cfg)
        assert torch.isclose((soft * (cfg.depth_min + (torch.arange(cfg.bins) + 0.5) * cfg.depth_step)).sum(), target[0, n, i, j])
        expected.append(-(soft * log_p[0, n, :, i, j]).sum())
    torch.testing.assert_close(depth_loss(logits, target, cfg), torch.stack(expected).mean())
    near_edge = torch.tensor([[[[2.5]]]])  # below the first centre: all on bin 0
    one = torch.zeros(1, 1, cfg.bins, 1, 1)
    torch.testing.assert_close(depth_loss(one, near_edge, cfg), torch.tensor(math.log(cfg.bins)))
    confident = torch.full((1, 1, cfg.bins, 1, 1), -30.0)
    confident[0, 0, 0] = 30.0
    assert depth_loss(confident, near_edge, cfg) < 1e-6
    empty = depth_loss(logits.requires_grad_(), torch.zeros(1, 2, 2, 3), cfg)
    empty.backward()
    assert empty == 0 and logits.grad is not None


def test_depth_head_runs_in_training_only_and_its_loss_reaches_the_backbone():
    cfg = load_run_config("tiny", [*DEPTH, "data.resize_hw=[64, 96]"])
    model = build_model(cfg)
    images, cameras = two_samples()
    model.eval()
    assert model(images, cameras).depth is None
    model.train()
    out = model(images, cameras)
    assert out.depth.shape == (2, 6, cfg.model.depth_head.bins, 8, 12) and out.depth.dtype == torch.float32
    g = torch.Generator().manual_seed(1)
    target = torch.rand(2, 6, 8, 12, generator=g) * 70
    depth_loss(out.depth, target, cfg.model.depth_head).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.depth_head.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.backbone_parameters())
    assert all(p.grad is None for p in model.det_head.parameters())


def test_training_step_adds_the_depth_term(tiny_world):
    cfg = world_config(tiny_world)
    batch = collate([NuScenesDataset(cfg, "synth_train", train=True)[i] for i in range(2)])
    model = build_model(cfg).train()
    losses = Ego3rtLosses()
    cpu = torch.device("cpu")
    assert 0 < losses(model, batch, cpu, cfg)["depth"] < 1.1 * math.log(cfg.model.depth_head.bins)  # about uniform at init
    unweighted = replace(cfg, train=replace(cfg.train, loss=replace(cfg.train.loss, depth_weight=0.0)))
    assert "depth" not in losses(model, batch, cpu, unweighted)
    plain = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}", "model.depth_head.enabled=false"])
    plain_batch = collate([NuScenesDataset(plain, "synth_train", train=True)[0]])
    assert plain_batch.points is None and "depth" not in losses(build_model(plain).train(), plain_batch, cpu, plain)


@pytest.mark.parametrize("override, message", [
    ("model.depth_head.level=3", "'model.depth_head.level': expected a level below 3 (model.backbone.out_indices [2, 3, 4]), got 3"),
    ("model.depth_head.depth_max=0.5", "'model.depth_head': expected 0 <= depth_min < depth_max and depth_step > 0, got [1.0, 0.5]"),
    ("model.depth_head.depth_step=50", "'model.depth_head': expected at least 2 depth bins, got 1"),
    ("train.loss.depth_weight=-1", "'train.loss.depth_weight': expected a number >= 0, got -1.0"),
])
def test_bad_depth_settings_are_refused_when_loaded(override, message):
    with pytest.raises(UserError, match=re.escape(message)):
        load_run_config("tiny", [*DEPTH, override])


def test_bad_lidar_files_name_the_file(tmp_path: Path):
    pose = torch.eye(4, dtype=torch.float64)
    with pytest.raises(UserError, match=f"{tmp_path / 'none.pcd.bin'}: missing lidar file"):
        read_lidar_points(tmp_path / "none.pcd.bin", pose)
    cut = tmp_path / "cut.pcd.bin"
    np.arange(23, dtype=np.float32).tofile(cut)
    with pytest.raises(UserError, match=f"{cut}: not a nuScenes lidar file .*got 92"):
        read_lidar_points(cut, pose)
    good = tmp_path / "good.pcd.bin"
    rows = np.array([[1, 2, 3, 9, 0], [np.nan, 0, 0, 1, 1], [4, 5, 6, 1, 2]], dtype=np.float32)
    rows.tofile(good)
    pose[:3, 3] = torch.tensor([0.5, 0.0, 1.8], dtype=torch.float64)
    torch.testing.assert_close(read_lidar_points(good, pose), torch.tensor([[1.5, 2.0, 4.8], [4.5, 5.0, 7.8]]))


def test_training_a_depth_head_on_a_root_without_lidar_files_is_one_clear_error(tmp_path: Path, capsys):
    from tests.test_data_world import make_world
    from tests.test_train_real import SMALL

    world = make_world(tmp_path / "handmade")
    for cloud in (world / "samples" / "LIDAR_TOP").iterdir():  # the tables name LIDAR_TOP files that are not there
        cloud.unlink()
    out = tmp_path / "run"
    args = ["train", "--config", "tiny", "--data", str(world), "--out", str(out),
            *sum((["--set", item] for item in [*SMALL, *DEPTH, "train.max_steps=1", "train.eval_every=0", "train.workers=1"]), [])]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "missing lidar file" in err[0] and ".pcd.bin" in err[0]
    assert not (out / "checkpoints").exists() or not any((out / "checkpoints").iterdir())


def test_predictions_do_not_change_with_the_depth_head():
    """The head is auxiliary: a model with one predicts what the same weights predict without it."""
    images, cameras = two_samples()
    with_head = build_model(load_run_config("tiny", [*DEPTH, "data.resize_hw=[64, 96]"])).eval()
    without = build_model(load_run_config("tiny", ["data.resize_hw=[64, 96]", "model.depth_head.enabled=false"])).eval()
    state = {k: v for k, v in with_head.state_dict().items() if not k.startswith("depth_head.")}
    without.load_state_dict(state)
    a, b = with_head(images, cameras), without(images, cameras)
    torch.testing.assert_close(a.bev, b.bev)
    for task_a, task_b in zip(a.det, b.det):
        for name in task_a:
            torch.testing.assert_close(task_a[name], task_b[name])


class _Tables:
    """The two records lidar_record reads."""

    def __init__(self, calib: dict) -> None:
        self.calib = calib

    def get(self, table: str, token: str) -> dict:
        assert table == "calibrated_sensor" and token == self.calib["token"]
        return self.calib


@pytest.mark.parametrize("calib, message", [
    ({"rotation": [1.0, 0.0, 0.0, 0.5], "translation": [0.0, 0.0, 1.8]}, "rotation is not a rotation"),
    ({"rotation": [1.0, 0.0, 0.0, 0.0], "translation": [0.0, float("nan"), 1.8]}, "bad translation or rotation"),
    ({"rotation": [1.0, 0.0, 0.0, 0.0]}, "bad translation or rotation"),
])
def test_a_bad_lidar_calibration_stops_depth_supervision_only(calib, message, tmp_path: Path):
    from ego3rt.data.lidar import sample_points
    from ego3rt.data.records import lidar_record

    tables = _Tables({"token": "cs-lidar", **calib})
    pose = {"token": "ep", "rotation": [1.0, 0.0, 0.0, 0.0], "translation": [10.0, 5.0, 0.0]}
    record = lidar_record(tables, {"filename": "samples/LIDAR_TOP/x.pcd.bin", "calibrated_sensor_token": "cs-lidar"}, pose)
    assert record["bev_from_lidar"] is None  # indexing goes on: a camera-only run never reads it
    with pytest.raises(UserError, match=f"calibrated_sensor cs-lidar \\(LIDAR_TOP\\).*{message}.*needs the LIDAR_TOP calibration"):
        sample_points(tmp_path, record)
    good = lidar_record(_Tables({"token": "cs-lidar", "rotation": [1.0, 0.0, 0.0, 0.0], "translation": [0.9, 0.0, 1.8]}),
                        {"filename": "f.pcd.bin", "calibrated_sensor_token": "cs-lidar"}, pose)
    torch.testing.assert_close(good["bev_from_lidar"][:3, 3], torch.tensor([0.9, 0.0, 1.8], dtype=torch.float64))


def test_band_errors_by_target_depth():
    from ego3rt.eval.depth import band_errors

    target = torch.tensor([5.0, 5.0, 15.0, 45.0, 45.0, 45.0])
    expected = torch.tensor([5.5, 4.0, 15.0, 40.0, 44.0, 47.0])
    rows = {r["band"]: r for r in band_errors(expected, target)}
    assert list(rows) == ["1-10 m", "10-20 m", "40-50 m"]  # bands without cells are left out
    assert rows["1-10 m"]["cells"] == 2 and rows["1-10 m"]["within_2m"] == 1.0
    assert rows["40-50 m"]["median_abs_error_m"] == 2.0 and rows["40-50 m"]["median_error_m"] == -1.0
    assert rows["40-50 m"]["within_2m"] == pytest.approx(1 / 3)


def test_depth_report_of_a_trained_checkpoint(tiny_world, tmp_path: Path, capsys):
    from ego3rt.eval.depth import main as depth_main
    from ego3rt.train.loop import train

    small = ["data.resize_hw=[64, 112]", "train.workers=0", "train.progress=false", "train.max_steps=1", "train.eval_every=0"]
    run = train(world_config(tiny_world, *small), tmp_path / "run")
    out = tmp_path / "depth.json"
    assert depth_main(["--checkpoint", str(run), "--data", str(tiny_world.dataroot), "--split", "synth_val", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "median |err|" in printed and "1-10 m" in printed
    rows = json.loads(out.read_text())["rows"]
    assert sum(r["cells"] for r in rows) > 100 and all(0 <= r["within_2m"] <= 1 for r in rows)
    plain = train(load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}",
                                           "model.depth_head.enabled=false", *small]), tmp_path / "plain")
    assert depth_main(["--checkpoint", str(plain), "--data", str(tiny_world.dataroot)]) == 2
    assert "has no depth head" in capsys.readouterr().err
    assert depth_main(["--checkpoint", str(run), "--data", str(tiny_world.dataroot), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith(f"error: --out {tmp_path}: is a folder")
