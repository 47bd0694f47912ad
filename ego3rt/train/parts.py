"""What the training loop needs from the rest of ego3rt, gathered in one place.

:class:`TrainParts` is the seam between the generic loop (:mod:`ego3rt.train.loop`) and the
model, data, losses and evaluation. :func:`ego3rt_parts` returns the real ones; tests hand the
loop small stand-ins with the same shape.

Training modes (``train.mode``)::

    det         detection head trained (a segmentation head, if built, is frozen)
    seg         segmentation head trained with the representation (a detection head is frozen)
    joint       both heads and the representation, losses summed
    seg_frozen  the paper's second stage: representation + detection head frozen (and kept in
                eval mode, so their BatchNorm statistics stay), only the segmentation head learns
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ego3rt.errors import UserError
from ego3rt.train.distributed import DistInfo, unwrap

DET_MODES, SEG_MODES = ("det", "joint"), ("seg", "joint", "seg_frozen")


@dataclass(frozen=True)
class TrainParts:
    # cfg -> the model (on the CPU, freshly initialised)
    build_model: Callable[[Any], nn.Module]
    # (cfg, split, train, batch_size, workers, distributed) -> DataLoader
    build_loader: Callable[..., Any]
    # (model, batch, device, cfg) -> named scalar losses, already weighted; their sum is minimised
    losses: Callable[[nn.Module, Any, torch.device, Any], dict[str, torch.Tensor]]
    # model -> the parameters trained at lr x backbone_lr_mult
    backbone_parameters: Callable[[nn.Module], Iterable[nn.Parameter]]
    # (model, mode) -> sets requires_grad for the training mode (e.g. the seg_frozen stage)
    freeze: Callable[[nn.Module, str], None]
    # (model, cfg, info, run_dir, step) -> metrics on rank 0 (None elsewhere); None: no evaluation
    evaluate: Callable[[nn.Module, Any, DistInfo, Path, int], dict[str, float] | None] | None = None
    # metrics -> a number to maximise, for keeping the best checkpoint
    score: Callable[[dict[str, float]], float] | None = None
    # (model, mode) -> puts the model in training mode (frozen parts may stay in eval mode)
    train_mode: Callable[[nn.Module, str], None] | None = None
    # (cfg, info) -> None, before the first step when evaluations will run: UserError for an
    # evaluation setting or validation split that would make the first evaluation fail
    check_evaluation: Callable[[Any, DistInfo], None] | None = None
    # (cfg, evaluates) -> None, in every process before the process group and any CUDA work:
    # build (or require) the caches the loaders read, e.g. the data index; must be safe to run
    # in all ranks at once
    prepare_data: Callable[[Any, bool], None] | None = None


def _frozen_modules(model: nn.Module, mode: str) -> list[nn.Module]:
    if mode == "seg_frozen":
        return [*model.representation_modules(), *([model.det_head] if model.det_head is not None else [])]
    if mode == "det":
        return [model.seg_head] if model.seg_head is not None else []
    if mode == "seg":
        return [model.det_head] if model.det_head is not None else []
    return []


def freeze(model: nn.Module, mode: str) -> None:
    """requires_grad False on what ``mode`` does not train; UserError when a needed head is missing."""
    if mode in DET_MODES and model.det_head is None:
        raise UserError(f"train.mode '{mode}': needs a detection head (set model.det_head=true)")
    if mode in SEG_MODES and model.seg_head is None:
        raise UserError(f"train.mode '{mode}': needs a segmentation head (set model.seg_head=true)")
    for module in _frozen_modules(model, mode):
        module.requires_grad_(False)


def train_mode(model: nn.Module, mode: str) -> None:
    model.train()
    if mode == "seg_frozen":
        for module in _frozen_modules(unwrap(model), mode):
            module.eval()


class Ego3rtLosses:
    """(model, batch, device, cfg) -> the weighted detection and/or segmentation terms of ``train.mode``."""

    def __call__(self, model: nn.Module, batch: Any, device: torch.device, cfg: Any) -> dict[str, torch.Tensor]:
        from ego3rt.train.losses import DetectionLoss, SegmentationLoss
        from ego3rt.train.targets import build_targets

        mode, loss_cfg = cfg.train.mode, cfg.train.loss
        batch = batch.to(device)
        boxes, maps, valid, bev_from_aug = batch.boxes, batch.maps, None, None
        if cfg.train.augment.enabled:  # drawn from the global RNG, which checkpoints capture
            from ego3rt.train.augment import BevAugmentation

            aug = BevAugmentation.draw(len(batch.boxes), cfg.train.augment)
            bev_from_aug, boxes = aug.bev_from_aug.to(device), aug.boxes(batch.boxes)
            if maps is not None:
                maps, valid = aug.maps(maps, cfg.grid.seg)
        out = model(batch.images, batch.cameras, bev_from_aug)
        terms: dict[str, torch.Tensor] = {}
        if mode in DET_MODES:
            attributes = batch.attributes if cfg.model.attr_head else None
            targets = build_targets(boxes, batch.labels, cfg.grid.det, loss_cfg, attributes)
            terms.update(DetectionLoss(loss_cfg)(out.det, targets))
            terms.pop("det.total")
        if mode in SEG_MODES:
            if maps is None:
                raise UserError(f"data: {cfg.data.dataroot} has no map targets (maps/expansion), but train.mode '{mode}' needs them")
            terms.update(SegmentationLoss(loss_cfg)(out.seg, maps, valid))
            terms.pop("seg.total")
        if out.depth is not None and mode != "seg_frozen" and loss_cfg.depth_weight > 0:
            from ego3rt.train.depth import depth_loss, depth_targets

            if batch.points is None:
                raise ValueError("batch.points: model.depth_head needs the lidar points of the training samples")
            target = depth_targets(batch.points, batch.cameras, tuple(out.depth.shape[-2:]), batch.content_hw)
            terms["depth"] = loss_cfg.depth_weight * depth_loss(out.depth, target, cfg.model.depth_head)
        if out.perspective is not None and mode != "seg_frozen" and loss_cfg.perspective_weight > 0:
            from ego3rt.train.perspective import perspective_loss, perspective_targets

            target = perspective_targets(batch.boxes, batch.labels, batch.cameras, tuple(out.perspective.shape[-2:]),
                                         cfg.model.perspective_head, batch.content_hw)
            for name, value in perspective_loss(out.perspective, target, loss_cfg.focal_alpha, loss_cfg.focal_gamma).items():
                terms[f"perspective.{name}"] = loss_cfg.perspective_weight * value
        return terms


def ego3rt_parts() -> TrainParts:
    """The real model, data, losses and evaluation of ego3rt."""
    from ego3rt.data import build_loader
    from ego3rt.data.prepare import prepare_training_data
    from ego3rt.eval.pipeline import check_evaluation, evaluate_for_training, score
    from ego3rt.model import build_model

    def loader(cfg: Any, split: str, train: bool, batch_size: int, workers: int, distributed: bool) -> Any:
        from ego3rt.train.distributed import pick_device

        # On a GPU the workers send uint8 images and the device finishes them (ego3rt.data.raw_images);
        # on the CPU the workers finish them, in parallel with the training step.
        raw = pick_device(cfg.train.device).type == "cuda"
        return build_loader(cfg, split, train, batch_size, workers, distributed, seed=cfg.train.seed, raw_images=raw)

    return TrainParts(build_model=build_model, build_loader=loader, losses=Ego3rtLosses(),
                      backbone_parameters=lambda model: model.backbone_parameters(), freeze=freeze,
                      evaluate=evaluate_for_training, score=score, train_mode=train_mode,
                      check_evaluation=check_evaluation, prepare_data=prepare_training_data)
