"""Depth-gated back tracing (ours; ``model.depth_head.gate``): what the depth head says of each eye in each view.

Every eye on the ray to a car reads the car's pixels: the eye at the car and the eyes behind it get the
same features. The depth head says how far each pixel's surface is. With F_t(r, x) its cumulative
distribution at image point r of view t (unit coordinates of the padded image, bilinear between cells
as MVAA samples, zeros outside) and depth x (linear between the bin edges, 0 below depth_min and 1
above depth_max), d_tq eye q's depth (camera z) in view t and s the spacing of the eye grid along a
ray (the rings' spacing of the polar layout, a cell of the rect one), the gate of the pair (q, t) is

    "surface":  g = F_t(r_tq, d_tq + s/2) - F_t(r_tq, d_tq - s/2)   the eye is the surface seen there
    "visible":  g = 1 - F_t(r_tq, d_tq - s)                          nothing seen there stands more
                                                                     than one spacing in front of the eye

MVAA multiplies each (eye, view) pair's attention weights by g (:class:`ego3rt.model.mvaa.MVAA`), so
an eye behind what its camera sees reads little of it, as Lift-Splat weights its features by depth.
"surface" also dims every eye where the head is unsure (the mass of one spacing of a flat head over
60 m is 0.06); "visible" leaves open road and the eyes just behind a car's visible face (its centre)
open and closes only the eyes behind them. The gate is differentiable: the detection and map losses
train the depth head too.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ego3rt.model.config import DepthHeadConfig


def depth_cdf(logits: Tensor) -> Tensor:
    """(B, N, D, h, w) depth-bin logits -> (B, N, D + 1, h, w) fp32 cumulative probability at the D + 1 bin edges."""
    p = logits.float().softmax(2)
    return torch.cat([torch.zeros_like(p[:, :, :1]), p.cumsum(2)], 2).clamp(max=1.0)


def depth_gate(logits: Tensor, reference: Tensor, depth: Tensor, spacing: float, cfg: DepthHeadConfig) -> Tensor:
    """logits (B, N, D, h, w); reference (B, N, Q, 2) unit image coordinates; depth (B, N, Q) metres
    (camera z); spacing: metres between eyes along a ray -> (B, N, Q) fp32 in [0, 1], the gate ``cfg.gate``
    ("surface" or "visible")."""
    b, n, d, h, w = logits.shape
    q = reference.shape[2]
    if reference.shape != (b, n, q, 2) or depth.shape != (b, n, q) or d != cfg.bins:
        raise ValueError(f"logits, reference, depth: expected (B, N, {cfg.bins}, h, w), (B, N, Q, 2), (B, N, Q), "
                         f"got {tuple(logits.shape)}, {tuple(reference.shape)}, {tuple(depth.shape)}")
    cdf = depth_cdf(logits).flatten(0, 1)  # (b n) (d+1) h w
    grid = (2 * reference.float() - 1).flatten(0, 1)[:, :, None]  # (b n) q 1 2
    at_eye = F.grid_sample(cdf, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[..., 0]  # (b n) (d+1) q
    depth = depth.float().flatten(0, 1)  # (b n) q
    if cfg.gate == "surface":
        lower, upper = depth - spacing / 2, depth + spacing / 2
    else:  # "visible": from one spacing in front of the eye on (F beyond the last edge: 1 inside the image)
        lower, upper = depth - spacing, torch.full_like(depth, float("inf"))
    return (_cdf_at(at_eye, upper, cfg) - _cdf_at(at_eye, lower, cfg)).clamp(min=0.0).view(b, n, q)


def _cdf_at(edges: Tensor, metres: Tensor, cfg: DepthHeadConfig) -> Tensor:
    """edges (P, D + 1, Q) a cumulative distribution at the bin edges; metres (P, Q) -> (P, Q): linear
    between edges, the first edge's value below depth_min and the last edge's above depth_max. Outside
    the image every edge reads 0 (grid_sample's zeros), so the gate there is 0."""
    last = edges.shape[1] - 1
    t = ((metres - cfg.depth_min) / cfg.depth_step).clamp(0, last)  # fractional edge index
    low = t.floor().long().clamp(max=last - 1)
    frac = t - low
    return (1 - frac) * edges.gather(1, low[:, None])[:, 0] + frac * edges.gather(1, (low + 1)[:, None])[:, 0]
