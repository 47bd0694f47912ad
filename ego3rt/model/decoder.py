"""Back tracing decoder: eyes attend to each other, along their ray, and back into the cameras.

Each layer, pre-norm residual blocks in this order (official)::

    x = x + SelfDeformableAttention(LN(x) + pos)   one R x S map, the ray axis wrapping at the seam
    x = x + PolarAttention(LN(x))                   along each ray (optional)
    x = x + MVAA(LN(x) + pos)                       into the visible views, all scales
    x = x + FFN(LN(x))                              1x1 -> depthwise 3x3 -> 1x1 convs with BN on R x S
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ego3rt.model.checkpointing import run_layer
from ego3rt.model.config import DecoderConfig
from ego3rt.model.deformable_attention import DeformableAttention
from ego3rt.model.mvaa import MVAA
from ego3rt.model.polar_attention import PolarAttention


class DepthwiseFFN(nn.Module):
    """(B, C, R, S) -> (B, C, R, S). The depthwise conv pads the ray axis circularly when ``wrap``."""

    def __init__(self, dim: int, hidden: int, wrap: bool) -> None:
        super().__init__()
        self.wrap = wrap
        self.expand = nn.Sequential(nn.Conv2d(dim, hidden, 1, bias=False), nn.BatchNorm2d(hidden), nn.GELU())
        self.depthwise = nn.Conv2d(hidden, hidden, 3, groups=hidden, bias=False)
        self.mid = nn.Sequential(nn.BatchNorm2d(hidden), nn.GELU())
        self.reduce = nn.Sequential(nn.Conv2d(hidden, dim, 1, bias=False), nn.BatchNorm2d(dim))

    def forward(self, x: Tensor) -> Tensor:
        x = self.expand(x)
        x = F.pad(x, (1, 1, 0, 0), mode="circular" if self.wrap else "constant")  # rays
        x = F.pad(x, (0, 0, 1, 1))  # rings: zeros
        return self.reduce(self.mid(self.depthwise(x)))


class DecoderLayer(nn.Module):
    def __init__(self, dim: int, grid_shape: tuple[int, int], wrap: bool, scales: int, cfg: DecoderConfig, groups: int = 1) -> None:
        super().__init__()
        self.grid_shape, self.wrap = grid_shape, wrap
        self.norm_self = nn.LayerNorm(dim)
        self.self_attention = DeformableAttention(dim, cfg.self_heads, 1, cfg.self_points)
        self.norm_polar = nn.LayerNorm(dim) if cfg.polar_attention else None
        self.polar_attention = PolarAttention(dim, grid_shape[0], cfg.polar_heads, cfg.polar_qk_dim, cfg.polar_v_dim) if cfg.polar_attention else None
        self.norm_cross = nn.LayerNorm(dim)
        self.mvaa = MVAA(dim, cfg.mvaa_heads, cfg.max_views, scales, cfg.mvaa_points, cfg.adaptive_offsets, groups,
                         offset_scale=cfg.offset_scale)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = DepthwiseFFN(dim, cfg.ffn_dim, wrap)
        self.dropout = nn.Dropout(cfg.dropout)
        self.sparse = cfg.sparse

    def forward(self, x: Tensor, pos: Tensor, grid_reference: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor],
                gate: Tensor | None = None) -> Tensor:
        """x (B, Q, C) eyes, Q = R*S in [i, c] order; pos (Q, C); grid_reference (B, Q, 2) unit (x=ray, y=ring)
        of every eye on its own grid; reference (B, N, Q, 2) or (B, N, Q, Z, 2), attend (B, N, Q) from tracing;
        features L x (B, N, C, H_l, W_l); gate (B, N, Q) MVAA's depth gate or None."""
        b, q, c = x.shape
        r, s = self.grid_shape
        y = self.norm_self(x)
        x = x + self.dropout(self.self_attention(y + pos, grid_reference, [self._map(y)], wrap_x=self.wrap))
        if self.polar_attention is not None:
            y = self.norm_polar(x).view(b, r, s, c)
            x = x + self.dropout(self.polar_attention(y).reshape(b, q, c))
        y = self.norm_cross(x)
        x = x + self.dropout(self.mvaa(y + pos, reference, attend, features, dense=not self.sparse, gate=gate))
        y = self._map(self.norm_ffn(x))
        return x + self.dropout(self.ffn(y).flatten(2).transpose(1, 2))

    def _map(self, x: Tensor) -> Tensor:
        """(B, Q, C) -> (B, C, R, S)"""
        return x.transpose(1, 2).unflatten(2, self.grid_shape)


class BackTracingDecoder(nn.Module):
    """groups: the eyes' heights MVAA keeps apart (``EyesConfig.groups``)."""

    def __init__(self, dim: int, grid_shape: tuple[int, int], wrap: bool, scales: int, cfg: DecoderConfig, groups: int = 1) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(dim, grid_shape, wrap, scales, cfg, groups) for _ in range(cfg.num_layers))
        self.checkpoint = cfg.checkpoint
        self.norm = nn.LayerNorm(dim)
        r, s = grid_shape
        rings = (torch.arange(r, dtype=torch.float32) + 0.5) / r
        rays = (torch.arange(s, dtype=torch.float32) + 0.5) / s
        yy, xx = torch.meshgrid(rings, rays, indexing="ij")
        self.register_buffer("grid_reference", torch.stack([xx, yy], -1).reshape(-1, 2), persistent=False)

    def forward(self, content: Tensor, pos: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor],
                gate: Tensor | None = None) -> Tensor:
        """content, pos (Q, C); reference (B, N, Q, 2) or (B, N, Q, Z, 2); attend (B, N, Q); gate (B, N, Q) or None -> eyes (B, Q, C)."""
        b = attend.shape[0]
        x = content[None].expand(b, -1, -1)
        grid_reference = self.grid_reference[None].expand(b, -1, -1).to(x.dtype)
        reference = reference.to(x.dtype)
        for layer in self.layers:
            x = run_layer(layer, self.checkpoint, x, pos, grid_reference, reference, attend, features, gate)
        return self.norm(x)
