"""Decode CenterPoint head outputs into boxes: top-k, score threshold, per-class circle NMS.

Per task group (the authors' test configuration): sigmoid heatmaps (optionally only their 3x3
local maxima, ``local_maximum``: for every group or for the groups it names), the top ``max_candidates``
(class, cell) pairs of the group, boxes decoded from the regression maps at those cells
(:func:`ego3rt.postprocess.box_coder.decode`), scores > ``score_threshold``, then for every class
of the group a greedy circle NMS with that class's radius and at most ``max_per_class``
boxes. The groups are merged, sorted by score and cut to ``max_per_sample``. Output in the
BEV frame; the results writer (``ego3rt.eval``) maps it to the global frame. The top-k runs on the
heads' device; the candidates then move to the host once per task group, and the detections are
CPU tensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ego3rt.classes import CLASS_INDEX, TASK_GROUPS
from ego3rt.geometry.grid import BevGrid
from ego3rt.postprocess import box_coder
from ego3rt.postprocess.attributes import attributes_from_logits, default_attributes
from ego3rt.train.loss_config import DecodeConfig


@dataclass
class Detections:
    """One sample's detections, sorted by descending score: boxes (K, 9) BEV frame, scores (K,),
    labels (K,) long into DETECTION_CLASSES, attributes (K,) long into ATTRIBUTES (-1 = none)."""

    boxes: Tensor
    scores: Tensor
    labels: Tensor
    attributes: Tensor


def circle_nms(xy: Tensor, scores: Tensor, radius: float, squared: bool = True, max_keep: int | None = None) -> Tensor:
    """Greedy circle NMS: visit boxes by descending score, drop every later one that is close.

    xy: (K, 2) centres; scores: (K,). "Close" means squared distance <= radius (``squared``,
    as mmdet3d's circle_nms) or distance <= radius. returns kept indices (<= max_keep,) in
    descending score order.
    """
    if xy.dim() != 2 or xy.shape[1] != 2 or scores.shape != xy.shape[:1]:
        raise ValueError(f"xy, scores: expected (K, 2) and (K,), got {tuple(xy.shape)}, {tuple(scores.shape)}")
    order = torch.argsort(scores, descending=True, stable=True)
    centres = xy[order].double()
    x, y = centres[:, 0], centres[:, 1]
    distance2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2  # k k
    close = (distance2 <= (radius if squared else radius**2)).cpu().numpy()
    alive = np.ones(len(order), dtype=bool)
    kept = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        kept.append(i)
        if max_keep is not None and len(kept) >= max_keep:
            break
        alive[i + 1 :] &= ~close[i, i + 1 :]
    return order[torch.tensor(kept, dtype=torch.long, device=order.device)]


def decode_detections(det: list[dict[str, Tensor]], grid: BevGrid, cfg: DecodeConfig) -> list[Detections]:
    """Head outputs of every task group (``out.det``) -> one :class:`Detections` per sample.

    det[t]: heatmap (B, C_t, H, W) logits, reg, height, dim, rot, vel (B, c, H, W), optional
    attr (B, 8, H, W). Attributes come from ``attr`` when present, else from class and speed.
    """
    if len(det) != len(TASK_GROUPS):
        raise ValueError(f"det: expected {len(TASK_GROUPS)} task groups, got {len(det)}")
    h, w = grid.shape
    per_sample: list[list[Detections]] = [[] for _ in range(det[0]["heatmap"].shape[0])]
    for group, radii, head in zip(TASK_GROUPS, cfg.nms_radii, det):
        heat = head["heatmap"].float().sigmoid()  # b c h w
        if cfg.peaks_only(group):
            heat = heat * (heat == F.max_pool2d(heat, 3, stride=1, padding=1))
        b, c = heat.shape[:2]
        if heat.shape[2:] != (h, w):
            raise ValueError(f"heatmap of {group}: expected (B, {len(group)}, {h}, {w}), got {tuple(heat.shape)}")
        scores, flat = heat.reshape(b, -1).topk(min(cfg.max_candidates, c * h * w), dim=1)  # b k
        local, cell = flat // (h * w), flat % (h * w)
        cells = torch.stack([cell % w, cell // w], -1)  # b k 2 (ix, iy)
        boxes = box_coder.decode(cells, box_coder.gather_cells(box_coder.code_maps(head).float(), cell), grid)  # b k 9
        labels = torch.tensor([CLASS_INDEX[name] for name in group], device=heat.device)[local]  # b k
        attr = box_coder.gather_cells(head["attr"], cell) if "attr" in head else None  # b k 8
        # The candidates go to the host once per group (one transfer from a GPU); the NMS runs there.
        scores, local, boxes, labels = scores.cpu(), local.cpu(), boxes.cpu(), labels.cpu()
        attr = None if attr is None else attr.cpu()
        for s in range(b):
            kept = []
            for j, radius in enumerate(radii):
                candidate = torch.nonzero((local[s] == j) & (scores[s] > cfg.score_threshold)).flatten()
                keep = circle_nms(boxes[s, candidate, :2], scores[s, candidate], radius,
                                  cfg.nms_distance == "squared", cfg.max_per_class)
                kept.append(candidate[keep])
            idx = torch.cat(kept)
            attributes = (attributes_from_logits(attr[s, idx], labels[s, idx]) if attr is not None
                          else default_attributes(labels[s, idx], boxes[s, idx, 7:9], cfg.moving_speed))
            per_sample[s].append(Detections(boxes[s, idx], scores[s, idx], labels[s, idx], attributes))
    return [_merge(parts, cfg.max_per_sample) for parts in per_sample]


def _merge(parts: list[Detections], limit: int) -> Detections:
    scores = torch.cat([p.scores for p in parts])
    order = torch.argsort(scores, descending=True, stable=True)[:limit]
    return Detections(
        boxes=torch.cat([p.boxes for p in parts])[order],
        scores=scores[order],
        labels=torch.cat([p.labels for p in parts])[order],
        attributes=torch.cat([p.attributes for p in parts])[order],
    )
