"""Targets and loss of the auxiliary depth head (``model.depth_head``, ours; the paper has none).

Targets: every lidar point of the key frame is projected into every camera of its sample
(``CameraRig.project``, the intrinsics after the loader's resize and crop); those inside the
camera's image content (not its padding) give a cell of the (h, w) feature map, which covers the
padded (H, W) image, the nearest depth (camera z, metres) among them, 0 where none falls. The
nearest, because a cell's features show the surface in front.

Loss: cross-entropy over the depth bins, the target split between the two bin centres around its
depth (linear weights, so the expected bin recovers the depth within the range), averaged over the
cells with a target in [depth_min, depth_max)::

    t = (d - depth_min) / depth_step - 1/2        k = floor(t)
    loss = -mean_cells [ (1 - (t - k)) log p_k + (t - k) log p_(k+1) ]
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.model.config import DepthHeadConfig
from ego3rt.precision import full_precision


def depth_targets(points: list[Tensor], cameras: CameraRig, feature_hw: tuple[int, int], content_hw: Tensor | None = None) -> Tensor:
    """points: B of (P_b, 3) BEV-frame; cameras (B, N); content_hw (B, N, 2) each image's (h, w) before padding
    (None: the whole padded image) -> (B, N, h, w) float32 nearest depth per cell, 0 where none.
    The projection runs in fp32 (or the cameras' float64) also under autocast."""
    if len(points) != cameras.batch_size:
        raise ValueError(f"points: expected one point cloud per sample ({cameras.batch_size}), got {len(points)}")
    with full_precision(cameras.valid.device):
        return _targets(points, cameras, feature_hw, content_hw)


def _targets(points: list[Tensor], cameras: CameraRig, feature_hw: tuple[int, int], content_hw: Tensor | None) -> Tensor:
    h, w = feature_hw
    height, width = cameras.image_size
    out = []
    for b, cloud in enumerate(points):
        pixels, depth, inside = cameras.select(slice(b, b + 1)).project(cloud[None].to(cameras.intrinsics.dtype))
        pixels, depth, inside = pixels[0], depth[0], inside[0]  # n p 2, n p, n p
        if content_hw is not None:
            size = content_hw[b].to(pixels.dtype)  # n 2 (h, w)
            inside = inside & (pixels[..., 0] < size[:, None, 1]) & (pixels[..., 1] < size[:, None, 0])
        n = depth.shape[0]
        ix = (pixels[..., 0] * (w / width)).floor().long().clamp(0, w - 1)
        iy = (pixels[..., 1] * (h / height)).floor().long().clamp(0, h - 1)
        camera = torch.arange(n, device=depth.device)[:, None].expand_as(ix)
        cells = ((camera * h + iy) * w + ix)[inside]
        nearest = depth.new_full((n * h * w,), float("inf")).scatter_reduce(0, cells, depth[inside], "amin")
        out.append(nearest.view(n, h, w))
    target = torch.stack(out).float()
    return target.masked_fill(target.isinf(), 0.0)


def depth_loss(logits: Tensor, target: Tensor, cfg: DepthHeadConfig) -> Tensor:
    """logits (B, N, D, h, w); target (B, N, h, w) metres (0: none) -> scalar (0 with the graph kept if no cell has a target)."""
    b, n, bins, h, w = logits.shape
    if target.shape != (b, n, h, w) or bins != cfg.bins:
        raise ValueError(f"logits, target: expected (B, N, {cfg.bins}, h, w) and (B, N, h, w), got {tuple(logits.shape)}, {tuple(target.shape)}")
    valid = (target >= cfg.depth_min) & (target < cfg.depth_max)
    if not valid.any():
        return logits.sum() * 0.0
    with full_precision(logits.device):
        return _soft_cross_entropy(logits.float(), target, valid, cfg)


def _soft_cross_entropy(logits: Tensor, target: Tensor, valid: Tensor, cfg: DepthHeadConfig) -> Tensor:
    bins = logits.shape[2]
    log_p = F.log_softmax(logits, dim=2).permute(0, 1, 3, 4, 2)[valid]  # v d
    t = ((target[valid] - cfg.depth_min) / cfg.depth_step - 0.5).clamp(0, bins - 1)
    low = t.floor().long().clamp(max=bins - 2)
    frac = t - low
    picked = (1 - frac) * log_p.gather(1, low[:, None])[:, 0] + frac * log_p.gather(1, (low + 1)[:, None])[:, 0]
    return -picked.mean()
