"""Auxiliary depth head (ours, training only): image features of one level -> per-pixel depth-bin logits.

A 3x3 conv + GroupNorm + ReLU, then a 1x1 conv to ``bins`` logits (fp32), shared by every camera.
Its targets and loss are :mod:`ego3rt.train.depth`; see :class:`ego3rt.model.config.DepthHeadConfig`.
"""

from __future__ import annotations

from torch import Tensor, nn

from ego3rt.model.heads import OutputConv


class DepthHead(nn.Module):
    """(B, N, C, h, w) image features -> (B, N, D, h, w) depth-bin logits in fp32."""

    def __init__(self, dim: int, bins: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Conv2d(dim, dim, 3, padding=1, bias=False), nn.GroupNorm(32, dim), nn.ReLU(inplace=True),
            OutputConv(dim, bins, 1),
        )

    def forward(self, features: Tensor) -> Tensor:
        b, n = features.shape[:2]
        return self.layers(features.flatten(0, 1)).unflatten(0, (b, n))
