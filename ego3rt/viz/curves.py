"""Training curves from ``RUN/log.jsonl`` and the devkit's precision-recall curves of an evaluation.

Log records are those of :mod:`ego3rt.train.logging`: ``kind == "train"`` lines carry lr, loss,
the named losses and samples_per_s; ``kind == "eval"`` lines carry the metrics (nested dicts
such as ``{"detection": {"mAP": ...}}`` are flattened to ``detection.mAP``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ego3rt.classes import DETECTION_CLASSES
from ego3rt.errors import UserError
from ego3rt.viz.style import house_style, new_figure, save_figure

BOOKKEEPING = ("kind", "step", "epoch", "lr", "samples_per_s", "grad_norm")
# Evaluation metrics worth a curve (matched on the last dotted part of the flattened key).
CURVE_METRICS = ("mAP", "NDS", "mIoU")


def flatten(record: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Nested dict -> {dotted key: finite number}; non-numbers and NaN/inf are left out."""
    out: dict[str, float] = {}
    for key, value in record.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out[name] = float(value)
    return out


def split_log(records: list[dict[str, Any]]) -> tuple[dict[str, list[tuple[int, float]]], dict[str, list[tuple[int, float]]]]:
    """Series {name: [(step, value), ...]} of the train records and of the eval records."""
    train: dict[str, list[tuple[int, float]]] = {}
    evaluation: dict[str, list[tuple[int, float]]] = {}
    for record in records:
        kind = record.get("kind", "train")
        if "step" not in record or kind not in ("train", "eval"):
            continue
        target = train if kind == "train" else evaluation
        for key, value in flatten(record).items():
            if key not in ("kind", "step", "epoch"):
                target.setdefault(key, []).append((int(record["step"]), value))
    return train, evaluation


def group_sums(series: dict[str, list[tuple[int, float]]]) -> dict[str, list[tuple[int, float]]]:
    """Sum named losses by their first part (``det.car.heatmap`` -> ``det``; an undotted loss such as
    ``depth`` is a head of its own), step by step."""
    groups: dict[str, dict[int, float]] = {}
    for key, points in series.items():
        group = groups.setdefault(key.split(".")[0], {})
        for step, value in points:
            group[step] = group.get(step, 0.0) + value
    return {name: sorted(values.items()) for name, values in groups.items()}


@house_style
def render_training_curves(path: str | Path, records: list[dict[str, Any]], title: str = "training",
                           size_px: tuple[int, int] = (1500, 800)) -> Path:
    """Write losses (log scale: the total with per-head sums, and every named loss), learning rate,
    throughput, gradient norm and evaluation metrics against the step."""
    train, evaluation = split_log(records)
    if not train and not evaluation:
        raise UserError("log.jsonl: expected train or eval records with a step, found none")
    figure = new_figure(*size_px)
    axes = [figure.add_subplot(2, 3, i + 1) for i in range(6)]
    named = {k: v for k, v in train.items() if k not in BOOKKEEPING and k != "loss"}
    totals = {**({"loss": train["loss"]} if "loss" in train else {}), **group_sums(named)}
    panels = [
        (axes[0], totals, "loss (total and per-head sums)", True),
        (axes[1], named, "named losses", True),
        (axes[2], {k: train[k] for k in ("lr",) if k in train}, "learning rate", False),
        (axes[3], {k: train[k] for k in ("samples_per_s",) if k in train}, "throughput (samples/s)", False),
        (axes[4], {k: train[k] for k in ("grad_norm",) if k in train}, "gradient norm (before clipping)", True),
        (axes[5], {k: v for k, v in evaluation.items() if k.split(".")[-1] in CURVE_METRICS}, "evaluation", False),
    ]
    for ax, series, name, log_scale in panels:
        for key, points in sorted(series.items(), key=lambda kv: (kv[0] != "loss", kv[0])):
            steps, values = zip(*points)
            ax.plot(steps, values, marker="o" if len(points) < 20 else None, markersize=3,
                    linewidth=2.0 if key == "loss" else 1.0, label=key)
        if log_scale and series and all(v > 0 for pts in series.values() for _, v in pts):
            ax.set_yscale("log")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if series:
            ax.legend(fontsize=6 if len(series) > 6 else 7, loc="best", ncol=2 if len(series) > 8 else 1)
        else:
            ax.text(0.5, 0.5, "not logged", transform=ax.transAxes, ha="center", va="center", color="grey")
    figure.suptitle(title)
    figure.subplots_adjust(left=0.05, right=0.98, bottom=0.07, top=0.92, hspace=0.35, wspace=0.22)
    return save_figure(figure, path)


