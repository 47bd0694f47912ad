"""Polar-to-BEV sampling (ego3rt.geometry.grid.polar_to_bev, used by the model) on known patterns."""

from __future__ import annotations

import math

import torch

from ego3rt.geometry.grid import BevGrid, PolarGrid, polar_to_bev

POLAR = PolarGrid(rings=10, rays=8, rho_max=9.0, height=0.8)  # rings at 0.9 m .. 9 m, rays every 45 deg
# y range shifted by half a cell so that a row of cell centres lies on the x axis (theta = 0, the seam).
BEV = BevGrid(x_min=-12.0, x_max=12.0, y_min=-12.3, y_max=11.7, resolution=0.6)


def tri(t: float) -> float:
    return max(0.0, 1.0 - abs(t))


def reference(polar: torch.Tensor, cell: tuple[float, float]) -> torch.Tensor:
    """Slow, obvious: bilinear in (ring, ray) at the cell centre, rays periodic, first ring clamped, zeros beyond the last."""
    x, y = cell
    ring = max(math.hypot(x, y) / POLAR.ring_spacing - 1.0, 0.0)
    ray = (math.atan2(y, x) % (2 * math.pi)) / POLAR.ray_spacing
    out = torch.zeros(polar.shape[0], dtype=polar.dtype)
    for i in range(POLAR.rings):
        for c in range(POLAR.rays):
            d = (ray - c + POLAR.rays / 2) % POLAR.rays - POLAR.rays / 2  # wrapped angular distance in rays
            out += tri(ring - i) * tri(d) * polar[:, i, c]
    return out


def centres() -> list[tuple[int, int, float, float]]:
    h, w = BEV.shape
    return [(iy, ix, BEV.x_min + (ix + 0.5) * BEV.resolution, BEV.y_min + (iy + 0.5) * BEV.resolution) for iy in range(h) for ix in range(w)]


def test_random_pattern_matches_slow_reference() -> None:
    polar = torch.randn(1, 2, *POLAR.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    bev = polar_to_bev(polar, POLAR, BEV)[0]
    for iy, ix, x, y in centres():
        assert torch.allclose(bev[:, iy, ix], reference(polar[0], (x, y)), atol=1e-5), (iy, ix)


def test_single_ray() -> None:
    polar = torch.zeros(1, 1, *POLAR.shape)
    polar[..., 2] = 1.0  # ray 2: theta = 90 deg, the +y axis
    bev = polar_to_bev(polar, POLAR, BEV)[0, 0]
    for iy, ix, x, y in centres():
        rho = math.hypot(x, y)
        if rho > 9.0:
            continue
        theta = math.degrees(math.atan2(y, x)) % 360
        expected = tri((theta - 90.0) / 45.0)
        assert abs(float(bev[iy, ix]) - expected) < 1e-5, (x, y)
    # Cells on the +y half-axis carry the ray fully; mirrored cells on -y carry nothing.
    assert float(bev[2:8].abs().max()) == 0.0


def test_single_ring() -> None:
    polar = torch.zeros(1, 1, *POLAR.shape)
    polar[:, :, 4] = 1.0  # ring 4 at 4.5 m
    bev = polar_to_bev(polar, POLAR, BEV)[0, 0]
    for iy, ix, x, y in centres():
        expected = tri(math.hypot(x, y) / POLAR.ring_spacing - 1 - 4)
        assert abs(float(bev[iy, ix]) - expected) < 1e-5, (x, y)


def test_seam_wraps_instead_of_zero_padding() -> None:
    polar = torch.zeros(1, 1, *POLAR.shape)
    polar[..., 0] = 2.0   # ray 0 at theta = 0
    polar[..., -1] = 1.0  # ray 7 at theta = 315 deg
    bev = polar_to_bev(polar, POLAR, BEV)[0, 0]
    on_axis_row = round((0.0 - BEV.y_min) / BEV.resolution - 0.5)  # the row whose centres have y = 0
    ix = round((4.5 - BEV.x_min) / BEV.resolution - 0.5)            # x = 4.5 m = ring 4, exactly on ray 0
    assert abs(BEV.y_min + (on_axis_row + 0.5) * BEV.resolution) < 1e-9
    assert abs(float(bev[on_axis_row, ix]) - 2.0) < 1e-5
    # Just below the seam (y < 0): angle in (315, 360) interpolates ray 7 with ray 0, never with zeros.
    x, y = 4.5, -0.6
    theta = math.degrees(math.atan2(y, x)) % 360
    f = (theta - 315.0) / 45.0
    got = float(bev[on_axis_row - 1, ix])
    assert abs(got - ((1 - f) * 1.0 + f * 2.0)) < 1e-5
    # A constant pattern stays constant everywhere inside the last ring: no seam, no half-bin shift.
    ones = polar_to_bev(torch.ones(1, 1, *POLAR.shape), POLAR, BEV)[0, 0]
    for iy, ix2, x, y in centres():
        if math.hypot(x, y) <= 9.0:
            assert abs(float(ones[iy, ix2]) - 1.0) < 1e-5


def test_model_eyes_use_the_geometry_grids() -> None:
    from ego3rt.model.config import EyesConfig
    from ego3rt.model.eyes import ImaginaryEyes

    eyes = ImaginaryEyes(EyesConfig(rings=10, rays=8, height=0.8), BEV, 9.0, dim=4)
    assert torch.equal(eyes.positions.view(10, 8, 3), POLAR.eye_positions())
    polar = torch.randn(1, 3, 10, 8)
    assert torch.equal(eyes.to_bev(polar), polar_to_bev(polar, POLAR, BEV))
    # The rectangular ablation on the BEV grid's own cells samples the identity.
    h, w = BEV.shape
    rect = ImaginaryEyes(EyesConfig(layout="rect", rings=h, rays=w), BEV, 9.0, dim=4)
    assert torch.allclose(rect.positions.view(h, w, 3)[..., :2], BEV.cell_centres(), atol=1e-5)
    features = torch.randn(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    # float32 cell-centre arithmetic leaves ~1e-5 px of error; a half-cell mistake would be ~0.5.
    assert torch.allclose(rect.to_bev(features), features, atol=1e-4)
