"""The auxiliary perspective head: box centres projected as the devkit projects them, heatmaps against a
loop, the loss, gradients, training only, predictions unchanged, bad settings."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from ego3rt.classes import DETECTION_CLASSES
from ego3rt.config import load_run_config
from ego3rt.data.batch import collate
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.errors import UserError
from ego3rt.geometry.boxes import box_corners
from ego3rt.model import build_model
from ego3rt.model.config import PerspectiveHeadConfig
from ego3rt.train.parts import Ego3rtLosses
from ego3rt.train.perspective import PerspectiveTargets, perspective_loss, perspective_targets
from ego3rt.train.targets import gaussian_radius
from tests.test_model import two_samples

PERSPECTIVE = ["model.perspective_head.enabled=true"]


def world_config(world, *overrides: str):
    return load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}", *PERSPECTIVE, *overrides])


def random_boxes(count: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    centre = torch.cat([torch.rand(count, 2, generator=g) * 70 - 35, torch.rand(count, 1, generator=g) * 2], 1)
    size = torch.rand(count, 3, generator=g) * 4 + 0.3
    yaw = torch.rand(count, 1, generator=g) * 2 * math.pi - math.pi
    boxes = torch.cat([centre, size, yaw, torch.zeros(count, 2)], 1)
    return boxes, torch.randint(0, len(DETECTION_CLASSES), (count,), generator=g)


def slow_heatmaps(boxes, labels, cameras, feature_hw, cfg, content_hw) -> torch.Tensor:
    """One camera and one box at a time, float64, the formula of ego3rt.train.perspective written out."""
    h, w = feature_hw
    height, width = cameras.image_size
    out = torch.zeros(cameras.batch_size, cameras.num_cameras, len(DETECTION_CLASSES), h, w, dtype=torch.float64)
    for b in range(cameras.batch_size):
        for n in range(cameras.num_cameras):
            if not cameras.valid[b, n]:
                continue
            cam_from_ego = torch.linalg.inv(cameras.ego_from_cam[b, n].double())
            k = cameras.intrinsics[b, n].double()
            ch, cw = (float(x) for x in content_hw[b, n])
            for box, label in zip(boxes[b].double(), labels[b]):
                p = cam_from_ego[:3, :3] @ box[:3] + cam_from_ego[:3, 3]
                if p[2] <= 0.5:
                    continue
                u, v = float(k[0] @ p / p[2]), float(k[1] @ p / p[2])
                if not (0 <= u < min(width, cw) and 0 <= v < min(height, ch)):
                    continue
                us, vs = [], []
                for corner in box_corners(box[None])[0]:
                    q = cam_from_ego[:3, :3] @ corner + cam_from_ego[:3, 3]
                    if q[2] > 0.5:
                        us.append(min(max(float(k[0] @ q / q[2]), 0.0), cw))
                        vs.append(min(max(float(k[1] @ q / q[2]), 0.0), ch))
                du, dv = (max(us) - min(us)) * w / width, (max(vs) - min(vs)) * h / height
                r = max(cfg.min_radius, int(gaussian_radius(torch.tensor([du]), torch.tensor([dv]), cfg.gaussian_overlap)[0]))
                sigma = (2 * r + 1) / 6
                ix, iy = min(int(u * w / width), w - 1), min(int(v * h / height), h - 1)
                for j in range(-r, r + 1):
                    for i in range(-r, r + 1):
                        if 0 <= iy + j < h and 0 <= ix + i < w:
                            g = math.exp(-(i * i + j * j) / (2 * sigma * sigma))
                            out[b, n, label, iy + j, ix + i] = max(out[b, n, label, iy + j, ix + i], g)
    return out


def test_heatmaps_match_a_loop_over_boxes_and_cameras():
    _, cameras = two_samples()  # sample 1 has two padding cameras
    boxes, labels = zip(*(random_boxes(40, seed) for seed in (0, 1)))
    height, width = cameras.image_size
    content = torch.tensor([height, width]).repeat(2, 6, 1)
    content[0, 1] = torch.tensor([height - 20, width - 30])  # a smaller image, padded
    cfg = PerspectiveHeadConfig(enabled=True)
    fast = perspective_targets(list(boxes), list(labels), cameras, (8, 12), cfg, content)
    slow = slow_heatmaps(boxes, labels, cameras, (8, 12), cfg, content)
    assert fast.centres > 40 and (slow == 1).sum() > 40 and (fast.heatmap[1, 4:] == 0).all()
    torch.testing.assert_close(fast.heatmap, slow.float(), rtol=0, atol=1e-6)
    wider = perspective_targets(list(boxes), list(labels), cameras, (8, 12), replace(cfg, min_radius=2), content)
    assert wider.centres == fast.centres and wider.heatmap.sum() > fast.heatmap.sum()
    with torch.autocast("cpu", dtype=torch.bfloat16):  # as in a bf16 training step: the geometry stays fp32
        again = perspective_targets(list(boxes), list(labels), cameras, (8, 12), cfg, content)
    torch.testing.assert_close(again.heatmap, fast.heatmap, rtol=0, atol=0)
    torch.testing.assert_close(again.log_depth, fast.log_depth, rtol=0, atol=0)


def test_centres_and_depths_are_the_devkits_projection_of_the_annotations(tiny_world):
    """The devkit's get_sample_data (global -> ego at the camera's time -> camera) and view_points give
    the cells and depths of our BEV-frame boxes through our cameras, for every box the loader keeps."""
    from nuscenes import NuScenes
    from nuscenes.eval.detection.utils import category_to_detection_name
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points

    cfg = world_config(tiny_world, "data.resize_hw=null", "data.resize_scale=[1.0, 1.0]", "data.photometric=false",
                       "data.min_train_visibility=0")
    batch = collate([NuScenesDataset(cfg, "synth_train", train=True)[i] for i in (0, 3)])
    height, width = batch.cameras.image_size
    h, w = math.ceil(height / 8), math.ceil(width / 8)
    ours = perspective_targets(batch.boxes, batch.labels, batch.cameras, (h, w), cfg.model.perspective_head, batch.content_hw)
    nusc = NuScenes(version=tiny_world.version, dataroot=str(tiny_world.dataroot), verbose=False)
    compared = 0
    for b, token in enumerate(batch.sample_tokens):
        sample = nusc.get("sample", token)
        bev_from_global = torch.linalg.inv(batch.global_from_bev[b])
        for n, channel in enumerate(batch.camera_names[b]):
            _, boxes, k = nusc.get_sample_data(sample["data"][channel], box_vis_level=BoxVisibility.NONE)
            expected = []
            for box in boxes:
                ann = nusc.get("sample_annotation", box.token)
                if category_to_detection_name(ann["category_name"]) is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
                    continue
                centre = bev_from_global[:3, :3] @ torch.tensor(ann["translation"], dtype=torch.float64) + bev_from_global[:3, 3]
                if not cfg.grid.det.contains(centre[None, :2].float())[0]:  # the loader keeps the boxes on the BEV grid
                    continue
                depth = box.center[2]
                u, v = view_points(box.center[:, None], np.asarray(k), normalize=True)[:2, 0]
                ch, cw = (int(x) for x in batch.content_hw[b, n])
                if depth > 0.5 and 0 <= u < cw and 0 <= v < ch:
                    expected.append((int(v // 8) * w + int(u // 8), math.log(depth)))
            mask = ours.mask[b, n]
            got = sorted(zip(ours.index[b, n][mask].tolist(), ours.log_depth[b, n][mask].tolist()))
            expected.sort()
            assert [cell for cell, _ in got] == [cell for cell, _ in expected]
            np.testing.assert_allclose([d for _, d in got], [d for _, d in expected], atol=1e-4)
            compared += len(got)
    assert compared > 20


def test_loss_reads_the_focal_heatmap_per_centre_and_the_log_depth_at_the_centres():
    heat = torch.zeros(1, 2, 10, 3, 4)
    heat[0, 0, 2, 1, 1], heat[0, 0, 2, 1, 2], heat[0, 1, 7, 2, 3] = 1.0, 0.6, 1.0
    targets = PerspectiveTargets(heat, torch.tensor([[[5, 0], [11, 0]]]), torch.tensor([[[math.log(10.0), 0.0], [math.log(30.0), 0.0]]]),
                                 torch.tensor([[[True, False], [True, False]]]))
    output = torch.randn(1, 2, 11, 3, 4, generator=torch.Generator().manual_seed(0))
    p = output[:, :, :10].sigmoid().clamp(1e-4, 1 - 1e-4)
    focal = torch.where(heat == 1, -p.log() * (1 - p) ** 2, -(1 - p).log() * p**2 * (1 - heat) ** 4).sum() / 2
    depth = ((output[0, 0, 10].flatten()[5] - math.log(10.0)).abs() + (output[0, 1, 10].flatten()[11] - math.log(30.0)).abs()) / 2
    terms = perspective_loss(output, targets)
    torch.testing.assert_close(terms["heatmap"], focal)
    torch.testing.assert_close(terms["depth"], depth)
    perfect = torch.where(heat == 1, 30.0, -30.0)
    perfect = torch.cat([perfect, torch.full((1, 2, 1, 3, 4), math.log(10.0))], 2)
    perfect[0, 1, 10] = math.log(30.0)
    terms = perspective_loss(perfect, targets)
    assert terms["depth"] < 1e-6 and terms["heatmap"] < 0.05  # the 0.6 cell is the only imperfect one
    empty = PerspectiveTargets(torch.zeros(1, 2, 10, 3, 4), torch.zeros(1, 2, 0, dtype=torch.long), torch.zeros(1, 2, 0),
                               torch.zeros(1, 2, 0, dtype=torch.bool))
    output.requires_grad_()
    terms = perspective_loss(output, empty)
    (terms["heatmap"] + terms["depth"]).backward()
    assert terms["depth"] == 0 and output.grad is not None
    with pytest.raises(ValueError, match=re.escape("output, targets: expected (B, N, K + 1, h, w)")):
        perspective_loss(output[:, :, :10], targets)


def test_head_runs_in_training_only_and_its_loss_reaches_the_backbone():
    cfg = load_run_config("tiny", [*PERSPECTIVE, "data.resize_hw=[64, 96]"])
    model = build_model(cfg)
    images, cameras = two_samples()
    model.eval()
    assert model(images, cameras).perspective is None
    model.train()
    out = model(images, cameras)
    assert out.perspective.shape == (2, 6, 11, 8, 12) and out.perspective.dtype == torch.float32
    boxes, labels = zip(*(random_boxes(40, seed) for seed in (0, 1)))
    targets = perspective_targets(list(boxes), list(labels), cameras, (8, 12), cfg.model.perspective_head)
    sum(perspective_loss(out.perspective, targets).values()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.perspective_head.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.backbone_parameters())
    assert all(p.grad is None for p in model.det_head.parameters())


def test_predictions_do_not_change_with_the_perspective_head():
    images, cameras = two_samples()
    torch.manual_seed(0)
    with_head = build_model(load_run_config("tiny", [*PERSPECTIVE, "data.resize_hw=[64, 96]"])).eval()
    without = build_model(load_run_config("tiny", ["model.perspective_head.enabled=false", "data.resize_hw=[64, 96]"])).eval()
    without.load_state_dict({k: v for k, v in with_head.state_dict().items() if not k.startswith("perspective_head.")})
    a, b = with_head(images, cameras), without(images, cameras)
    torch.testing.assert_close(a.bev, b.bev)
    for task_a, task_b in zip(a.det, b.det):
        for name in task_a:
            torch.testing.assert_close(task_a[name], task_b[name])


def test_training_step_adds_the_perspective_terms(tiny_world):
    cfg = world_config(tiny_world)
    batch = collate([NuScenesDataset(cfg, "synth_train", train=True)[i] for i in range(2)])
    assert batch.content_hw is not None
    model = build_model(cfg).train()
    cpu = torch.device("cpu")
    terms = Ego3rtLosses()(model, batch, cpu, cfg)
    assert 0 < terms["perspective.heatmap"] < 20 and 0 < terms["perspective.depth"] < 3
    unweighted = replace(cfg, train=replace(cfg.train, loss=replace(cfg.train.loss, perspective_weight=0.0)))
    assert not any(k.startswith("perspective.") for k in Ego3rtLosses()(model, batch, cpu, unweighted))
    plain = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}",
                                     "model.depth_head.enabled=false", "model.perspective_head.enabled=false"])
    sample = NuScenesDataset(plain, "synth_train", train=True)[0]
    assert sample.content_hw is None and sample.points is None  # loaded only for the auxiliary heads


@pytest.mark.parametrize("override, message", [
    ("model.perspective_head.level=3", "'model.perspective_head.level': expected a level below 3 (model.backbone.out_indices [2, 3, 4]), got 3"),
    ("model.perspective_head.gaussian_overlap=1.5", "'model.perspective_head.gaussian_overlap': expected a number in (0, 1), got 1.5"),
    ("model.perspective_head.min_radius=-1", "min_radius"),
    ("train.loss.perspective_weight=-1", "'train.loss.perspective_weight': expected a number >= 0, got -1.0"),
])
def test_bad_perspective_settings_are_refused_when_loaded(override, message):
    with pytest.raises(UserError, match=re.escape(message)):
        load_run_config("tiny", [*PERSPECTIVE, override])
