"""Training and evaluation settings.

Defaults are the authors' schedule (see ``shared/notes/official-code.md``): AdamW lr 2.5e-4,
weight decay 0.01, backbone lr x 0.1, gradient clipping at 35, a linear warm-up of 500
iterations from 1/3 of the lr, then a cosine down to 4e-5, 24 epochs. Where we differ:

* every parameter group decays to its *own* minimum (the backbone to 0.1 x 4e-5); the
  authors multiply the absolute minimum into every group, so their backbone lr rises;
* the cosine is evaluated per optimiser step, not per epoch, so that an iteration budget
  (``max_steps``) and an epoch budget follow the same curve.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ego3rt.train.loss_config import AugmentConfig, DecodeConfig, LossConfig

# "det": detection only. "seg": segmentation only (the paper's single-task segmentation).
# "joint": detection + segmentation trained together. "seg_frozen": the paper's second
# stage: the representation and the detection head are frozen and only the segmentation
# head learns (start it from a detection checkpoint with ``init_from``).
TrainMode = Literal["det", "seg", "joint", "seg_frozen"]


@dataclass(frozen=True)
class TrainConfig:
    mode: TrainMode = "det"
    init_from: str = ""  # a checkpoint whose weights start the run (not its optimiser state)
    # Budget: max_steps > 0 (optimiser steps) overrides epochs.
    epochs: int = 24
    max_steps: int = 0
    batch_size: int = 1  # per process, per micro-step
    accumulate: int = 1  # micro-steps per optimiser step
    workers: int = 2
    seed: int = 0
    # Optimiser and schedule.
    lr: float = 2.5e-4
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.1
    min_lr: float = 4e-5  # the cosine's end for the base group; other groups end at min_lr x their mult
    warmup_steps: int = 500
    warmup_ratio: float = 1.0 / 3.0
    grad_clip: float = 35.0  # max global L2 norm; 0 disables clipping
    # Devices and precision.
    device: str = "auto"  # "auto" (CUDA when available), "cpu" or "cuda"
    # "auto": bf16 autocast on a CUDA device with bf16 and on a CPU with AMX / AVX512-BF16, else fp32
    # (see ego3rt.precision); "bf16": always (an error where the device lacks it); "fp32": never.
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    channels_last: bool = True  # convolutions in NHWC memory layout (faster on CPU and on GPUs)
    sync_bn: bool = True  # SyncBatchNorm when more than one CUDA process
    # Bookkeeping.
    log_every: int = 10  # optimiser steps between log lines
    checkpoint_every: int = 0  # optimiser steps between checkpoints (0: at each epoch end only)
    eval_every: int = 1  # epochs between evaluations (0: never); the best checkpoint is kept
    keep_checkpoints: int = 2  # most recent step checkpoints kept besides the best
    progress: bool = True  # tqdm bar on rank 0
    # Targets / losses and the BEV feature augmentation (their owners document the fields).
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        positive = {"batch_size": self.batch_size, "accumulate": self.accumulate, "keep_checkpoints": self.keep_checkpoints}
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"train.{name} must be >= 1, got {value}")
        non_negative = {"epochs": self.epochs, "max_steps": self.max_steps, "workers": self.workers,
                        "warmup_steps": self.warmup_steps, "log_every": self.log_every,
                        "checkpoint_every": self.checkpoint_every, "eval_every": self.eval_every}
        for name, value in non_negative.items():
            if value < 0:
                raise ValueError(f"train.{name} must be >= 0, got {value}")
        if self.epochs == 0 and self.max_steps == 0:
            raise ValueError("train.epochs or train.max_steps must be > 0")
        if not 0.0 < self.warmup_ratio <= 1.0:
            raise ValueError(f"train.warmup_ratio must be in (0, 1], got {self.warmup_ratio}")
        if not 0.0 <= self.min_lr <= self.lr:
            raise ValueError(f"train.min_lr must be in [0, train.lr], got {self.min_lr}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"train.device must be 'auto', 'cpu' or 'cuda', got {self.device!r}")
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"train.precision must be 'auto', 'fp32' or 'bf16', got {self.precision!r}")


@dataclass(frozen=True)
class EvalConfig:
    seg_threshold: float = 0.5
    batch_size: int = 1
    precision: Literal["auto", "fp32", "bf16"] = "auto"  # as train.precision, for eval / predict / visualize
    max_boxes_per_sample: int = 500  # the nuScenes detection challenge's limit
    decode: DecodeConfig = field(default_factory=DecodeConfig)
