"""A checkpoint's pictures: one sample's BEV / cameras / 3D representation, the split's statistics,
the run's training curves and (given the devkit's metric details) its precision-recall curves."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import torch

from ego3rt.errors import UserError


def visualize_checkpoint(checkpoint: str | Path, data: str | Path, out: str | Path, *, split: str | None = None,
                         sample: str | None = None, index: int | Sequence[int] = 0, version: str | None = None,
                         device: str = "auto", score_threshold: float = 0.3, with_gt: bool = True, pca: bool = True,
                         stats: bool = True, eval_dir: str | Path | None = None) -> dict[str, Any]:
    """Write the pictures into ``out``.

    index: one split position or several (``sample``, a token, replaces the first); the first
    sample's pictures are named bev, bev_ground_truth, cameras, representation, the others'
    ``index<I>_bev`` and so on. returns {"sample": first token, "index": its position, "split",
    "step": checkpoint step, "pictures": {name: path}} with, besides those, stats, curves and
    pr_curves (those there is data for).
    """
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.eval.model_io import load_run
    from ego3rt.viz.report import run_pictures

    if not 0.0 <= score_threshold <= 1.0:
        raise UserError(f"--score-threshold: expected a score in [0, 1], got {score_threshold}")
    out = Path(out)
    options = SimpleNamespace(data=str(data), version=version, batch_size=None, workers=None, device=device)
    model, cfg, state = load_run(checkpoint, options)
    split = split or cfg.data.val_split
    dataset = NuScenesDataset(cfg, split, train=False, allow_missing_cameras=True)
    indices = [index] if isinstance(index, int) else list(index)
    positions = [sample_position(dataset, sample, indices[0], split)]
    positions += [sample_position(dataset, None, i, split) for i in indices[1:]]
    tokens, written = [], []
    for n, position in enumerate(positions):
        token, pictures = draw_model_sample(model, cfg, dataset, position, out, prefix="" if n == 0 else f"index{position}_",
                                            with_gt=with_gt, score_threshold=score_threshold, pca=pca)
        tokens.append(token)
        written += pictures
    if stats:
        written.append(split_statistics(out / "stats.png", cfg, split))
    details = metric_details(eval_dir, cfg, split, out / "devkit_metrics") if eval_dir is not None else None
    run_dir = run_dir_of(Path(state["path"]))
    if run_dir is not None:
        written += run_pictures(run_dir, details, out_dir=out)
    elif details is not None:
        from ego3rt.viz.curves import render_pr_curves

        written.append(render_pr_curves(out / "pr_curves.png", details))
    return {"sample": tokens[0], "index": positions[0], "split": split, "step": state["step"],
            "pictures": {path.stem: path for path in written}}


def draw_model_sample(model: Any, cfg: Any, dataset: Any, position: int, out: Path, prefix: str = "", *,
                      with_gt: bool = True, score_threshold: float = 0.3, pca: bool = True) -> tuple[str, list[Path]]:
    """Run ``model`` on sample ``position`` of ``dataset`` and draw it (see :func:`render_sample`).

    returns (sample token, picture paths).
    """
    from ego3rt.data.batch import collate
    from ego3rt.eval.model_io import decoder_for
    from ego3rt.viz.sample import render_sample

    from ego3rt.precision import autocast, autocast_dtype

    batch = collate([dataset[position]])
    model_device = next(model.parameters()).device
    eyes = getattr(model, "eyes", None)
    dtype = autocast_dtype(getattr(getattr(cfg, "eval", None), "precision", "fp32"), model_device, "eval.precision")
    with torch.no_grad():
        with autocast(model_device, dtype):
            output = model(batch.images.to(model_device), batch.cameras.to(model_device))
        bev_features = eyes.to_bev(output.polar[:1].float())[0] if eyes is not None else None
    polar = output.polar[0] if output.polar is not None else None  # the lss / oft baselines have no eyes
    detections = decoder_for(cfg)(output.det)[0] if output.det else None
    polar_grid = eyes.polar if eyes is not None and getattr(eyes, "layout", "polar") == "polar" else None
    pictures = render_sample(
        out, cfg, batch, 0, detections=detections, seg_logits=None if output.seg is None else output.seg[0],
        polar=polar, bev_features=bev_features, polar_grid=polar_grid, with_gt=with_gt,
        score_threshold=score_threshold, pca=pca, prefix=prefix,
    )
    return batch.sample_tokens[0], pictures


def sample_position(dataset: Any, token: str | None, index: int, split: str) -> int:
    """The dataset position of sample ``token`` (or of ``index``); UserError when there is none."""
    if len(dataset) == 0:
        raise UserError(f"--split {split}: has no samples")
    if token is not None:
        tokens = [record["token"] for record in dataset.records]
        if token not in tokens:
            raise UserError(f"--sample {token}: not a sample of split {split}")
        return tokens.index(token)
    if not 0 <= index < len(dataset):
        raise UserError(f"--index {index}: expected 0..{len(dataset) - 1} (split {split} has {len(dataset)} samples)")
    return index


def metric_details(eval_dir: str | Path, cfg: Any, split: str, scratch: Path) -> Path | None:
    """The folder holding the devkit's metric details of the evaluation in ``eval_dir``.

    ``eval_dir`` itself when it has ``metrics_details.json``; else, when it has a ``results.json``
    with at least one box, the devkit re-scores it into ``scratch``; else None (no PR curves).
    """
    import json

    from ego3rt.eval.devkit import open_nuscenes
    from ego3rt.viz.curves import write_metric_data

    eval_dir = Path(eval_dir)
    if (eval_dir / "metrics_details.json").is_file():
        return eval_dir
    results = eval_dir / "results.json"
    if not results.is_file():
        raise UserError(f"--eval-dir {eval_dir}: has neither metrics_details.json nor results.json")
    if not any(json.loads(results.read_text()).get("results", {}).values()):
        return None  # no boxes at all: the devkit cannot score it, and there is no curve to draw
    return write_metric_data(open_nuscenes(cfg.data.dataroot, cfg.data.version), results, split, scratch)


def split_statistics(path: Path, cfg: Any, split: str) -> Path:
    """The heat map of object centres (1 m cells over the run's BEV range) and per-class counts of ``split``."""
    from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
    from ego3rt.geometry.grid import BevGrid
    from ego3rt.viz.stats import class_counts, location_heatmap, object_locations, render_stats

    nusc = open_nuscenes(cfg.data.dataroot, cfg.data.version)
    xy, labels = object_locations(nusc, split_sample_tokens(nusc, split))
    half = cfg.grid.half_extent
    grid = BevGrid.square(half, 1.0 if float(2 * half).is_integer() else cfg.grid.det_resolution)
    return render_stats(path, location_heatmap(xy, grid), class_counts(labels), grid, title=f"split {split}")


def run_dir_of(checkpoint: Path) -> Path | None:
    """RUN for a checkpoint at RUN/checkpoints/step_N (None for a checkpoint kept elsewhere)."""
    return checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else None
