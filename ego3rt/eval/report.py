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
        if det.get("ranges"):
            lines += ["", *format_ranges(det["ranges"])]
    seg = metrics.get("segmentation")
    if seg:
        if lines:
            lines.append("")
        lines.append(f"Map segmentation IoU at threshold {seg['threshold']} ({seg.get('num_samples', '?')} samples)")
        best = seg.get("sweep", {}).get("best", {})
        lines.append(f"{'class':<22}{'IoU':>7}{'best IoU (sweep)':>20}")
        absent = [name for name, share in seg.get("truth_fraction", {}).items() if share == 0]
        for name, iou in seg["iou"].items():
            b = best.get(name, {})
            sweep = f"{_fmt(b.get('iou'))} @ {b['threshold']:.2f}" if b.get("threshold") is not None else "-"
            lines.append(f"{name:<22} {_fmt(iou)}{sweep:>20}" + ("   (none in the ground truth)" if name in absent else ""))
        undefined = [name for name, iou in seg["iou"].items() if iou is None]
        counted = f" (over {len(seg['iou']) - len(undefined)} of {len(seg['iou'])} classes)" if undefined else ""
        lines.append(f"{'mean':<22} {_fmt(seg.get('mIoU'))}{counted}")
        lines.append("(the sweep picks each class's threshold on this split itself: an optimistic bound, not a result)")
        zero = [name for name in absent if name not in undefined]
        if zero:
            lines.append(f"({', '.join(zero)}: no pixel of the split's ground truth, so every predicted pixel is a false "
                         "positive and its IoU is 0; the mean includes it)")
        if undefined:
            lines.append(f"({', '.join(undefined)}: neither in the ground truth nor predicted at {seg['threshold']}, so no "
                         "IoU; the mean leaves it out)")
    return "\n".join(lines)


def format_ranges(ranges: dict[str, Any]) -> list[str]:
    """The table of :func:`ego3rt.eval.ranges.range_breakdown`: per class, AP in each distance band, AP at
    2 m and AP at 2 m across the line of sight."""
    bands = ranges["bands"]
    header = [*bands, "AP@2m", "across"]
    lines = ["AP by distance from the ego (each band scores its own boxes) and at 2 m across the line of sight",
             f"{'class':<22}" + "".join(f"{k:>8}" for k in header)]
    for name, sight in ranges["line_of_sight"].items():
        cells = [bands[b]["AP"].get(name) for b in bands] + [sight["AP_2m"], sight["AP_2m_across"]]
        lines.append(f"{name:<22}" + "".join("  " + _fmt(v) for v in cells))
    lines.append(f"{'mAP (classes present)':<22}" + "".join("  " + _fmt(bands[b]["mAP"]) for b in bands))
    lines.append("(across: a box matches within 2 m of the ray from the ego to the object, at any range; "
                 "far above AP@2m means the right direction at the wrong distance)")
    return lines


def write_metrics(metrics: dict[str, Any], out_dir: str | Path) -> Path:
    """Write ``out_dir/metrics.json`` (strict JSON, NaN as null) and return its path."""
    return write_json(Path(out_dir) / "metrics.json", finite_json(metrics))