def load_metric_data(eval_dir: str | Path) -> tuple[Any, Any]:
    """The devkit's DetectionMetrics and DetectionMetricDataList from ``metrics_summary.json`` and
    ``metrics_details.json`` (as written by ``DetectionEval.main``) in ``eval_dir``."""
    from nuscenes.eval.detection.data_classes import DetectionMetricDataList, DetectionMetrics

    eval_dir = Path(eval_dir)
    paths = [eval_dir / "metrics_summary.json", eval_dir / "metrics_details.json"]
    for p in paths:
        if not p.is_file():
            raise UserError(f"{p}: not found (expected the devkit's evaluation output, with metric details)")
    summary, details = (json.loads(p.read_text()) for p in paths)
    return DetectionMetrics.deserialize(summary), DetectionMetricDataList.deserialize(details)


def write_metric_data(nusc: Any, results_path: str | Path, split: str, eval_dir: str | Path) -> Path:
    """Run the devkit's DetectionEval (detection_cvpr_2019) and write both json files to ``eval_dir``.

    For a results file scored elsewhere without its metric details. returns eval_dir.
    """
    import contextlib
    import io

    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    eval_dir = Path(eval_dir)
    eval_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.redirect_stdout(io.StringIO()):
        evaluator = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(results_path), split, str(eval_dir),
                                  verbose=False)
        metrics, md_list = evaluator.evaluate()
    summary = metrics.serialize()
    (eval_dir / "metrics_summary.json").write_text(json.dumps(summary, indent=2))
    (eval_dir / "metrics_details.json").write_text(json.dumps(md_list.serialize(), indent=2))
    return eval_dir


def draw_pr_curves(figure: Figure, metrics: Any, md_list: Any) -> list[Axes]:
    """One panel per detection class (devkit order), each distance threshold's curve drawn by the devkit."""
    from nuscenes.eval.detection.render import class_pr_curve

    cfg = metrics.cfg
    names = [n for n in DETECTION_CLASSES if n in cfg.class_names]
    cols = 5
    rows = math.ceil(len(names) / cols)
    axes = []
    for i, name in enumerate(names):
        ax = figure.add_subplot(rows, cols, i + 1)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.05)
        ax.axvline(cfg.min_recall, linestyle="--", color=(0.6, 0.6, 0.6), linewidth=0.8)
        ax.axhline(cfg.min_precision, linestyle="--", color=(0.6, 0.6, 0.6), linewidth=0.8)
        class_pr_curve(md_list, metrics, name, cfg.min_precision, cfg.min_recall, ax=ax)
        ax.set_title(f"{name}: AP {metrics.get_label_ap(name, cfg.dist_th_tp) * 100:.1f} @ {cfg.dist_th_tp:g} m", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("recall", fontsize=7)
        ax.set_ylabel("precision", fontsize=7)
        legend = ax.get_legend()
        if legend is not None:
            for text in legend.get_texts():
                text.set_fontsize(6)
        axes.append(ax)
    return axes


@house_style
def render_pr_curves(path: str | Path, eval_dir: str | Path, size_px: tuple[int, int] = (1500, 640)) -> Path:
    """Write the devkit's per-class precision-recall curves of the evaluation in ``eval_dir``."""
    metrics, md_list = load_metric_data(eval_dir)
    figure = new_figure(*size_px)
    draw_pr_curves(figure, metrics, md_list)
    figure.suptitle(f"precision-recall (nuScenes devkit, mAP {metrics.mean_ap:.3f}, NDS {metrics.nd_score:.3f})")
    figure.subplots_adjust(left=0.04, right=0.99, bottom=0.08, top=0.9, hspace=0.4, wspace=0.25)
    return save_figure(figure, path)
