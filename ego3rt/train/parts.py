"""What the training loop needs from the rest of ego3rt, gathered in one place.

:class:`TrainParts` is the seam between the generic loop (:mod:`ego3rt.train.loop`) and the
model, data, losses and evaluation. :func:`ego3rt_parts` returns the real ones; tests hand the
loop small stand-ins with the same shape.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ego3rt.train.distributed import DistInfo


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


def ego3rt_parts() -> TrainParts:
    """The real model, data, losses and evaluation of ego3rt."""
    raise NotImplementedError("wired in when ego3rt.model / ego3rt.data / ego3rt.train.losses land")
