"""Activation checkpointing of a layer stack (``model.image_encoder.checkpoint``, ``model.decoder.checkpoint``).

With it on, a layer keeps only its inputs during the forward pass and runs again in the backward
pass (``torch.utils.checkpoint``, the RNG state restored, so dropout draws the same mask): training
memory falls by most of the layers' activations for about one more forward pass of them.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint


def run_layer(layer: nn.Module, enabled: bool, *args):
    """``layer(*args)``, checkpointed when ``enabled`` and autograd is recording."""
    if enabled and torch.is_grad_enabled():
        return checkpoint(layer, *args, use_reentrant=False)
    return layer(*args)
