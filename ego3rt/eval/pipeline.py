"""Evaluate a model on a split end to end: inference -> results.json -> DetectionEval + IoU -> metrics.json.

Used by ``ego3rt eval``, ``ego3rt predict`` and the training loop (``evaluate_for_training`` has
the signature of :attr:`ego3rt.train.parts.TrainParts.evaluate`). Under torchrun every rank infers
its share of the split from the cached index; only rank 0 opens the devkit's database, to write
the results and score them, and in training it lets it go afterwards (several GB on trainval).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ego3rt.eval.detection import evaluate_detection
from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
from ego3rt.eval.inference import Decoder, gather_outputs, run_inference
from ego3rt.eval.report import write_metrics
from ego3rt.eval.results import ResultsWriter
from ego3rt.eval.segmentation import SegmentationMeter


def infer_split(
    model: nn.Module,
    cfg: Any,
    split: str,
    device: torch.device | str,
    decode: Decoder | None,
    info: Any = None,
    loader: Any = None,
    meter: SegmentationMeter | None = None,
    progress: bool = False,
    check_split: bool = True,
) -> ResultsWriter | None:
    """Run the model over ``split`` (sharded over the processes); rank 0 gets every prediction.

    Returns the writer on rank 0 (its ``results`` stay empty when the model has no detection
    head), None on the other ranks. ``check_split``: resolve the split with the devkit first (a
    bad name fails before inference); training, whose split was checked at its start, skips it.
    """
    if check_split and (info is None or info.is_main):  # the other ranks: the cached index checks it (no database)
        split_sample_tokens(open_nuscenes(cfg.data.dataroot, cfg.data.version), split)
    if loader is None:
        from ego3rt.data import NuScenesDataset, build_loader

        distributed = info is not None and info.enabled
        # Samples lacking some trained cameras are scored with those slots masked (one warning names them).
        dataset = NuScenesDataset(cfg, split, train=False, allow_missing_cameras=True,
                                  raw_images=torch.device(device).type == "cuda")  # uint8 to a GPU, finished there
        loader = build_loader(cfg, split, train=False, batch_size=cfg.eval.batch_size, workers=cfg.train.workers,
                              distributed=distributed, dataset=dataset)
    from ego3rt.precision import autocast_dtype

    dtype = autocast_dtype(cfg.eval.precision, device, "eval.precision")
    writer = ResultsWriter(max_boxes=cfg.eval.max_boxes_per_sample)
    run_inference(model, loader, device, decode, writer, meter, progress=progress, dtype=dtype)
    return writer if gather_outputs(writer, meter, info) else None


def complete_and_write(writer: ResultsWriter, cfg: Any, split: str, out_path: str | Path) -> Path:
    """Give every sample of the split that the loader skipped (``data.skip_bad``) an empty list and write."""
    nusc = open_nuscenes(cfg.data.dataroot, cfg.data.version)
    for token in split_sample_tokens(nusc, split):
        writer.results.setdefault(token, [])
    return writer.write(out_path)


def evaluate_model(
    model: nn.Module,
    cfg: Any,
    split: str,
    out_dir: str | Path,
    device: torch.device | str,
    decode: Decoder | None,
    info: Any = None,
    loader: Any = None,
    progress: bool = False,
    extra: dict[str, Any] | None = None,
    check_split: bool = True,
) -> dict[str, Any] | None:
    """Detection metrics (DetectionEval + overlap breakdown) and map IoU of ``model`` on ``split``.

    Writes ``out_dir/results.json``, ``out_dir/metrics.json`` (and the devkit's summary). The
    detection part is present when the model has a detection head; the segmentation part when
    it has a segmentation head and the data has maps. Returns the metrics on rank 0, else None.
    """
    out_dir = Path(out_dir)
    meter = SegmentationMeter(threshold=cfg.eval.seg_threshold)
    writer = infer_split(model, cfg, split, device, decode, info, loader, meter, progress, check_split)
    if writer is None:
        return None
    metrics: dict[str, Any] = {"split": split, "version": cfg.data.version, **(extra or {})}
    if writer.results:
        results = complete_and_write(writer, cfg, split, out_dir / "results.json")
        nusc = open_nuscenes(cfg.data.dataroot, cfg.data.version)
        metrics["detection"] = evaluate_detection(cfg.data.dataroot, cfg.data.version, split, results, out_dir, nusc=nusc)
    segmentation = meter.compute()
    if segmentation["num_samples"]:
        metrics["segmentation"] = segmentation
    write_metrics(metrics, out_dir)
    return metrics


def headline(metrics: dict[str, Any]) -> dict[str, float]:
    """Flat scalars for logs: mAP, NDS, the TP errors, mIoU and per-class IoU."""
    flat: dict[str, float] = {}
    det = metrics.get("detection") or {}
    for key in ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE"):
        if isinstance(det.get(key), (int, float)):
            flat[key] = float(det[key])
    seg = metrics.get("segmentation") or {}
    if isinstance(seg.get("mIoU"), (int, float)):
        flat["mIoU"] = float(seg["mIoU"])
    for name, value in (seg.get("iou") or {}).items():
        if isinstance(value, (int, float)):
            flat[f"iou/{name}"] = float(value)
    return flat


def score(metrics: dict[str, float]) -> float:
    """The number to maximise when keeping the best checkpoint: NDS, else mIoU."""
    for key in ("NDS", "mIoU"):
        value = metrics.get(key)
        if isinstance(value, (int, float)) and math.isfinite(value):
            return float(value)
    return -math.inf


def check_evaluation(cfg: Any, info: Any) -> None:
    """:attr:`ego3rt.train.parts.TrainParts.check_evaluation`: what the first evaluation in training needs.

    The eval precision on this device and a validation split with samples: its index, built
    before the run started (:func:`ego3rt.data.prepare.prepare_training_data`), read from the
    cache without the devkit, so bad validation data fails before the first training step.
    """
    from ego3rt.data.index import load_index
    from ego3rt.data.prepare import check_split
    from ego3rt.precision import autocast_dtype

    autocast_dtype(cfg.eval.precision, info.device, "eval.precision")
    check_split(cfg, cfg.data.val_split, "data.val_split")
    load_index(cfg, cfg.data.val_split, skip_bad=cfg.data.skip_bad, allow_missing=True)


def evaluate_for_training(model: nn.Module, cfg: Any, info: Any, run_dir: str | Path, step: int) -> dict[str, float] | None:
    """:attr:`ego3rt.train.parts.TrainParts.evaluate`: full evaluation on ``data.val_split``.

    Writes ``RUN/eval/step_<step>/{results,metrics}.json``; returns :func:`headline` scalars on
    rank 0 (use :func:`score` to keep the best checkpoint), None elsewhere. The devkit's database,
    opened on rank 0 only, is released before training goes on.
    """
    from ego3rt.eval.devkit import release
    from ego3rt.eval.model_io import decoder_for

    out_dir = Path(run_dir) / "eval" / f"step_{step:08d}"
    decode = decoder_for(cfg) if cfg.model.det_head else None
    try:
        metrics = evaluate_model(model, cfg, cfg.data.val_split, out_dir, info.device, decode, info,
                                 extra={"step": step}, check_split=False)
    finally:
        release()
    return headline(metrics) if metrics is not None else None
