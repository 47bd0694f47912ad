"""The printed metrics table and ``metrics.json``.

``metrics`` is {"detection": evaluate_detection(...) or absent, "segmentation":
SegmentationMeter.compute() or absent, plus any extra keys (split, checkpoint, ...)}.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ego3rt.eval.results import finite_json, write_json

_SUMMARY = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE")
_PER_CLASS = ("AP", "ATE", "ASE", "AOE", "AVE", "AAE")


def _fmt(value: Any, width: int = 6) -> str:
    return f"{value:>{width}.3f}" if isinstance(value, (int, float)) else f"{'-':>{width}}"


def format_metrics(metrics: dict[str, Any]) -> str:
    """A plain-text table: detection summary, per-class APs and errors, overlap breakdown, map IoUs."""
    lines: list[str] = []
    det = metrics.get("detection")
    if det:
        lines.append(f"Detection (nuScenes DetectionEval, detection_cvpr_2019; {det.get('num_samples', '?')} samples)")
        lines.append(f"{'':<22}" + "".join(f"{k:>7}" for k in _SUMMARY))
        lines.append(f"{'all':<22}" + "".join(" " + _fmt(det.get(k)) for k in _SUMMARY))
        for region, part in det.get("regions", {}).items():
            label = f"{region} ({part.get('num_gt', 0)} gt)"
            lines.append(f"{label:<22}" + "".join(" " + _fmt(part.get(k)) for k in _SUMMARY))
        lines.append("")
        lines.append(f"{'class':<22}" + "".join(f"{k:>7}" for k in _PER_CLASS))
        for name, row in det.get("per_class", {}).items():
            lines.append(f"{name:<22}" + "".join(" " + _fmt(row.get(k)) for k in _PER_CLASS))
    seg = metrics.get("segmentation")
    if seg:
        if lines:
            lines.append("")
        lines.append(f"Map segmentation IoU at threshold {seg['threshold']} ({seg.get('num_samples', '?')} samples)")
        best = seg.get("sweep", {}).get("best", {})
        lines.append(f"{'class':<22}{'IoU':>7}{'best IoU (sweep)':>20}")
        for name, iou in seg["iou"].items():
            b = best.get(name, {})
            sweep = f"{_fmt(b.get('iou'))} @ {b['threshold']:.2f}" if b.get("threshold") is not None else "-"
            lines.append(f"{name:<22} {_fmt(iou)}{sweep:>20}")
        lines.append(f"{'mean':<22} {_fmt(seg.get('mIoU'))}")
        lines.append("(the sweep picks each class's threshold on this split itself: an optimistic bound, not a result)")
    return "\n".join(lines)


def write_metrics(metrics: dict[str, Any], out_dir: str | Path) -> Path:
    """Write ``out_dir/metrics.json`` (strict JSON, NaN as null) and return its path."""
    return write_json(Path(out_dir) / "metrics.json", finite_json(metrics))
