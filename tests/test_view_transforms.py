"""The two baseline view transforms (Lift-Splat, OFT) beside the eyes: geometry against slow loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ego3rt.config import load_run_config
from ego3rt.errors import UserError
from ego3rt.geometry.grid import BevGrid
from ego3rt.model.config import LiftSplatConfig, OftConfig
from ego3rt.model.lift_splat import LiftSplat
from ego3rt.model.oft import OrthographicFeatures
from tests.test_model import H, W, assert_every_parameter_learns, nuscenes_cameras, tiny, two_samples

GRID = BevGrid.square(12.0, 1.0)  # 24 x 24
STRIDES = (8, 16, 32)
C = 4


def _features(seed: int, n: int = 6, level_shapes=((H // 8, W // 8), (H // 16, W // 16), (H // 32, W // 32))) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(1, n, C, h, w, generator=g) for h, w in level_shapes]


def _project_np(point: np.ndarray, k: np.ndarray, ego_from_cam: np.ndarray) -> tuple[np.ndarray, float]:
    """pixel (u, v) and depth of an ego-frame point, in plain numpy."""
    cam = np.linalg.inv(ego_from_cam) @ np.append(point, 1.0)
    uvw = k @ cam[:3]
    return uvw[:2] / uvw[2], float(cam[2])


@pytest.mark.parametrize("transform", ["lss", "oft"])
def test_tiny_model_with_a_baseline_view_transform_learns_every_parameter(transform):
    images, cameras = two_samples()
    model = tiny(f"model.view_transform={transform}")
    assert model.eyes is None and model.decoder is None
    out = model(images, cameras)
    assert out.polar is None and out.bev.shape == (2, 64, 68, 68)
    assert_every_parameter_learns(model, images, cameras)


def test_lift_splat_equals_a_loop_over_pixels_and_depths():
    cfg = LiftSplatConfig(level=2, depth_min=1.0, depth_max=15.0, depth_step=2.0, z_range=(-1.0, 3.0))
    lss = LiftSplat(C, cfg, GRID, STRIDES)
    cameras = nuscenes_cameras(1)
    features = _features(0)
    got = lss(features, cameras)[0]  # c h w
    x = features[2][0]  # n c h w
    out = lss.head(x)
    depth, context = out[:, :7].softmax(1), out[:, 7:]
    expected = torch.zeros(C, *GRID.shape)
    k, e = cameras.intrinsics[0].double().numpy(), cameras.ego_from_cam[0].double().numpy()
    for n in range(6):
        for v in range(x.shape[-2]):
            for u in range(x.shape[-1]):
                ray = np.linalg.inv(k[n]) @ np.array([(u + 0.5) * 32, (v + 0.5) * 32, 1.0])
                for d, distance in enumerate(cfg.depth_centres().tolist()):
                    point = e[n, :3, :3] @ (ray * distance) + e[n, :3, 3]
                    ix, iy = math.floor(point[0] - GRID.x_min), math.floor(point[1] - GRID.y_min)
                    if 0 <= ix < 24 and 0 <= iy < 24 and -1.0 <= point[2] < 3.0:
                        expected[:, iy, ix] += depth[n, d, v, u] * context[n, :, v, u]
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)


def test_lift_splat_puts_a_pixel_at_its_depth_in_the_cell_its_geometry_says():
    """One lit pixel, the depth head sure of one bin: exactly the cell of that frustum point lights up."""
    cfg = LiftSplatConfig(level=0, depth_min=2.0, depth_max=12.0, depth_step=1.0)
    lss = LiftSplat(C, cfg, GRID, STRIDES)
    bins = len(cfg.depth_centres())
    with torch.no_grad():
        lss.head.weight.zero_()
        lss.head.bias.zero_()
        lss.head.bias[6] = 50.0  # depth bin 6: 8.5 m
        lss.head.weight[bins:, :, 0, 0] = torch.eye(C)  # context = the input features
    cameras = nuscenes_cameras(1)
    features = [torch.zeros(1, 6, C, H // 8, W // 8), torch.zeros(1, 6, C, H // 16, W // 16), torch.zeros(1, 6, C, H // 32, W // 32)]
    n, u, v = 0, 5, 3  # CAM_FRONT, one pixel of the stride-8 level
    features[0][0, n, 1, v, u] = 2.0
    bev = lss(features, cameras)[0]
    k, e = cameras.intrinsics[0, n].double().numpy(), cameras.ego_from_cam[0, n].double().numpy()
    point = e[:3, :3] @ (np.linalg.inv(k) @ np.array([(u + 0.5) * 8, (v + 0.5) * 8, 1.0]) * 8.5) + e[:3, 3]
    ix, iy = math.floor(point[0] - GRID.x_min), math.floor(point[1] - GRID.y_min)
    lit = torch.nonzero(bev.abs().sum(0) > 1e-6).tolist()
    assert lit == [[iy, ix]] and bev[1, iy, ix].item() == pytest.approx(2.0, rel=1e-4)


def test_oft_samples_equal_a_loop_over_voxels_and_cameras():
    cfg = OftConfig(level=1, heights=(0.5, 1.5))
    oft = OrthographicFeatures(C, cfg, GRID, 3)
    cameras = nuscenes_cameras(1)
    features = _features(1)
    got = oft.sample(features[1], cameras)[0].view(C, 2, *GRID.shape)  # c z h w
    x = features[1][0].double().numpy()  # n c h w
    k, e = cameras.intrinsics[0].double().numpy(), cameras.ego_from_cam[0].double().numpy()
    fh, fw = x.shape[-2:]

    def bilinear(feature: np.ndarray, u: float, v: float) -> np.ndarray:  # zeros outside, align_corners=False
        fu, fv = u / W * fw - 0.5, v / H * fh - 0.5
        u0, v0 = math.floor(fu), math.floor(fv)
        out = np.zeros(C)
        for du in (0, 1):
            for dv in (0, 1):
                uu, vv = u0 + du, v0 + dv
                weight = (1 - abs(fu - uu)) * (1 - abs(fv - vv))
                if 0 <= uu < fw and 0 <= vv < fh:
                    out += weight * feature[:, vv, uu]
        return out

    expected = np.zeros((C, 2, *GRID.shape))
    centres = GRID.cell_centres().numpy()
    for z, height in enumerate(cfg.heights):
        for iy in range(GRID.shape[0]):
            for ix in range(GRID.shape[1]):
                point = np.array([*centres[iy, ix], height])
                reads = []
                for n in range(6):
                    (u, v), depth = _project_np(point, k[n], e[n])
                    if depth > 1e-5 and 0 <= u < W and 0 <= v < H:
                        reads.append(bilinear(x[n], u, v))
                if reads:
                    expected[:, z, iy, ix] = np.mean(reads, axis=0)
    torch.testing.assert_close(got.double(), torch.from_numpy(expected), atol=1e-4, rtol=1e-4)


def test_oft_reads_a_pixel_into_the_voxel_that_projects_onto_it():
    """One lit pixel at the projection of one voxel: that voxel reads it, a voxel behind the ego does not."""
    cfg = OftConfig(level=0, heights=(1.0,))
    oft = OrthographicFeatures(C, cfg, GRID, 3)
    cameras = nuscenes_cameras(1)
    k, e = cameras.intrinsics[0, 0].double().numpy(), cameras.ego_from_cam[0, 0].double().numpy()
    iy, ix = 12, 20  # the cell centred 8.5 m ahead, 0.5 m left
    (u, v), _ = _project_np(np.array([*GRID.cell_centres()[iy, ix].tolist(), 1.0]), k, e)
    feature = torch.zeros(1, 6, C, H // 8, W // 8)
    feature[0, 0, 2, int(v // 8), int(u // 8)] = 1.0  # CAM_FRONT's feature cell holding that projection
    columns = oft.sample(feature, cameras)[0].view(C, *GRID.shape)
    assert columns[2, iy, ix] > 0.1
    assert columns[2, 12, 3] == 0  # 8.5 m behind: seen by the back cameras only, which read zeros
    assert columns[[0, 1, 3]].abs().max() == 0


def test_bad_view_transform_settings_are_one_line_errors():
    with pytest.raises(UserError, match="model.view_transform.*did you mean 'oft'"):
        load_run_config("tiny", ["model.view_transform=ofta"])
    with pytest.raises(UserError, match=r"model.lss.depth_max.*\[1, 40\] m to reach the edges of the BEV grid \[-51, 51\] m"):
        load_run_config("tiny", ["model.view_transform=lss", "model.lss.depth_max=40"])
