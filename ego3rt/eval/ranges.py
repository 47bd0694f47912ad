"""Where a camera detector's boxes go wrong: AP by distance from the ego, and matching across the line of sight.

Both use the devkit's own matching (``nuscenes.eval.detection.algo.accumulate`` and ``calc_ap``) on the
evaluator's filtered ground truth and predictions; only the subsets and one distance function are ours.

**Distance bands.** Ground truth and predictions are split by the distance of their own centre from
the ego (the devkit's ``ego_dist``: the ego pose's origin, the rear axle) and each pair of parts is
scored like the whole split: the AP of a class is the mean over the devkit's four thresholds. A box
predicted at 25 m for a car at 45 m is then a false positive in one band and the car a miss in the
other. A class without ground truth in a band gets None there, not the devkit's AP 0.

**Line of sight.** Seen from the ego, a box centre lies on a ray; cameras fix that ray's direction
well and the distance along it badly. ``AP_2m`` is the devkit's AP at its 2 m centre-distance
threshold; ``AP_2m_across`` matches a prediction to a ground-truth box when its centre lies within
2 m of that box's ray (the distance across the line of sight, at any range on the same side of the
ego). ``AP_2m_across`` much higher than ``AP_2m`` says the boxes point at the objects but stand at the
wrong range: a depth failure, not a recognition one.

      ego ─────────────●──────────────▶ line of sight to a ground-truth centre ●
                       │ across (m)
                       ○ predicted centre (any distance along the ray)
"""

from __future__ import annotations

import math
from typing import Any

RANGE_BANDS: tuple[tuple[float, float], ...] = ((0.0, 20.0), (20.0, 30.0), (30.0, 50.0))  # metres, [low, high)
ACROSS_THRESHOLD = 2.0  # metres, the devkit's 2 m threshold applied across the line of sight


def band_name(low: float, high: float) -> str:
    return f"{low:g}-{high:g}m"


def across_line_of_sight(gt_box: Any, pred_box: Any) -> float:
    """Distance (m) of the predicted centre from the ray ego -> ground-truth centre, in the ground
    plane; inf when the prediction lies behind the ego as seen along that ray. Both boxes carry the
    devkit's ``ego_translation`` (``add_center_dist``): offsets from the ego in global axes, which the
    distance does not depend on."""
    gx, gy = gt_box.ego_translation[0], gt_box.ego_translation[1]
    px, py = pred_box.ego_translation[0], pred_box.ego_translation[1]
    norm = math.hypot(gx, gy)
    if norm == 0.0:  # a centre on the ego itself has no ray: plain centre distance
        return math.hypot(px, py)
    if gx * px + gy * py <= 0.0:
        return math.inf
    return abs(gx * py - gy * px) / norm


def _ap(gt_boxes: Any, pred_boxes: Any, name: str, dist_fcn: Any, threshold: float, cfg: Any) -> float:
    from nuscenes.eval.detection.algo import accumulate, calc_ap

    return float(calc_ap(accumulate(gt_boxes, pred_boxes, name, dist_fcn, threshold), cfg.min_recall, cfg.min_precision))


def _within(eval_boxes: Any, low: float, high: float) -> Any:
    """The boxes whose centre lies ``low <= ego_dist < high`` from the ego; every sample token kept."""
    from nuscenes.eval.common.data_classes import EvalBoxes

    part = EvalBoxes()
    for token in eval_boxes.sample_tokens:
        part.add_boxes(token, [b for b in eval_boxes[token] if low <= b.ego_dist < high])
    return part


def range_breakdown(gt_boxes: Any, pred_boxes: Any, cfg: Any, metrics: Any) -> dict[str, Any]:
    """gt_boxes, pred_boxes: the devkit's filtered EvalBoxes (``DetectionEval.gt_boxes`` / ``pred_boxes``,
    with ``ego_translation`` set); cfg: its DetectionConfig; metrics: the DetectionMetrics it computed
    from those boxes (``AP_2m`` is read from them, not matched again).

    returns {"bands": {"0-20m": {"num_gt", "num_pred", "mAP" (mean over the classes with ground truth
    in the band, None if none), "AP": {class: AP or None}}, "20-30m": ..., "30-50m": ...},
    "line_of_sight": {class: {"AP_2m", "AP_2m_across"}} (None for a class without ground truth)}.
    """
    from nuscenes.eval.common.utils import center_distance

    classes = list(cfg.class_names)
    bands: dict[str, Any] = {}
    for low, high in RANGE_BANDS:
        gt, pred = _within(gt_boxes, low, high), _within(pred_boxes, low, high)
        present = {b.detection_name for b in gt.all}
        ap = {name: (sum(_ap(gt, pred, name, center_distance, th, cfg) for th in cfg.dist_ths) / len(cfg.dist_ths)
                     if name in present else None) for name in classes}
        scored = [v for v in ap.values() if v is not None]
        bands[band_name(low, high)] = {"num_gt": len(gt.all), "num_pred": len(pred.all),
                                       "mAP": sum(scored) / len(scored) if scored else None, "AP": ap}
    present = {b.detection_name for b in gt_boxes.all}
    sight = {name: {"AP_2m": float(metrics.get_label_ap(name, 2.0)),
                    "AP_2m_across": _ap(gt_boxes, pred_boxes, name, across_line_of_sight, ACROSS_THRESHOLD, cfg)}
             if name in present else {"AP_2m": None, "AP_2m_across": None} for name in classes}
    return {"bands": bands, "line_of_sight": sight}
