"""The run report: ``RUN/report.md`` and a self-contained ``RUN/report.html`` (pictures inlined as base64).

``metrics`` has the layout of :mod:`ego3rt.eval.report`: ``{"detection": evaluate_detection(...),
"segmentation": SegmentationMeter.compute(), <other keys: split, checkpoint, ...>}``; any section
may be absent. Both files are built from the same tables, so they always agree.
"""

from __future__ import annotations

import base64
import html
import math
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from ego3rt.errors import UserError

Table = tuple[str, list[str], list[list[str]]]  # title, header, rows

_SUMMARY = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE")
_PER_CLASS = ("AP", "ATE", "ASE", "AOE", "AVE", "AAE")
_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml", ".gif": "image/gif"}


def _cell(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return "-" if value is None else str(value)
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.4f}"
    return str(value)


def metric_tables(metrics: dict[str, Any]) -> list[Table]:
    """The report's tables: run facts, detection summary (+ regions), per class, by distance, map segmentation."""
    tables: list[Table] = []
    facts = [[key, _cell(value)] for key, value in metrics.items() if not isinstance(value, (dict, list))]
    if facts:
        tables.append(("Run", ["key", "value"], facts))
    det = metrics.get("detection")
    if det:
        rows = [["all", *(_cell(det.get(k)) for k in _SUMMARY)]]
        rows += [[f"{region} ({part.get('num_gt', '?')} gt)", *(_cell(part.get(k)) for k in _SUMMARY)]
                 for region, part in det.get("regions", {}).items()]
        title = f"Detection (nuScenes DetectionEval, {det.get('num_samples', '?')} samples)"
        tables.append((title, ["", *_SUMMARY], rows))
        per_class = det.get("per_class", {})
        if per_class:
            tables.append(("Detection per class", ["class", *_PER_CLASS],
                           [[name, *(_cell(row.get(k)) for k in _PER_CLASS)] for name, row in per_class.items()]))
        ranges = det.get("ranges")
        if ranges:
            bands = ranges["bands"]
            rows = [[name, *(_cell(bands[b]["AP"].get(name)) for b in bands), _cell(sight["AP_2m"]), _cell(sight["AP_2m_across"])]
                    for name, sight in ranges["line_of_sight"].items()]
            rows.append(["mAP (classes present)", *(_cell(bands[b]["mAP"]) for b in bands), "", ""])
            tables.append(("Detection AP by distance from the ego, and at 2 m across the line of sight "
                           "(far above AP@2m: the right direction at the wrong distance)",
                           ["class", *(f"AP {b}" for b in bands), "AP@2m", "AP@2m across"], rows))
    seg = metrics.get("segmentation")
    if seg:
        rows = [[name, _cell(iou)] for name, iou in seg.get("iou", {}).items()]
        rows.append(["mean", _cell(seg.get("mIoU"))])
        title = f"Map segmentation IoU at threshold {seg.get('threshold', '?')} ({seg.get('num_samples', '?')} samples)"
        tables.append((title, ["class", "IoU"], rows))
    other = {k: v for k, v in metrics.items() if isinstance(v, dict) and k not in ("detection", "segmentation")}
    for name, section in other.items():
        tables.append((name, ["key", "value"], [[k, _cell(v)] for k, v in _flat(section).items()]))
    return tables


