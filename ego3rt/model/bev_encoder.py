"""BEV encoder: a stack of residual bottlenecks (1x1 -> 3x3 -> 1x1, torchvision's Bottleneck) at full resolution."""

from __future__ import annotations

from torch import Tensor, nn
from torchvision.models.resnet import Bottleneck


class BevEncoder(nn.Module):
    """(B, C, H, W) -> (B, C, H, W); ``num_blocks`` = 0 is the identity."""

    def __init__(self, dim: int, num_blocks: int) -> None:
        super().__init__()
        self.blocks = nn.Sequential(*(Bottleneck(dim, dim // Bottleneck.expansion) for _ in range(num_blocks)))

    def forward(self, bev: Tensor) -> Tensor:
        return self.blocks(bev)
