"""Bilinear sampling of feature maps at continuous locations, the core of every deformable attention.

Locations are *unit* coordinates of a map: (x, y) in [0, 1] with x along the columns (W) and y
along the rows (H); pixel (i, j) covers [i, i+1) / W x [j, j+1) / H, so its centre is at
((i + 0.5) / W, (j + 0.5) / H). This is ``grid_sample(align_corners=False, padding_mode="zeros")``
with grid = 2 * location - 1: reads outside the map see zeros.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def sample_bilinear(value: Tensor, locations: Tensor, wrap_x: bool = False) -> Tensor:
    """value (M, C, H, W), locations (M, P, K, 2) unit (x, y) -> (M, C, P, K).

    wrap_x: the column axis is periodic (the rays of the polar grid): column W-1 interpolates
    with column 0 and any x is taken modulo 1. Rows still read zeros outside.
    """
    if not wrap_x:
        return F.grid_sample(value, 2 * locations - 1, mode="bilinear", padding_mode="zeros", align_corners=False)
    wrapped = torch.cat([value, value[..., :1]], dim=-1)  # m c h (w+1): column W is column 0 again
    grid = wrapped_locations(locations, value.shape[-1])
    return F.grid_sample(wrapped, 2 * grid - 1, mode="bilinear", padding_mode="zeros", align_corners=False)


def wrapped_locations(locations: Tensor, width: int) -> Tensor:
    """Unit (x, y) on a map of ``width`` periodic columns -> unit (x, y) on that map with its first
    column repeated after its last (width + 1 columns), where plain bilinear sampling wraps."""
    column = torch.remainder(locations[..., 0] * width - 0.5, width)  # continuous column index in [0, W)
    return torch.stack([(column + 0.5) / (width + 1), locations[..., 1]], dim=-1)


def deformable_aggregate(values: list[Tensor], locations: Tensor, weights: Tensor, wrap_x: bool = False) -> Tensor:
    """Weighted sum of bilinear samples over levels and points, as plain autograd operations.

    The reference for :func:`ego3rt.model.fused_sampling.sample_sum` (which the model uses) and the
    sampling of the dense MVAA reference.

    values: L maps (M, C, H_l, W_l); locations (M, P, L, K, 2) unit coordinates of each level;
    weights (M, P, L, K). returns (M, C, P) = sum_l sum_k weights * sample(values[l], locations).
    """
    if locations.shape[2] != len(values) or weights.shape != locations.shape[:-1]:
        raise ValueError(f"locations: expected (M, P, {len(values)}, K, 2) and weights (M, P, L, K), "
                         f"got {tuple(locations.shape)} and {tuple(weights.shape)}")
    # Measured on CPU (benchmarks/bench_mvaa.py): with autograd, an einsum (two batched matmuls
    # backwards) is fastest; without, point-major samples (M, C, K, P) summed by K strided
    # multiply-adds avoid the einsum's permuted copy of the samples.
    grad = torch.is_grad_enabled() and (weights.requires_grad or locations.requires_grad or any(v.requires_grad for v in values))
    out = None
    for level, value in enumerate(values):
        if grad:
            samples = sample_bilinear(value, locations[:, :, level], wrap_x)  # m c p k
            term = torch.einsum("mcpk,mpk->mcp", samples, weights[:, :, level])
        else:
            samples = sample_bilinear(value, locations[:, :, level].transpose(1, 2), wrap_x)  # m c k p
            w = weights[:, :, level].transpose(1, 2)  # m k p
            term = samples[:, :, 0] * w[:, None, 0]
            for k in range(1, samples.shape[2]):
                term += samples[:, :, k] * w[:, None, k]
        out = term if out is None else out + term
    return out.contiguous()


def offset_bias_pattern(heads: int, points: int) -> Tensor:
    """(heads, points, 2) initial sampling offsets (pixels): head h looks along angle 2 pi h / heads,
    scaled to L-inf norm 1 and multiplied by k for point k = 1..points, so |b_k|_inf = k."""
    theta = torch.arange(heads, dtype=torch.float64) * (2 * math.pi / heads)
    direction = torch.stack([theta.cos(), theta.sin()], -1)  # h 2
    direction = direction / direction.abs().amax(-1, keepdim=True)
    k = torch.arange(1, points + 1, dtype=torch.float64)
    return (direction[:, None, :] * k[None, :, None]).float()
