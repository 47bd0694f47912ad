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

import math
from dataclasses import dataclass, field
from typing import Literal

from ego3rt.config.checks import all_non_negative, at_least, in_range, non_negative, positive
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
    # Budget: max_steps > 0 (optimiser steps) overrides epochs. Epochs may be a fraction: the run then stops
    # within its last epoch, after round(epochs x steps per epoch) steps.
    epochs: float = 24
    max_steps: int = 0
    batch_size: int = 1  # per process, per micro-step
    accumulate: int = 1  # micro-steps per optimiser step
    workers: int = -1  # loader processes per rank; -1: this rank's share of the CPUs less one, 1..8
    seed: int = 0
    # Optimiser and schedule.
    lr: float = 2.5e-4
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.1
    min_lr: float = 4e-5  # the cosine's end for the base group; other groups end at min_lr x their mult
    warmup_steps: int = 500
    warmup_ratio: float = 1.0 / 3.0
    grad_clip: float = 35.0  # max global L2 norm; 0 disables clipping
    # > 0: the run keeps an exponential moving average of its weights (decay per optimiser step, warmed up
    # over the first steps: ego3rt.train.ema) and evaluates and saves the average; 0: the live weights.
    ema_decay: float = 0.0
    # Devices and precision.
    device: str = "auto"  # "auto" (CUDA when available), "cpu" or "cuda"
    # "auto": bf16 autocast on a CUDA device with bf16 and on a CPU with AMX / AVX512-BF16, else fp32
    # (see ego3rt.precision); "bf16": always (an error where the device lacks it); "fp32": never.
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    channels_last: bool = True  # convolutions in NHWC memory layout (faster on CPU and on GPUs)
    sync_bn: bool = True  # SyncBatchNorm when more than one CUDA process
    # Seconds a process waits in a collective for the others (torch.distributed's timeout, NCCL's
    # default being 600): long enough for rank 0 to score a full validation set with the devkit.
    dist_timeout: float = 1800.0
    # Bookkeeping.
    log_every: int = 10  # optimiser steps between log lines
    checkpoint_every: int = 0  # optimiser steps between checkpoints (0: at each epoch end only)
    eval_every: int = 1  # epochs between evaluations (0: never); the best checkpoint is kept
    keep_checkpoints: int = 2  # most recent step checkpoints kept besides the best
    progress: bool = True  # tqdm bar on rank 0
    # Targets / losses and the BEV feature augmentation (their owners document the fields).
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def total_steps(self, steps_per_epoch: int) -> int:
        """The run's optimiser steps: max_steps, else round(epochs x steps_per_epoch), at least 1."""
        return self.max_steps or max(1, round(self.epochs * steps_per_epoch))

    def __post_init__(self) -> None:
        at_least(1, batch_size=self.batch_size, accumulate=self.accumulate, keep_checkpoints=self.keep_checkpoints)
        at_least(-1, workers=self.workers)
        at_least(0, max_steps=self.max_steps, seed=self.seed,
                 warmup_steps=self.warmup_steps, log_every=self.log_every, checkpoint_every=self.checkpoint_every,
                 eval_every=self.eval_every)
        if not (math.isfinite(self.epochs) and self.epochs >= 0):
            raise ValueError(f"epochs: expected a finite number >= 0, got {self.epochs}")
        if self.epochs == 0 and self.max_steps == 0:
            raise ValueError("epochs: expected epochs or max_steps > 0, got both 0")
        positive(lr=self.lr, dist_timeout=self.dist_timeout)
        non_negative(weight_decay=self.weight_decay, backbone_lr_mult=self.backbone_lr_mult, grad_clip=self.grad_clip)
        in_range(0.0, self.lr, min_lr=self.min_lr)
        in_range(0.0, 1.0, high_open=True, ema_decay=self.ema_decay)
        in_range(0.0, 1.0, low_open=True, warmup_ratio=self.warmup_ratio)
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda', got {self.device!r}")
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"precision: expected 'auto', 'fp32' or 'bf16', got {self.precision!r}")
        loss = self.loss
        non_negative(**{f"loss.{k}": getattr(loss, k) for k in ("heatmap_weight", "box_weight", "attribute_weight",
                                                                "focal_alpha", "focal_gamma", "depth_weight",
                                                                "perspective_weight")})
        all_non_negative("loss.code_weights", loss.code_weights)
        all_non_negative("loss.seg_weights", loss.seg_weights)


@dataclass(frozen=True)
class EvalConfig:
    seg_threshold: float = 0.5
    batch_size: int = 1
    precision: Literal["auto", "fp32", "bf16"] = "auto"  # as train.precision, for eval / predict / visualize
    max_boxes_per_sample: int = 500  # the nuScenes detection challenge's limit
    decode: DecodeConfig = field(default_factory=DecodeConfig)

    def __post_init__(self) -> None:
        at_least(1, batch_size=self.batch_size, max_boxes_per_sample=self.max_boxes_per_sample)
        if self.max_boxes_per_sample > 500:
            raise ValueError(f"max_boxes_per_sample: expected at most 500 (the devkit refuses more), got {self.max_boxes_per_sample}")
        in_range(0.0, 1.0, low_open=True, high_open=True, seg_threshold=self.seg_threshold)
        if self.precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"precision: expected 'auto', 'fp32' or 'bf16', got {self.precision!r}")
        decode = self.decode
        in_range(0.0, 1.0, high_open=True, **{"decode.score_threshold": decode.score_threshold})
        non_negative(**{"decode.moving_speed": decode.moving_speed})
        all_non_negative("decode.nms_radii", [r for group in decode.nms_radii for r in group])
