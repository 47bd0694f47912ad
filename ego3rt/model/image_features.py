"""Image feature extractor: backbone -> 1x1 conv + GroupNorm per scale -> deformable encoder.

All valid cameras of the batch are processed as one batch of images (shared weights, no loop
over cameras); padding cameras are skipped and read as zeros afterwards. In the static
formulation (:mod:`ego3rt.model.graph`) every camera slot runs and the padding ones are zeroed
by the valid mask: no boolean-mask indexing, the same values.
"""

from __future__ import annotations


import torch
from torch import Tensor, nn

from ego3rt.model.backbone import Backbone
from ego3rt.model.checkpointing import run_layer
from ego3rt.model.config import BackboneConfig, ImageEncoderConfig
from ego3rt.model.deformable_attention import DeformableAttention
from ego3rt.model.graph import static_shapes


def sine_position_embedding(height: int, width: int, dim: int, device: torch.device | None = None, temperature: float = 10000.0) -> Tensor:
    """(dim, H, W) DETR sine embedding of unnormalised pixel indices (1-based), dim / 2 channels per axis (y then x)."""
    per_axis = dim // 2
    ys = torch.arange(1, height + 1, dtype=torch.float32, device=device)
    xs = torch.arange(1, width + 1, dtype=torch.float32, device=device)
    freq = temperature ** (2 * (torch.arange(per_axis, device=device) // 2) / per_axis)  # d

    def encode(position: Tensor) -> Tensor:
        angle = position[:, None] / freq  # n d
        return torch.stack([angle[:, 0::2].sin(), angle[:, 1::2].cos()], -1).flatten(1)  # n d (interleaved)

    pos_y = encode(ys)[:, None, :].expand(height, width, per_axis)
    pos_x = encode(xs)[None, :, :].expand(height, width, per_axis)
    return torch.cat([pos_y, pos_x], -1).permute(2, 0, 1)


class EncoderLayer(nn.Module):
    """Deformable-DETR encoder layer (post-norm, ReLU FFN), tokens of all scales at once."""

    def __init__(self, dim: int, levels: int, cfg: ImageEncoderConfig) -> None:
        super().__init__()
        self.attention = DeformableAttention(dim, cfg.heads, levels, cfg.points)
        self.norm1 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, cfg.ffn_dim), nn.ReLU(inplace=True), nn.Dropout(cfg.dropout), nn.Linear(cfg.ffn_dim, dim))
        self.norm2 = nn.LayerNorm(dim)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(self, tokens: Tensor, pos: Tensor, reference: Tensor, shapes: list[tuple[int, int]]) -> Tensor:
        """tokens, pos (M, T, C) with T = sum H_l W_l; reference (M, T, 2) unit coordinates."""
        maps = [t.transpose(1, 2).unflatten(2, hw) for t, hw in zip(tokens.split([h * w for h, w in shapes], 1), shapes)]
        tokens = self.norm1(tokens + self.dropout(self.attention(tokens + pos, reference, maps)))
        return self.norm2(tokens + self.dropout(self.ffn(tokens)))


class ImageFeatures(nn.Module):
    """images (B, N, 3, H, W) + valid (B, N) -> L maps (B, N, C, H_l, W_l), zeros for padding cameras."""

    def __init__(self, dim: int, backbone: BackboneConfig, encoder: ImageEncoderConfig) -> None:
        super().__init__()
        self.backbone = Backbone(backbone)
        self.strides = self.backbone.strides
        levels = len(self.strides)
        self.projections = nn.ModuleList(
            nn.Sequential(nn.Conv2d(c, dim, 1), nn.GroupNorm(32, dim)) for c in self.backbone.channels
        )
        self.level_embedding = nn.Parameter(torch.empty(levels, dim).normal_())
        self.layers = nn.ModuleList(EncoderLayer(dim, levels, encoder) for _ in range(encoder.num_layers))
        self.dim, self.checkpoint = dim, encoder.checkpoint

    def forward(self, images: Tensor, valid: Tensor) -> list[Tensor]:
        b, n = valid.shape
        static = static_shapes(images)
        # m = every camera slot (static) or the valid cameras only (gathered on the host)
        maps = self.backbone(images.flatten(0, 1) if static else images[valid])  # L x (m c_l h_l w_l)
        maps = [proj(x) for proj, x in zip(self.projections, maps)]
        shapes = [tuple(x.shape[-2:]) for x in maps]
        tokens = torch.cat([x.flatten(2).transpose(1, 2) for x in maps], 1)  # m t c
        pos = torch.cat([
            (sine_position_embedding(h, w, self.dim, x.device).to(x.dtype).flatten(1) + self.level_embedding[i][:, None]).T
            for i, (x, (h, w)) in enumerate(zip(maps, shapes))
        ])[None]  # 1 t c
        reference = torch.cat([self._centres(h, w, tokens) for h, w in shapes])[None].expand(tokens.shape[0], -1, -1)
        for layer in self.layers:
            tokens = run_layer(layer, self.checkpoint, tokens, pos, reference, shapes)
        out = []
        for t, (h, w) in zip(tokens.split([h * w for h, w in shapes], 1), shapes):
            t = t.transpose(1, 2).reshape(-1, self.dim, h, w)  # m c h w
            if static:
                full = torch.where(valid[:, :, None, None, None], t.unflatten(0, (b, n)), 0.0)  # b n c h w, padding zeroed
            else:
                full = t.new_zeros(b, n, self.dim, h, w)
                full[valid] = t
            out.append(full)
        return out

    @staticmethod
    def _centres(h: int, w: int, like: Tensor) -> Tensor:
        """(H*W, 2) unit (x, y) of pixel centres."""
        ys = (torch.arange(h, device=like.device, dtype=like.dtype) + 0.5) / h
        xs = (torch.arange(w, device=like.device, dtype=like.dtype) + 0.5) / w
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([xx, yy], -1).flatten(0, 1)
