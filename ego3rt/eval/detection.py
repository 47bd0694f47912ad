"""Detection metrics from the official referee: nuScenes' ``DetectionEval`` (config detection_cvpr_2019)."""

from __future__ import annotations

import contextlib
import copy
import io
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from ego3rt.errors import UserError
from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
from ego3rt.eval.overlap import REGIONS, SampleCameras, split_by_region
from ego3rt.eval.ranges import range_breakdown
from ego3rt.eval.results import finite_json, write_json
from ego3rt.eval.validate import load_results, validate_results

# devkit TP metric name -> the name in the paper's tables
TP_NAMES = {"trans_err": "ATE", "scale_err": "ASE", "orient_err": "AOE", "vel_err": "AVE", "attr_err": "AAE"}


def evaluate_detection(
    dataroot: str | Path,
    version: str,
    split: str,
    results_path: str | Path,
    out_dir: str | Path,
    nusc: Any = None,
    breakdown: bool = True,
) -> dict[str, Any]:
    """Score a results file with the devkit.

    returns {"mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE", "per_class": {class: {"AP",
    "ATE", ...}}, "num_samples", "num_gt", "num_pred", and (if ``breakdown``) "regions":
    {"non_overlap": {...same keys..., "classes_with_gt"}, "overlap": {...}}} (the devkit scores a class
    without ground truth in a region AP 0 / error 1, as it does for the whole split) and "ranges" (AP by
    distance from the ego and across the line of sight: :func:`ego3rt.eval.ranges.range_breakdown`);
    NaN (no such error for a class) is None.
    Also writes the devkit's own summary to ``out_dir/metrics_summary.json``.
    UserError for an unknown split, a malformed results file or a split without annotations.
    A results file with no boxes at all scores mAP 0 / NDS 0 (the devkit itself would crash on it).
    """
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    nusc = nusc if nusc is not None else open_nuscenes(dataroot, version)
    tokens = split_sample_tokens(nusc, split)
    num_pred = validate_results(load_results(results_path), tokens, source=str(results_path))
    _require_annotations(nusc, split, tokens)
    out_dir = Path(out_dir)
    cfg = config_factory("detection_cvpr_2019")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):  # devkit prints, tqdm bars
        if num_pred:
            evaluator = DetectionEval(nusc, cfg, str(results_path), split, str(out_dir), verbose=False)
        else:  # same loading and filtering of the ground truth, with no predictions
            evaluator = SimpleNamespace(cfg=cfg, verbose=False, gt_boxes=_filtered_gt(nusc, split, tokens, cfg))
            evaluator.pred_boxes = _empty_boxes(tokens)
        metrics = _evaluate(evaluator)
        result = {**summarize(metrics), "num_samples": len(tokens), "num_pred": num_pred,
                  "num_gt": len(evaluator.gt_boxes.all)}
        write_json(out_dir / "metrics_summary.json", finite_json(metrics.serialize()))
        if breakdown:
            cameras = SampleCameras(nusc)
            gt_parts = split_by_region(evaluator.gt_boxes, cameras)
            pred_parts = split_by_region(evaluator.pred_boxes, cameras)
            result["regions"] = {}
            for region in REGIONS:
                part = copy.copy(evaluator)
                part.gt_boxes, part.pred_boxes = gt_parts[region], pred_parts[region]
                result["regions"][region] = {
                    **summarize(_evaluate(part)),
                    "num_gt": len(gt_parts[region].all),
                    "num_pred": len(pred_parts[region].all),
                    "classes_with_gt": sorted({b.detection_name for b in gt_parts[region].all}),
                }
            result["ranges"] = range_breakdown(evaluator.gt_boxes, evaluator.pred_boxes, cfg, metrics)
    return finite_json(result)


def summarize(metrics: Any) -> dict[str, Any]:
    """devkit DetectionMetrics -> our flat summary (keys as in :func:`evaluate_detection`)."""
    s = metrics.serialize()
    out: dict[str, Any] = {"mAP": s["mean_ap"], "NDS": s["nd_score"]}
    out.update({f"m{short}": s["tp_errors"][name] for name, short in TP_NAMES.items()})
    out["per_class"] = {
        cls: {"AP": ap, **{short: s["label_tp_errors"][cls][name] for name, short in TP_NAMES.items()}}
        for cls, ap in s["mean_dist_aps"].items()
    }
    return out


def _evaluate(evaluator: Any) -> Any:
    """The devkit's accumulate / AP / TP-error computation on the evaluator's gt_boxes and pred_boxes."""
    from nuscenes.eval.detection.evaluate import DetectionEval

    return DetectionEval.evaluate(evaluator)[0]


def _require_annotations(nusc: Any, split: str, tokens: list[str]) -> None:
    from nuscenes.eval.detection.utils import category_to_detection_name

    for token in tokens:
        for ann in nusc.get("sample", token)["anns"]:
            if category_to_detection_name(nusc.get("sample_annotation", ann)["category_name"]) is not None:
                return
    raise UserError(f"--split {split}: has no detection annotations to evaluate against (use `ego3rt predict`)")


def _filtered_gt(nusc: Any, split: str, tokens: list[str], cfg: Any) -> Any:
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_gt, load_gt_of_sample_tokens
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.utils.splits import is_predefined_split

    if is_predefined_split(split):
        gt = load_gt(nusc, split, DetectionBox)
    else:
        gt = load_gt_of_sample_tokens(nusc, tokens, DetectionBox)
    return filter_eval_boxes(nusc, add_center_dist(nusc, gt), cfg.class_range)


def _empty_boxes(tokens: list[str]) -> Any:
    from nuscenes.eval.common.data_classes import EvalBoxes

    boxes = EvalBoxes()
    for token in tokens:
        boxes.add_boxes(token, [])
    return boxes
