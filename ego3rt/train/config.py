"""Training and evaluation settings."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 1
    epochs: int = 24
    lr: float = 2.5e-4


@dataclass(frozen=True)
class EvalConfig:
    seg_threshold: float = 0.5
