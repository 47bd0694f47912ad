"""The BEV (Cartesian) and imaginary-eye (polar) grids, derived from one specification.

Orientation (drawn in :mod:`ego3rt.geometry`): a BEV tensor ``[..., iy, ix]`` has
columns along +x (forward) and rows along +y (left); a polar tensor ``[..., i, c]``
has rings i (radius) and rays c (angle from +x towards +y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class BevGrid:
    """A square-celled grid over [x_min, x_max] x [y_min, y_max] of the BEV frame (metres)."""

    x_min: float = -48.0
    x_max: float = 48.0
    y_min: float = -48.0
    y_max: float = 48.0
    resolution: float = 0.6

    def __post_init__(self) -> None:
        if self.resolution <= 0 or self.x_max <= self.x_min or self.y_max <= self.y_min:
            raise ValueError(f"BevGrid: expected positive resolution and non-empty range, got {self}")
        for extent in (self.x_max - self.x_min, self.y_max - self.y_min):
            cells = extent / self.resolution
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"BevGrid: range {extent} m is not a whole number of {self.resolution} m cells")

    @classmethod
    def square(cls, half_extent: float, resolution: float) -> "BevGrid":
        return cls(-half_extent, half_extent, -half_extent, half_extent, resolution)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (cells along y, cells along x)."""
        return (round((self.y_max - self.y_min) / self.resolution), round((self.x_max - self.x_min) / self.resolution))

    def with_resolution(self, resolution: float) -> "BevGrid":
        return BevGrid(self.x_min, self.x_max, self.y_min, self.y_max, resolution)

    def cell_centres(self, device: torch.device | str | None = None) -> Tensor:
        """(H, W, 2) metric (x, y) of every cell centre."""
        h, w = self.shape
        xs = self.x_min + (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * self.resolution
        ys = self.y_min + (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * self.resolution
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([xx, yy], dim=-1)

    def pixel_from_metric(self, xy: Tensor) -> Tensor:
        """Continuous (col, row) of metric (..., 2) (x, y); cell (iy, ix) spans [ix, ix+1) x [iy, iy+1)."""
        return torch.stack([(xy[..., 0] - self.x_min) / self.resolution, (xy[..., 1] - self.y_min) / self.resolution], -1)

    def metric_from_pixel(self, colrow: Tensor) -> Tensor:
        """Inverse of :meth:`pixel_from_metric`."""
        return torch.stack([colrow[..., 0] * self.resolution + self.x_min, colrow[..., 1] * self.resolution + self.y_min], -1)

    def normalized_from_metric(self, xy: Tensor) -> Tensor:
        """grid_sample coordinates (align_corners=False) of metric (..., 2) (x, y) on this grid."""
        h, w = self.shape
        colrow = self.pixel_from_metric(xy)
        return torch.stack([2 * colrow[..., 0] / w - 1, 2 * colrow[..., 1] / h - 1], -1)

    def contains(self, xy: Tensor) -> Tensor:
        """(...) bool: metric (..., 2) inside the grid's range (half-open)."""
        return (xy[..., 0] >= self.x_min) & (xy[..., 0] < self.x_max) & (xy[..., 1] >= self.y_min) & (xy[..., 1] < self.y_max)


@dataclass(frozen=True)
class PolarGrid:
    """R rings x S rays of imaginary eyes at one height (official: 80 x 256, rho_max = sqrt(2) * 48 m, 0.8 m)."""

    rings: int = 80
    rays: int = 256
    rho_max: float = math.sqrt(2) * 48.0
    height: float = 0.8

    def __post_init__(self) -> None:
        if self.rings <= 0 or self.rays <= 0 or self.rho_max <= 0:
            raise ValueError(f"PolarGrid: expected positive rings, rays and rho_max, got {self}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rings, self.rays)

    @property
    def ring_spacing(self) -> float:
        return self.rho_max / self.rings

    @property
    def ray_spacing(self) -> float:
        return 2 * math.pi / self.rays

    def radii(self, device: torch.device | str | None = None) -> Tensor:
        """(R,) rho_i = (i + 1) / R * rho_max."""
        return (torch.arange(self.rings, device=device, dtype=torch.float32) + 1) * self.ring_spacing

    def angles(self, device: torch.device | str | None = None) -> Tensor:
        """(S,) theta_c = 2 pi c / S, from +x towards +y."""
        return torch.arange(self.rays, device=device, dtype=torch.float32) * self.ray_spacing

    def eye_positions(self, device: torch.device | str | None = None) -> Tensor:
        """(R, S, 3) ego-frame positions of the eyes."""
        rho = self.radii(device)[:, None]
        theta = self.angles(device)[None, :]
        z = torch.full((self.rings, self.rays), self.height, device=device)
        return torch.stack([rho * torch.cos(theta), rho * torch.sin(theta), z], dim=-1)

    def index_from_metric(self, xy: Tensor) -> Tensor:
        """Continuous (ring, ray) indices of metric (..., 2): ring i sits at i, ray c at c (ray index mod S)."""
        rho = xy.norm(dim=-1)
        theta = torch.atan2(xy[..., 1], xy[..., 0]) % (2 * math.pi)
        return torch.stack([rho / self.ring_spacing - 1, theta / self.ray_spacing], -1)


def polar_to_bev(polar: Tensor, polar_grid: PolarGrid, bev_grid: BevGrid) -> Tensor:
    """Resample eye features onto the BEV grid, bilinearly at the exact cell centres.

    polar: (B, C, R, S)  ->  (B, C, H, W)

    The ray axis wraps around (ray S-1 is interpolated with ray 0 across the seam at
    theta = 2 pi); along the radius, cells inside the first ring clamp to it and
    cells beyond the last ring read zeros.
    """
    b, c, r, s = polar.shape
    if (r, s) != polar_grid.shape:
        raise ValueError(f"polar: expected (B, C, {polar_grid.rings}, {polar_grid.rays}), got {tuple(polar.shape)}")
    index = polar_grid.index_from_metric(bev_grid.cell_centres(polar.device))  # h w 2 (ring, ray)
    ring = index[..., 0].clamp(min=0)
    ray = index[..., 1]
    # Wrap the seam: pad one ray (ray 0 again) after ray S-1, so rays in [S-1, S) interpolate to ray 0.
    wrapped = torch.cat([polar, polar[..., :1]], dim=-1)  # b c r (s+1)
    grid = torch.stack([(2 * ray + 1) / (s + 1) - 1, (2 * ring + 1) / r - 1], dim=-1)  # h w 2, align_corners=False
    grid = grid[None].expand(b, -1, -1, -1).to(polar.dtype)
    return F.grid_sample(wrapped, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def warp_bev(features: Tensor, bev_from_aug: Tensor, grid: BevGrid) -> Tensor:
    """Resample BEV features into an augmented frame.

    features: (B, C, H, W) on ``grid``; bev_from_aug: (B, 3, 3) homogeneous 2D transform
    of metric (x, y) from the augmented frame to the original BEV frame.
    returns (B, C, H, W): out[aug cell p] = features[bev_from_aug @ p], bilinear, zeros outside.
    """
    centres = grid.cell_centres(features.device)  # h w 2
    homogeneous = torch.cat([centres, torch.ones_like(centres[..., :1])], -1)  # h w 3
    source = torch.einsum("bij,hwj->bhwi", bev_from_aug.to(features.dtype), homogeneous.to(features.dtype))[..., :2]
    return F.grid_sample(features, grid.normalized_from_metric(source), mode="bilinear", padding_mode="zeros", align_corners=False)
