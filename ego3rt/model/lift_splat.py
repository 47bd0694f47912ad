"""Lift-Splat (Philion & Fidler, ECCV 2020): the classic view transform that lifts image features
forward along each pixel's ray, for comparison with tracing the eyes back (``model.view_transform``).

On one image-feature level (stride s, ``model.lss.level``) a 1x1 conv gives every pixel D depth
logits and C context channels. Pixel (u, v) at depth bin d lifts to::

    p_cam = depth_d * K^-1 [(u + 0.5) s, (v + 0.5) s, 1]       (the pixel centre's ray, z = depth)
    p_ego = ego_from_cam @ p_cam
    feature = softmax_d(depth logits)[d] * context

and every frustum point is sum-pooled into the BEV cell it falls in (``index_add_``), keeping
z_min <= z < z_max. Points of padding cameras, outside the grid or outside the height range go to a
discarded extra cell, so the shapes never depend on the data.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.grid import BevGrid
from ego3rt.model.config import LiftSplatConfig
from ego3rt.precision import full_precision


class LiftSplat(nn.Module):
    """L maps (B, N, C, h_l, w_l) + cameras -> BEV (B, C, H, W) on ``grid``."""

    def __init__(self, dim: int, cfg: LiftSplatConfig, grid: BevGrid, strides: tuple[int, ...]) -> None:
        super().__init__()
        if not 0 <= cfg.level < len(strides):
            raise ValueError(f"model.lss.level: expected 0..{len(strides) - 1} (image-feature levels), got {cfg.level}")
        self.cfg, self.grid, self.dim, self.stride = cfg, grid, dim, strides[cfg.level]
        self.register_buffer("depths", cfg.depth_centres(), persistent=False)
        self.head = nn.Conv2d(dim, len(self.depths) + dim, 1)

    def frustum(self, cameras: CameraRig, h: int, w: int) -> Tensor:
        """(B, N, D, h, w, 3) ego-frame points of every pixel centre of the level at every depth bin."""
        s = self.stride
        v, u = torch.meshgrid(torch.arange(h, device=self.depths.device), torch.arange(w, device=self.depths.device), indexing="ij")
        pixels = torch.stack([(u + 0.5) * s, (v + 0.5) * s, torch.ones_like(u, dtype=torch.float32)], -1).float()  # h w 3
        rays = torch.einsum("bnij,hwj->bnhwi", torch.linalg.inv(cameras.intrinsics.float()), pixels)  # b n h w 3, z = 1
        points = rays[:, :, None] * self.depths[None, None, :, None, None, None]  # b n d h w 3
        rotation, translation = cameras.ego_from_cam[..., :3, :3].float(), cameras.ego_from_cam[..., :3, 3].float()
        return torch.einsum("bnij,bndhwj->bndhwi", rotation, points) + translation[:, :, None, None, None]

    def cells(self, points: Tensor, valid: Tensor) -> Tensor:
        """Flat BEV cell b * H * W + iy * W + ix of every point (B, N, D, h, w, 3); B * H * W (the
        discarded cell) for points outside the grid or the height range, or of padding cameras."""
        b = points.shape[0]
        height, width = self.grid.shape
        colrow = torch.floor(self.grid.pixel_from_metric(points[..., :2])).long()  # b n d h w 2
        ix, iy, z = colrow[..., 0], colrow[..., 1], points[..., 2]
        z_min, z_max = self.cfg.z_range
        keep = (ix >= 0) & (ix < width) & (iy >= 0) & (iy < height) & (z >= z_min) & (z < z_max) & valid[:, :, None, None, None]
        batch = torch.arange(b, device=points.device).view(b, 1, 1, 1, 1)
        flat = batch * (height * width) + iy.clamp(0, height - 1) * width + ix.clamp(0, width - 1)
        return torch.where(keep, flat, torch.full_like(flat, b * height * width))

    def forward(self, features: list[Tensor], cameras: CameraRig) -> Tensor:
        x = features[self.cfg.level]  # b n c h w
        b, n, c, h, w = x.shape
        out = self.head(x.flatten(0, 1))  # (b n) (d + c) h w
        d = len(self.depths)
        depth = out[:, :d].float().softmax(1)  # (b n) d h w
        context = out[:, d:].float()  # (b n) c h w
        lifted = depth[:, :, None] * context[:, None]  # (b n) d c h w
        lifted = lifted.view(b, n, d, c, h, w).permute(0, 1, 2, 4, 5, 3).reshape(-1, c)  # (b n d h w) c
        with full_precision(x.device):
            index = self.cells(self.frustum(cameras, h, w), cameras.valid).reshape(-1)  # (b n d h w)
        height, width = self.grid.shape
        bev = lifted.new_zeros(b * height * width + 1, c).index_add_(0, index, lifted)[:-1]  # (b h w) c
        return bev.view(b, height, width, c).permute(0, 3, 1, 2)  # b c h w
