"""Auxiliary perspective head (ours, training only): image features of one level -> per-camera object centres and depths.

A 3x3 conv + GroupNorm + ReLU, then a 1x1 conv (fp32) to one heatmap logit per detection class and the
log depth (metres, camera z) of an object centred in the cell; shared by every camera. Its targets and
loss are :mod:`ego3rt.train.perspective`; see :class:`ego3rt.model.config.PerspectiveHeadConfig`.
"""

from __future__ import annotations

import math

from torch import Tensor, nn

from ego3rt.model.heads import OutputConv

# The depth channel's bias at init: log of 20 m, a typical object's distance (the heatmap's is the
# detection head's -2.19, a prior of 0.1).
DEPTH_BIAS = math.log(20.0)


class PerspectiveHead(nn.Module):
    """(B, N, C, h, w) image features -> (B, N, K + 1, h, w) fp32: K class-centre logits, then the log depth.

    The layers are :class:`ego3rt.model.depth_head.DepthHead`'s, built in another order (the output conv
    first): sharing that class would draw the seeded initial weights in a different order and change
    every trained model, so it waits for a change that re-measures the preset."""

    def __init__(self, dim: int, classes: int, heatmap_bias: float) -> None:
        super().__init__()
        out = OutputConv(dim, classes + 1, 1)
        nn.init.constant_(out.bias[:classes], heatmap_bias)
        nn.init.constant_(out.bias[classes:], DEPTH_BIAS)
        self.layers = nn.Sequential(
            nn.Conv2d(dim, dim, 3, padding=1, bias=False), nn.GroupNorm(32, dim), nn.ReLU(inplace=True), out,
        )

    def forward(self, features: Tensor) -> Tensor:
        b, n = features.shape[:2]
        return self.layers(features.flatten(0, 1)).unflatten(0, (b, n))
