"""AdamW with a slower backbone, and the warm-up + cosine learning-rate schedule.

The schedule is one multiplicative factor shared by every parameter group, so each group
follows the same curve scaled by its own base lr and therefore ends at its own minimum::

    lr_g(t) = base_g * warmup(t) * cosine(t)
    cosine(t) = r + (1 - r) * (1 + cos(pi * t / T)) / 2,        r = min_lr / lr
    warmup(t) = 1 - (1 - warmup_ratio) * (1 - t / warmup_steps)  for t < warmup_steps, else 1

(mmcv's "linear" warm-up multiplies the regular lr the same way.) With the defaults the
base group goes 2.5e-4 -> 4e-5 and the backbone group 2.5e-5 -> 4e-6.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn

from ego3rt.train.config import TrainConfig


def lr_factor(step: int, total_steps: int, cfg: TrainConfig) -> float:
    """The schedule's multiplier of every group's base lr before optimiser step ``step`` (0-based)."""
    if total_steps < 1:
        raise ValueError(f"total_steps must be >= 1, got {total_steps}")
    progress = min(max(step, 0), total_steps) / total_steps
    floor = cfg.min_lr / cfg.lr
    cosine = floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
    if step < cfg.warmup_steps:
        cosine *= 1.0 - (1.0 - cfg.warmup_ratio) * (1.0 - step / cfg.warmup_steps)
    return cosine


def parameter_groups(model: nn.Module, backbone: Iterable[nn.Parameter], cfg: TrainConfig) -> list[dict]:
    """Two AdamW groups, "backbone" (lr x backbone_lr_mult) and "rest"; frozen parameters are left out.

    Weight decay applies to every trainable parameter, as in the authors' config.
    """
    backbone_ids = {id(p) for p in backbone}
    groups: dict[str, list[nn.Parameter]] = {"backbone": [], "rest": []}
    for parameter in model.parameters():
        if parameter.requires_grad:
            groups["backbone" if id(parameter) in backbone_ids else "rest"].append(parameter)
    mult = {"backbone": cfg.backbone_lr_mult, "rest": 1.0}
    return [{"name": name, "params": params, "lr": cfg.lr * mult[name], "weight_decay": cfg.weight_decay}
            for name, params in groups.items() if params]


def build_optimizer(model: nn.Module, backbone: Iterable[nn.Parameter], cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters of ``model``; ``backbone`` lists the slower ones."""
    groups = parameter_groups(model, backbone, cfg)
    if not groups:
        raise ValueError("model: no trainable parameters (is everything frozen?)")
    return _adamw(groups, cfg)


def _adamw(groups: list[dict], cfg: TrainConfig) -> torch.optim.AdamW:
    """torch's fused AdamW where it has one for the parameters' device (CPU and CUDA in torch >= 2.4:
    one kernel over all tensors; on the CPU 3-7x faster than the default per-tensor loop, which took
    about 4 % of a tiny-preset step of 2 samples), else the default implementation. The same update rule."""
    devices = {p.device.type for group in groups for p in group["params"]}
    floating = all(p.is_floating_point() for group in groups for p in group["params"])
    if floating and devices <= {"cpu", "cuda"}:
        try:
            return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        except (RuntimeError, TypeError, ValueError):  # a torch without this device's fused kernel
            pass
    return torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)


def build_scheduler(optimizer: torch.optim.Optimizer, total_steps: int, cfg: TrainConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """The warm-up + cosine schedule; call ``.step()`` once after every optimiser step."""

    def factor(step: int) -> float:
        return lr_factor(step, total_steps, cfg)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
