"""An exponential moving average of the weights (``train.ema_decay``), the weights a run is evaluated with.

After each optimiser step every floating-point parameter and buffer (BatchNorm statistics too)
moves a fraction ``1 - d_n`` of the way to the live model's, where ``n`` is the number of
updates so far and ``d_n = min(decay, (1 + n) / (10 + n))``: the warm-up forgets the random
initialisation within the first few steps even at a decay near 1, so a short run is not an
average over its untrained start. Integer buffers (BatchNorm's ``num_batches_tracked``) are
copied. ``torch.optim.swa_utils.AveragedModel`` keeps the copy and walks the tensors.

A checkpoint of a run with the average holds the average as its weights (``model.safetensors``:
what ``eval``, ``predict``, ``export`` and ``init_from`` read) and the live weights in its
training state, from which ``--resume`` continues exactly (the average has had one update per
optimiser step, so the checkpoint's step is its count).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel

from ego3rt.config.checks import in_range
from ego3rt.train.weights import load_weights


def warmed_decay(decay: float, updates_done: int) -> float:
    """The decay of the update after ``updates_done`` earlier ones (the first update copies)."""
    return min(decay, (1.0 + updates_done) / (10.0 + updates_done))


class WeightAverage:
    """The running average of ``model``'s weights; ``module`` is a model of the same class holding it."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        in_range(0.0, 1.0, low_open=True, high_open=True, ema_decay=decay)
        self.decay = decay

        @torch.no_grad()
        def update(averaged: list[torch.Tensor], live: list[torch.Tensor], done: torch.Tensor) -> None:
            if averaged[0].is_floating_point():  # one (device, dtype) group at a time
                torch._foreach_lerp_(averaged, live, 1.0 - warmed_decay(self.decay, int(done)))
            else:
                torch._foreach_copy_(averaged, live)

        self.averaged = AveragedModel(model, multi_avg_fn=update, use_buffers=True)
        self.averaged.eval().requires_grad_(False)

    @property
    def module(self) -> nn.Module:
        return self.averaged.module

    @property
    def updates(self) -> int:
        return int(self.averaged.n_averaged)

    def update(self, model: nn.Module) -> None:
        """One update from ``model`` (the unwrapped live model), after its optimiser step."""
        self.averaged.update_parameters(model)

    def load(self, weights: dict[str, torch.Tensor], updates: int, where: str) -> None:
        """Restore the average from a checkpoint's weights, ``updates`` updates in (one per optimiser step)."""
        load_weights(self.module, weights, where)
        self.averaged.n_averaged.fill_(int(updates))
