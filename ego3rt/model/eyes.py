"""Imaginary eyes: their fixed ego-frame positions and their learned embedding.

layout "polar" (the paper): ``PolarGrid`` rings x rays, tensors [..., i, c] (ring i, ray c, see
:mod:`ego3rt.geometry`). layout "rect" (the ablation): rings rows along +y x rays columns along +x,
cell centres of the BEV range, tensors [..., iy, ix] like every BEV tensor.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ego3rt.geometry.grid import BevGrid, PolarGrid, polar_to_bev
from ego3rt.model.config import EyesConfig


def sine_encoding(xy: Tensor, frequencies: int) -> Tensor:
    """(Q, 2) coordinates in about [-1, 1] -> (Q, 4 * frequencies): sin and cos of pi 2^k x and y, k < frequencies."""
    scales = math.pi * 2.0 ** torch.arange(frequencies, dtype=torch.float32)  # f
    angles = xy[:, :, None] * scales  # q 2 f
    return torch.cat([angles.sin(), angles.cos()], -1).flatten(1)


class ImaginaryEyes(nn.Module):
    """positions (R*S, 3) buffer, at ``height``; pillar (R*S, Z, 3) the same at each of the Z ``heights``
    (None without); embedding (R*S, 2C) learned: content (first C) + position (last C)."""

    def __init__(self, cfg: EyesConfig, bev: BevGrid, rho_max: float, dim: int) -> None:
        super().__init__()
        self.layout = cfg.layout
        self.shape = (cfg.rings, cfg.rays)
        self.bev = bev
        self.polar = PolarGrid(cfg.rings, cfg.rays, rho_max, cfg.height)
        if cfg.layout == "polar":
            positions = self.polar.eye_positions()
        else:
            ys = bev.y_min + (torch.arange(cfg.rings) + 0.5) * (bev.y_max - bev.y_min) / cfg.rings
            xs = bev.x_min + (torch.arange(cfg.rays) + 0.5) * (bev.x_max - bev.x_min) / cfg.rays
            yy, xx = torch.meshgrid(ys, xs, indexing="ij")
            positions = torch.stack([xx, yy, torch.full_like(xx, cfg.height)], -1)
        self.register_buffer("positions", positions.reshape(-1, 3), persistent=False)
        pillar = None
        if cfg.heights:
            pillar = self.positions[:, None].repeat(1, len(cfg.heights), 1)
            pillar[..., 2] = torch.tensor(cfg.heights, dtype=torch.float32)
        self.register_buffer("pillar", pillar, persistent=False)
        self.embedding = nn.Parameter(torch.empty(cfg.rings * cfg.rays, 2 * dim).normal_())
        self.dim = dim
        self.geometry = None
        if cfg.position == "learned+sine":
            self.register_buffer("sine", sine_encoding(self.positions[:, :2] / rho_max, 8), persistent=False)  # q 32
            self.geometry = nn.Linear(self.sine.shape[1], dim)

    @property
    def traced(self) -> Tensor:
        """What is traced back into the cameras: (Q, 3) positions, or (Q, Z, 3) the pillar of heights."""
        return self.positions if self.pillar is None else self.pillar

    @property
    def spacing(self) -> float:
        """Metres between neighbouring eyes along a ray: the rings' spacing (polar), a cell's longer side (rect)."""
        if self.layout == "polar":
            return self.polar.ring_spacing
        return max((self.bev.x_max - self.bev.x_min) / self.shape[1], (self.bev.y_max - self.bev.y_min) / self.shape[0])

    @property
    def wraps(self) -> bool:
        """Whether the second grid axis is periodic (the rays of the polar grid)."""
        return self.layout == "polar"

    def content_and_position(self) -> tuple[Tensor, Tensor]:
        """(Q, C) initial eye features and (Q, C) position embedding (learned, plus the geometric
        term for ``position: learned+sine``)."""
        content, position = self.embedding[:, : self.dim], self.embedding[:, self.dim:]
        if self.geometry is not None:
            position = position + self.geometry(self.sine)
        return content, position

    def to_bev(self, features: Tensor) -> Tensor:
        """(B, C, R, S) eye features -> (B, C, H, W) on the BEV grid, bilinear at exact cell centres."""
        if self.layout == "polar":
            return polar_to_bev(features, self.polar, self.bev)
        b = features.shape[0]
        centres = self.bev.cell_centres(features.device)  # h w 2
        span = features.new_tensor([self.bev.x_max - self.bev.x_min, self.bev.y_max - self.bev.y_min])
        low = features.new_tensor([self.bev.x_min, self.bev.y_min])
        grid = (2 * (centres - low) / span - 1)[None].expand(b, -1, -1, -1).to(features.dtype)
        return F.grid_sample(features, grid, mode="bilinear", padding_mode="border", align_corners=False)
