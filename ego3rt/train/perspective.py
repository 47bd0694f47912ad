"""Targets and loss of the auxiliary perspective head (``model.perspective_head``, ours; the paper has none).

Targets, per sample and camera: every training box (the boxes the detection heads train on, in the
un-augmented BEV frame the cameras are given in) whose centre projects inside the camera's image
content (``CameraRig.project``, the intrinsics after the loader's resize and crop) draws a Gaussian of
peak 1 on its class's heatmap at the centre's cell (ix, iy) of the (h, w) feature map, which covers
the padded (H, W) image, as :func:`ego3rt.train.targets.draw_heatmap` draws the BEV's::

    r = max(min_radius, int(gaussian_radius(du, dv, overlap)))

with (du, dv) the extent in cells of the box's corners in front of the camera, clipped to the image
content; the centre's cell also gets the log of its depth (camera z, metres). Occluded centres are
drawn as well: the world's annotations say how visible a box is over all cameras, not per camera.

Loss (both in fp32): the Gaussian focal loss of the heatmaps summed and divided by the number of
drawn centres (at least 1), as the detection heads' (``train.loss.focal_alpha`` / ``focal_gamma``),
plus the L1 error of the log depth averaged over the centre cells. ``train.loss.perspective_weight``
weighs their sum.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ego3rt.classes import DETECTION_CLASSES
from ego3rt.geometry.boxes import box_corners
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.model.config import PerspectiveHeadConfig
from ego3rt.precision import full_precision
from ego3rt.train.losses import gaussian_focal_loss
from ego3rt.train.targets import draw_heatmap, gaussian_radius

MIN_CENTRE_DEPTH = 0.5  # metres in front of the camera; nearer centres are not drawn


@dataclass
class PerspectiveTargets:
    """heatmap (B, N, K, h, w) in [0, 1]; index (B, N, S) long flat cells iy * w + ix of the drawn centres,
    log_depth (B, N, S) float32 log metres, mask (B, N, S) bool (slot holds a centre); S = most centres in one camera."""

    heatmap: Tensor
    index: Tensor
    log_depth: Tensor
    mask: Tensor

    @property
    def centres(self) -> int:
        return int(self.mask.sum())


def perspective_targets(boxes: list[Tensor], labels: list[Tensor], cameras: CameraRig, feature_hw: tuple[int, int],
                        cfg: PerspectiveHeadConfig, content_hw: Tensor | None = None) -> PerspectiveTargets:
    """boxes B of (M_b, 9) BEV frame; labels B of (M_b,) into DETECTION_CLASSES; cameras (B, N); content_hw (B, N, 2)
    each image's (h, w) before padding (None: the whole padded image) -> the targets on the (h, w) feature map.
    The geometry runs in fp32 (or the cameras' float64) also under autocast."""
    if len(boxes) != cameras.batch_size or len(labels) != len(boxes):
        raise ValueError(f"boxes, labels: expected one list entry per sample ({cameras.batch_size}), got {len(boxes)} and {len(labels)}")
    with full_precision(cameras.valid.device):
        per_sample = [_sample_targets(boxes[b], labels[b], cameras.select(slice(b, b + 1)), feature_hw, cfg,
                                      None if content_hw is None else content_hw[b]) for b in range(len(boxes))]
    return _collate(per_sample, cameras.num_cameras, feature_hw, cameras.valid.device)


def _sample_targets(boxes: Tensor, labels: Tensor, camera: CameraRig, feature_hw: tuple[int, int],
                    cfg: PerspectiveHeadConfig, content_hw: Tensor | None) -> list[tuple[Tensor, Tensor, Tensor]]:
    """One sample's cameras -> N of (heatmap (K, h, w), index (S_n,), log depth (S_n,))."""
    h, w = feature_hw
    height, width = camera.image_size
    n = camera.num_cameras
    dtype = camera.intrinsics.dtype
    boxes = boxes.to(dtype)
    m = boxes.shape[0]
    centres, depth, inside = camera.project(boxes[None, :, :3])                 # 1 n m 2, 1 n m, 1 n m
    corners, corner_depth, _ = camera.project(box_corners(boxes).reshape(1, -1, 3))  # 1 n 8m 2, 1 n 8m
    centres, depth, inside = centres[0], depth[0], inside[0] & (depth[0] > MIN_CENTRE_DEPTH)
    corners, in_front = corners[0].view(n, m, 8, 2), corner_depth[0].view(n, m, 8) > MIN_CENTRE_DEPTH
    size = content_hw.to(dtype) if content_hw is not None else centres.new_tensor([[height, width]]).expand(n, 2)
    inside = inside & (centres[..., 0] < size[:, None, 1]) & (centres[..., 1] < size[:, None, 0])
    scale = centres.new_tensor([w / width, h / height])
    # the image extent of the corners in front, clipped to the content: (n, m, 2) cells
    limit = size.flip(-1)[:, None, None, :]                                     # n 1 1 2 (w, h)
    clipped = torch.minimum(corners.clamp(min=0), limit)
    big = torch.finfo(dtype).max
    low = clipped.masked_fill(~in_front[..., None], big).amin(dim=2)
    high = clipped.masked_fill(~in_front[..., None], -big).amax(dim=2)
    extent = ((high - low).clamp(min=0) * scale).float()                         # n m 2
    cells = (centres * scale).floor().long()                                     # n m 2 (ix, iy)
    cells[..., 0].clamp_(0, w - 1)
    cells[..., 1].clamp_(0, h - 1)
    out = []
    for cam in range(n):
        keep = inside[cam]
        radius = gaussian_radius(extent[cam, keep, 0], extent[cam, keep, 1], cfg.gaussian_overlap)
        radius = radius.nan_to_num(0.0).to(torch.long).clamp(min=cfg.min_radius)
        heat = draw_heatmap(labels[keep], cells[cam, keep], radius, len(DETECTION_CLASSES), (h, w))
        index = cells[cam, keep, 1] * w + cells[cam, keep, 0]
        out.append((heat, index, depth[cam, keep].float().log()))
    return out


def _collate(samples: list[list[tuple[Tensor, Tensor, Tensor]]], n: int, feature_hw: tuple[int, int], device) -> PerspectiveTargets:
    b = len(samples)
    slots = max([len(index) for cams in samples for _, index, _ in cams], default=0)
    heatmap = torch.zeros(b, n, len(DETECTION_CLASSES), *feature_hw, device=device)
    index = torch.zeros(b, n, slots, dtype=torch.long, device=device)
    log_depth = torch.zeros(b, n, slots, device=device)
    mask = torch.zeros(b, n, slots, dtype=torch.bool, device=device)
    for i, cams in enumerate(samples):
        for cam, (heat, idx, logd) in enumerate(cams):
            heatmap[i, cam] = heat
            index[i, cam, :len(idx)], log_depth[i, cam, :len(idx)], mask[i, cam, :len(idx)] = idx, logd, True
    return PerspectiveTargets(heatmap, index, log_depth, mask)


def perspective_loss(output: Tensor, targets: PerspectiveTargets, alpha: float = 2.0, gamma: float = 4.0) -> dict[str, Tensor]:
    """output (B, N, K + 1, h, w) of the head; targets on the same map -> {'heatmap', 'depth'} scalars (fp32;
    0 with the graph kept where there is nothing to learn)."""
    b, n, channels, h, w = output.shape
    k = channels - 1
    if targets.heatmap.shape != (b, n, k, h, w):
        raise ValueError(f"output, targets: expected (B, N, K + 1, h, w) and (B, N, K, h, w), got {tuple(output.shape)}, {tuple(targets.heatmap.shape)}")
    with full_precision(output.device):
        output = output.float()
        heat = gaussian_focal_loss(output[:, :, :k].flatten(0, 1), targets.heatmap.flatten(0, 1), alpha, gamma)
        centres = targets.centres
        heat = heat / max(centres, 1)
        if centres == 0:
            return {"heatmap": heat, "depth": output.sum() * 0.0}
        predicted = output[:, :, k].flatten(2).gather(2, targets.index)          # b n s
        depth = (predicted - targets.log_depth).abs()[targets.mask].mean()
    return {"heatmap": heat, "depth": depth}
