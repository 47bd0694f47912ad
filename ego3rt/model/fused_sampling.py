"""Weighted bilinear sampling fused with the value projection, with a memory-lean backward.

The deformable attentions of the model (MVAA and the multi-scale deformable attention) all compute

    out[m, :, p] = sum_l sum_k weights[m, p, l, k] * bilinear(value_l[group(p)][m], grids[m, p, l, k])
    value_l[g]   = (W @ maps_l[g] + b) viewed as (M heads, C / M, H_l, W_l)

Written as plain autograd ops this keeps every projected value map and every sample
(M, C/M, P, K) alive for the backward pass. :func:`sample_sum` keeps neither: it saves only its
inputs and, in the backward pass, recomputes one (group, level) at a time - the projection of that
map, its samples - then forms the gradients of the weights, grids, maps and projection from them.
The price is one more projection and one more ``grid_sample`` per (group, level) in the backward
pass (measured in ``benchmarks/bench_mvaa.py``). Where the projected values and the samples of a call
take at most :data:`KEEP_BYTES` together (the tiny preset: a few MB per call), the forward pass keeps
them for the backward pass instead of recomputing them: the same gradients, less time (about 2 % of
a tiny-preset training step on the CPU).

``group(p)`` comes from ``segments``: consecutive ranges of P that read the same group of maps (in
MVAA a group is one camera of one sample and a segment its visible (eye, camera) pairs).

In the static formulation (:mod:`ego3rt.model.graph`) without autograd, and in any graph that
``torch.compile`` / ``torch.export`` trace, segments of one size in group order are sampled as one
batch per level instead (:func:`_batched_sample_sum`, plain autograd ops): one ``grid_sample`` per
level, not one per (group, level, point), no in-place slice updates, the same sums. A traced training
step then differentiates it as usual (the unrolled per-group backward of ``_SampleSum`` makes a much
larger graph: compiling the tiny preset's training step took 766 s with it and 493 s without, on the
shared, loaded 2-core CPU).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ego3rt.model.graph import static_shapes
from ego3rt.precision import at_least_fp32

BILINEAR, ZEROS = 0, 0  # grid_sampler_2d's codes for mode="bilinear", padding_mode="zeros"
KEEP_BYTES = 256 * 2**20  # a call whose values + samples fit keeps them for its backward pass


def sample_sum(maps: list[Tensor], grids: Tensor, weights: Tensor, segments: list[tuple[int, int, int]],
               projection: tuple[Tensor, Tensor] | None = None, wrap_x: bool = False) -> Tensor:
    """Weighted sum of bilinear samples over levels and points, per head.

    maps: L tensors (G, C, H_l, W_l); grids (M, P, L, K, 2) in ``grid_sample`` coordinates of each
    level ([-1, 1], align_corners=False; with ``wrap_x`` of the map with its first column repeated
    after its last); weights (M, P, L, K); segments: (start, stop, group) ranges of P, in order,
    covering P; projection: (weight (C, C), bias (C)) applied to every pixel of the maps, or None.
    returns (M, C / M, P) in fp32 (fp64 for fp64 inputs), whatever autocast does.
    """
    m, p, levels, k, _ = grids.shape
    if len(maps) != levels or weights.shape != (m, p, levels, k):
        raise ValueError(f"maps/weights: expected {levels} maps and weights ({m}, {p}, {levels}, {k}), "
                         f"got {len(maps)} maps and {tuple(weights.shape)}")
    if any(f.shape[1] % m for f in maps):
        raise ValueError(f"maps: expected channels divisible by {m} heads, got {[f.shape[1] for f in maps]}")
    stops = [stop for _, stop, _ in segments]
    if [start for start, _, _ in segments] != [0] + stops[:-1] or (stops and stops[-1] != p):
        raise ValueError(f"segments: expected consecutive (start, stop, group) ranges covering 0..{p}, got {segments}")
    weight, bias = projection if projection is not None else (None, None)
    size = stops[0] if stops else 0
    uniform = bool(segments) and all(seg == (i * size, (i + 1) * size, i) for i, seg in enumerate(segments))
    grad = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (grids, weights, weight, bias, *maps))
    # Always in fp32, also under (bf16) autocast on any device: sampling locations and the
    # attention-weighted sums need it. Casting here (not inside the Function) lets autograd cast
    # the gradients back to each input's dtype.
    with torch.autocast(grids.device.type, enabled=False):
        weight, bias = (None, None) if weight is None else (at_least_fp32(weight), at_least_fp32(bias))
        if uniform and static_shapes(grids) and (not grad or torch.compiler.is_compiling()):
            return _batched_sample_sum([at_least_fp32(f) for f in maps], at_least_fp32(grids), at_least_fp32(weights),
                                       len(segments), weight, bias, wrap_x)
        return _SampleSum.apply(at_least_fp32(grids), at_least_fp32(weights), tuple(segments), wrap_x, weight, bias,
                                *[at_least_fp32(f) for f in maps])


def _values(feature: Tensor, heads: int, weight: Tensor | None, bias: Tensor | None, wrap_x: bool) -> Tensor:
    """One group's map (C, H, W) -> projected values (heads, C / heads, H, W [+ 1 wrapped column])."""
    c, h, w = feature.shape
    if weight is not None:
        feature = torch.addmm(bias[:, None], weight, feature.reshape(c, h * w)).view(c, h, w)
    value = feature.reshape(heads, c // heads, h, w)
    return torch.cat([value, value[..., :1]], dim=-1) if wrap_x else value


def _batched_sample_sum(maps: list[Tensor], grids: Tensor, weights: Tensor, groups: int, weight: Tensor | None,
                        bias: Tensor | None, wrap_x: bool) -> Tensor:
    """:func:`sample_sum` when segment g is the g-th block of P / groups positions and reads group g."""
    m, p, levels, k, _ = grids.shape
    size = p // groups
    out = None
    for level, feature in enumerate(maps):
        g, c, h, w = feature.shape
        if weight is not None:
            feature = torch.baddbmm(bias[None, :, None].expand(g, -1, -1), weight[None].expand(g, -1, -1), feature.flatten(2))
        value = feature.reshape(g * m, c // m, h, w)  # (g m) c' h w
        if wrap_x:
            value = torch.cat([value, value[..., :1]], dim=-1)
        grid = grids[:, :, level].reshape(m, g, size, k, 2).transpose(0, 1).reshape(g * m, size, k, 2)  # (g m) s k 2
        samples = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # (g m) c' s k
        w_level = weights[:, :, level].reshape(m, g, size, k).transpose(0, 1).reshape(g * m, 1, size, k)
        term = (samples * w_level).sum(-1)  # (g m) c' s
        out = term if out is None else out + term
    return out.view(groups, m, -1, size).permute(1, 2, 0, 3).reshape(m, -1, p)  # m c' (g s)


def _kept_bytes(grids: Tensor, segments: list[tuple[int, int, int]], wrap_x: bool, maps: tuple[Tensor, ...]) -> int:
    """Bytes of the values and samples that :class:`_SampleSum` would keep for its backward pass."""
    m, _, _, k, _ = grids.shape
    channels = maps[0].shape[1]
    pixels = sum(f.shape[2] * (f.shape[3] + wrap_x) for f in maps)
    read = [stop - start for start, stop, _ in segments if stop > start]
    return (len(read) * channels * pixels + channels * k * len(maps) * sum(read)) * grids.element_size()


class _SampleSum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, grids, weights, segments, wrap_x, weight, bias, *maps):
        m = grids.shape[0]
        out = grids.new_zeros(m, maps[0].shape[1] // m, grids.shape[1])
        keep = _kept_bytes(grids, segments, wrap_x, maps) <= KEEP_BYTES
        kept = {}  # (segment index, level) -> (values, samples), when kept for the backward pass
        for index, (start, stop, group) in enumerate(segments):
            if stop == start:
                continue
            for level, feature in enumerate(maps):
                value = _values(feature[group], m, weight, bias, wrap_x)  # m c' h w
                grid = grids[:, start:stop, level].transpose(1, 2)  # m k n 2
                w = weights[:, start:stop, level].transpose(1, 2)  # m k n
                samples = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)  # m c' k n
                seg = out[:, :, start:stop]
                for point in range(samples.shape[2]):
                    seg.addcmul_(samples[:, :, point], w[:, None, point])
                if keep:
                    kept[index, level] = (value, samples)
        ctx.segments, ctx.wrap_x, ctx.kept = segments, wrap_x, kept if keep else None
        ctx.save_for_backward(grids, weights, weight, bias, *maps)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        with torch.autocast(grad_out.device.type, enabled=False):  # also when backward() runs under autocast
            return _SampleSum._backward(ctx, at_least_fp32(grad_out))

    @staticmethod
    def _backward(ctx, grad_out):
        grids, weights, weight, bias, *maps = ctx.saved_tensors
        need_grids, need_weights, _, _, need_w, need_b, *need_maps = ctx.needs_input_grad
        m = grids.shape[0]
        grad_out = grad_out.contiguous()
        grad_grids = torch.zeros_like(grids) if need_grids else None
        grad_weights = torch.zeros_like(weights) if need_weights else None
        grad_maps = [torch.zeros_like(f) if need else None for f, need in zip(maps, need_maps)]
        grad_w = torch.zeros_like(weight) if need_w else None
        grad_b = torch.zeros_like(bias) if need_b else None
        kept, ctx.kept = ctx.kept, None
        for index, (start, stop, group) in enumerate(ctx.segments):
            if stop == start:
                continue
            go = grad_out[:, :, start:stop]  # m c' n
            for level, feature in enumerate(maps):
                need_values = need_maps[level] or (weight is not None and (need_w or need_b))
                value, samples = kept.pop((index, level)) if kept is not None else (None, None)
                if value is None:
                    value = _values(feature[group], m, weight, bias, ctx.wrap_x)  # m c' h w'
                grid = grids[:, start:stop, level].transpose(1, 2).contiguous()  # m k n 2
                w = weights[:, start:stop, level].transpose(1, 2)  # m k n
                if need_weights:
                    if samples is None:
                        samples = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
                    for point in range(samples.shape[2]):
                        grad_weights[:, start:stop, level, point] = (samples[:, :, point] * go).sum(1)
                    del samples
                if not (need_grids or need_values):
                    continue
                grad_samples = go[:, :, None] * w[:, None]  # m c' k n
                grad_value, grad_grid = torch.ops.aten.grid_sampler_2d_backward(
                    grad_samples, value, grid, BILINEAR, ZEROS, False, [need_values, need_grids])
                del grad_samples
                if need_grids:
                    grad_grids[:, start:stop, level] = grad_grid.transpose(1, 2)
                if need_values:
                    if ctx.wrap_x:  # the repeated last column is column 0
                        folded = grad_value[..., :-1].clone()
                        folded[..., 0] += grad_value[..., -1]
                        grad_value = folded
                    grad_value = grad_value.reshape(feature.shape[1], -1)  # c (h w)
                    if weight is None:  # then need_maps[level]
                        grad_maps[level][group] += grad_value.view(feature.shape[1:])
                        continue
                    pixels = feature[group].reshape(feature.shape[1], -1)  # c (h w)
                    if grad_maps[level] is not None:
                        grad_maps[level][group] += (weight.T @ grad_value).view(feature.shape[1:])
                    if need_w:
                        grad_w.addmm_(grad_value, pixels.T)
                    if need_b:
                        grad_b += grad_value.sum(1)
        return grad_grids, grad_weights, None, None, grad_w, grad_b, *grad_maps
