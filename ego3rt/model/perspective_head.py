"""Auxiliary perspective head (ours, training only): image features of one level -> per-camera object centres and depths.

The depth head's layers (:class:`ego3rt.model.depth_head.DepthHead`: 3x3 conv + GroupNorm + ReLU, then a
1x1 conv in fp32), to one heatmap logit per detection class and the log depth (metres, camera z) of an
object centred in the cell; shared by every camera. Its targets and loss are :mod:`ego3rt.train.perspective`;
see :class:`ego3rt.model.config.PerspectiveHeadConfig`.
"""

from __future__ import annotations

import math

from torch import nn

from ego3rt.model.depth_head import DepthHead

# The depth channel's bias at init: log of 20 m, a typical object's distance (the heatmap's is the
# detection head's -2.19, a prior of 0.1).
DEPTH_BIAS = math.log(20.0)


class PerspectiveHead(DepthHead):
    """(B, N, C, h, w) image features -> (B, N, K + 1, h, w) fp32: K class-centre logits, then the log depth."""

    def __init__(self, dim: int, classes: int, heatmap_bias: float) -> None:
        super().__init__(dim, classes + 1)
        out = self.layers[-1]
        nn.init.constant_(out.bias[:classes], heatmap_bias)
        nn.init.constant_(out.bias[classes:], DEPTH_BIAS)