def _flat(section: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in section.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        elif not isinstance(value, list):
            out[f"{prefix}{key}"] = value
    return out


def _markdown_table(table: Table) -> str:
    title, header, rows = table
    lines = [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def _html_table(table: Table) -> str:
    title, header, rows = table
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<h3>{html.escape(title)}</h3>\n<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


CAPTIONS = {
    "bev": "BEV prediction: boxes filled in class colours with a heading line, map classes in colour, "
           "ground truth dashed; +x (forward) up, +y (left) to the left",
    "bev_ground_truth": "BEV ground truth: boxes and map classes",
    "cameras": "Camera views: predicted 3D boxes in class colours (thick front face), ground truth black dashed",
    "representation": "The 3D representation: the imaginary eyes' features (channel mean, PCA as RGB) "
                      "on their polar grid and resampled to BEV, ground truth outlined",
    "stats": "Where the objects of the split lie in BEV (heat map) and how many there are per class",
    "curves": "Training curves from log.jsonl",
    "pr_curves": "Precision-recall curves per class and distance threshold (nuScenes devkit)",
}


def _caption(picture: Path) -> str:
    """A sentence for the pictures :mod:`ego3rt.viz` writes (``index<I>_`` prefix: another sample), else the name."""
    stem, sample = picture.stem, ""
    head, _, rest = stem.partition("_")
    if head.startswith("index") and head[5:].isdigit() and rest:
        stem, sample = rest, f"Sample {head[5:]} of the split. "
    return sample + CAPTIONS.get(stem, stem.replace("_", " "))


_STYLE = ("body{font-family:sans-serif;max-width:1500px;margin:2em auto;padding:0 1em}"
          "table{border-collapse:collapse;margin-bottom:1.5em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
          "td:first-child,th:first-child{text-align:left}figure{margin:1.5em 0}img{max-width:100%}")


def write_report(run_dir: str | Path, metrics: dict[str, Any], pictures: list[Path]) -> tuple[Path, Path]:
    """Write ``run_dir/report.md`` (pictures linked relative to the run) and ``run_dir/report.html``
    (pictures embedded, nothing else needed to open it). returns (report.md, report.html)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    pictures = [Path(p) for p in pictures]
    for picture in pictures:
        if not picture.is_file():
            raise UserError(f"pictures: {picture} not found (expected a picture file to put in the report)")
        if picture.suffix.lower() not in _MIME:
            raise UserError(f"pictures: {picture} is not one of {', '.join(sorted(_MIME))}")
    tables = metric_tables(metrics)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    title = f"ego3rt run report: {run_dir.resolve().name}"

    md = [f"# {title}", "", f"Written {stamp}.", "", "## Metrics", ""]
    md += [_markdown_table(t) + "\n" for t in tables] or ["No metrics were recorded.\n"]
    md += ["## Pictures", ""]
    for picture in pictures:
        relative = Path(os.path.relpath(picture.resolve(), run_dir.resolve())).as_posix()
        md += [f"![{picture.stem}]({relative})", "", f"*{_caption(picture)}*", ""]
    md_path = run_dir / "report.md"
    md_path.write_text("\n".join(md))

    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             f"<style>{_STYLE}</style></head><body>", f"<h1>{html.escape(title)}</h1>", f"<p>Written {stamp}.</p>",
             "<h2>Metrics</h2>"]
    parts += [_html_table(t) for t in tables] or ["<p>No metrics were recorded.</p>"]
    parts.append("<h2>Pictures</h2>")
    for picture in pictures:
        data = base64.b64encode(picture.read_bytes()).decode("ascii")
        mime = _MIME[picture.suffix.lower()]
        parts.append(f"<figure><img src='data:{mime};base64,{data}' alt='{html.escape(_caption(picture))}'>"
                     f"<figcaption>{html.escape(_caption(picture))}</figcaption></figure>")
    parts.append("</body></html>")
    html_path = run_dir / "report.html"
    html_path.write_text("\n".join(parts))
    return md_path, html_path


def run_pictures(run_dir: str | Path, eval_dir: str | Path | None = None, out_dir: str | Path | None = None) -> list[Path]:
    """Write the run-level pictures there is data for into ``out_dir`` (default ``run_dir/pictures``):
    ``curves.png`` from ``run_dir/log.jsonl`` and ``pr_curves.png`` from the devkit's metric details
    in ``eval_dir``. returns their paths."""
    from ego3rt.train.logging import LOG_NAME, read_log
    from ego3rt.viz.curves import render_pr_curves, render_training_curves

    run_dir = Path(run_dir)
    folder = Path(out_dir) if out_dir is not None else run_dir / "pictures"
    out: list[Path] = []
    log = run_dir / LOG_NAME
    if log.is_file() and read_log(log):
        out.append(render_training_curves(folder / "curves.png", read_log(log),
                                          title=f"training curves of {'/'.join(run_dir.resolve().parts[-2:])}"))
    if eval_dir is not None and (Path(eval_dir) / "metrics_details.json").is_file():
        out.append(render_pr_curves(folder / "pr_curves.png", eval_dir))
    return out
