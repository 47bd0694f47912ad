"""All pictures of one sample: BEV (prediction and ground truth), camera views, the 3D representation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ego3rt.geometry.grid import PolarGrid
from ego3rt.viz.bev import render_bev
from ego3rt.viz.camera import render_cameras
from ego3rt.viz.images import content_size, denormalize
from ego3rt.viz.representation import render_representation


def _field(item: Any, name: str) -> Tensor | None:
    return item[name] if isinstance(item, dict) else getattr(item, name, None)


def render_sample(out_dir: str | Path, cfg: Any, batch: Any, index: int = 0, *, detections: Any = None,
                  seg_logits: Tensor | None = None, polar: Tensor | None = None, bev_features: Tensor | None = None,
                  polar_grid: PolarGrid | None = None, with_gt: bool = True, score_threshold: float = 0.3,
                  pca: bool = True, prefix: str = "") -> list[Path]:
    """Write the pictures of batch element ``index`` into ``out_dir``; returns their paths.

    cfg: the run Config (grids, data.normalization); batch: :class:`ego3rt.data.batch.Batch`;
    detections: that sample's decoded detections (boxes (K, 9) BEV frame, scores (K,), labels (K,)) or None;
    seg_logits: (5, Hs, Ws) on cfg.grid.seg or None; polar: (C, R, S) eye features and bev_features
    (C, H, W) on cfg.grid.det, or None. Files: ``{prefix}bev.png``, ``{prefix}bev_ground_truth.png``
    (with ground truth), ``{prefix}cameras.png``, ``{prefix}representation.png`` (with eye features).
    """
    out_dir = Path(out_dir)
    token = batch.sample_tokens[index]
    gt_boxes, gt_labels = batch.boxes[index].cpu(), batch.labels[index].cpu()
    gt_maps = None if batch.maps is None else batch.maps[index].cpu()
    boxes = labels = None
    if detections is not None:
        keep = _field(detections, "scores").cpu() >= score_threshold
        boxes, labels = _field(detections, "boxes").cpu()[keep], _field(detections, "labels").cpu()[keep]
    if seg_logits is not None:
        map_probabilities = torch.sigmoid(seg_logits.detach().float().cpu())
        map_name = "predicted map (opacity = probability)"
    else:
        map_probabilities, map_name = gt_maps, "ground-truth map (the model has no map head)"
    written = []
    shown = "no detection head" if boxes is None else f"{len(boxes)} boxes with score >= {score_threshold:g}"
    title = f"sample {token}\nprediction: {shown}; {map_name if map_probabilities is not None else 'no map'}"
    written.append(render_bev(out_dir / f"{prefix}bev.png", cfg.grid.det, map_probabilities=map_probabilities,
                              map_grid=cfg.grid.seg, boxes=boxes, labels=labels,
                              gt_boxes=gt_boxes if with_gt else None, gt_labels=gt_labels, title=title))
    if with_gt:
        written.append(render_bev(out_dir / f"{prefix}bev_ground_truth.png", cfg.grid.det, map_probabilities=gt_maps,
                                  map_grid=cfg.grid.seg, boxes=gt_boxes, labels=gt_labels,
                                  title=f"sample {token}\nground truth: {len(gt_boxes)} boxes"))
    cameras = batch.cameras.select(index)
    names = list(batch.camera_names[index]) + [f"padding {i}" for i in range(cameras.num_cameras - len(batch.camera_names[index]))]
    images = denormalize(batch.images[index].cpu(), cfg.data.normalization)
    written.append(render_cameras(out_dir / f"{prefix}cameras.png", cameras.to("cpu"), 0, images=images, names=names,
                                  boxes=boxes, labels=labels, gt_boxes=gt_boxes if with_gt else None,
                                  content_hw=content_size(batch.images[index])))
    if polar is not None:
        written.append(render_representation(out_dir / f"{prefix}representation.png", polar, polar_grid, cfg.grid.det,
                                             gt_boxes=gt_boxes, pca=pca and polar.shape[0] >= 3, bev=bev_features))
    return written
