"""Modulated deformable convolution (DCNv2) on ``torchvision.ops.deform_conv2d``."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torchvision.ops import deform_conv2d

from ego3rt.precision import full_precision


class ModulatedDeformConv2d(nn.Module):
    """A drop-in for a 3x3 ``nn.Conv2d`` (keeps its ``weight`` name, so checkpoints load).

    Offsets (2 per kernel tap) and masks (sigmoid, 1 per tap) come from a conv initialised to
    zero: at init it equals the plain convolution scaled by 0.5 (the masks start at sigmoid(0)).
    """

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        if conv.groups != 1:
            raise ValueError(f"conv: expected groups=1, got {conv.groups}")
        self.stride, self.padding, self.dilation = conv.stride, conv.padding, conv.dilation
        self.weight = nn.Parameter(conv.weight.detach().clone())
        self.bias = None if conv.bias is None else nn.Parameter(conv.bias.detach().clone())
        kh, kw = conv.kernel_size
        self.conv_offset = nn.Conv2d(conv.in_channels, 3 * kh * kw, conv.kernel_size, conv.stride, conv.padding, conv.dilation)
        nn.init.zeros_(self.conv_offset.weight)
        nn.init.zeros_(self.conv_offset.bias)

    def forward(self, x: Tensor) -> Tensor:
        """x (B, C_in, H, W) -> (B, C_out, H', W'); the deformable convolution itself in fp32, also under autocast
        (torchvision's CPU kernel has no bf16; sampling locations want fp32 anyway)."""
        out = self.conv_offset(x)
        taps = out.shape[1] // 3
        offset, mask = out[:, : 2 * taps], torch.sigmoid(out[:, 2 * taps:])
        with full_precision(x.device):
            bias = None if self.bias is None else self.bias.float()
            return deform_conv2d(x.float(), offset.float(), self.weight.float(), bias, self.stride, self.padding,
                                 self.dilation, mask.float())
