"""Multi-scale deformable attention (Deformable DETR), batched, pure PyTorch.

Used by the image encoder (each camera's 3 scales) and by the decoder's self-attention over
the grid of eyes (one level; the ray axis wraps around the seam for the polar grid).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ego3rt.model.fused_sampling import sample_sum
from ego3rt.model.sampling import offset_bias_pattern, wrapped_locations
from ego3rt.precision import at_least_fp32


class DeformableAttention(nn.Module):
    """Each query reads ``points`` bilinear samples per head and level around its reference point.

    Offsets are in pixels of each level; weights are one softmax per head over levels x points.
    """

    def __init__(self, dim: int, heads: int, levels: int, points: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim: expected a multiple of heads={heads}, got {dim}")
        self.dim, self.heads, self.levels, self.points = dim, heads, levels, points
        self.sampling_offsets = nn.Linear(dim, heads * levels * points * 2)
        self.attention_weights = nn.Linear(dim, heads * levels * points)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(dim, dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.sampling_offsets.weight)
        bias = offset_bias_pattern(self.heads, self.points)[:, None].expand(-1, self.levels, -1, -1)  # h l k 2
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.zeros_(self.value_proj.bias)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.zeros_(self.output_proj.bias)

    def forward(self, query: Tensor, reference: Tensor, values: list[Tensor], wrap_x: bool = False) -> Tensor:
        """query (B, Q, C); reference (B, Q, 2) unit (x, y), the same on every level;
        values: L maps (B, C, H_l, W_l). returns (B, Q, C)."""
        b, q, c = query.shape
        if len(values) != self.levels or reference.shape != (b, q, 2):
            raise ValueError(f"values/reference: expected {self.levels} maps and reference ({b}, {q}, 2), "
                             f"got {len(values)} maps and {tuple(reference.shape)}")
        h, l, k = self.heads, self.levels, self.points
        sizes = torch.tensor([[v.shape[-1], v.shape[-2]] for v in values], dtype=at_least_fp32(query).dtype, device=query.device)  # l 2 (w h)
        offsets = self.sampling_offsets(query).view(b, q, h, l, k, 2)
        locations = at_least_fp32(reference)[:, :, None, None, None, :] + at_least_fp32(offsets) / sizes[None, None, None, :, None, :]  # b q h l k 2
        weights = at_least_fp32(self.attention_weights(query)).view(b, q, h, l * k).softmax(-1).view(b, q, h, l, k)
        if wrap_x:
            locations = torch.stack([wrapped_locations(locations[..., i, :, :], v.shape[-1]) for i, v in enumerate(values)], -3)
        grids = (2 * locations - 1).permute(2, 0, 1, 3, 4, 5).reshape(h, b * q, l, k, 2)
        weights = weights.permute(2, 0, 1, 3, 4).reshape(h, b * q, l, k)
        segments = [(i * q, (i + 1) * q, i) for i in range(b)]  # each sample's queries read its own maps
        out = sample_sum(values, grids, weights, segments, (self.value_proj.weight, self.value_proj.bias), wrap_x)  # h c' (b q)
        out = out.reshape(c, b, q).permute(1, 2, 0)
        return self.output_proj(out)
