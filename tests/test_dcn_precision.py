"""DCNv2 under bf16 autocast on the CPU: torchvision's deform_conv2d has no bf16 kernel there, so it runs in fp32
(the main preset's backbone under ``eval.precision`` bf16 failed with "deformable_im2col not implemented")."""

from __future__ import annotations

import torch

from ego3rt.model.dcn import ModulatedDeformConv2d


def test_deformable_conv_runs_in_fp32_under_bf16_autocast() -> None:
    torch.manual_seed(0)
    conv = ModulatedDeformConv2d(torch.nn.Conv2d(8, 16, 3, padding=1))
    with torch.no_grad():
        conv.conv_offset.weight.normal_(0, 0.1)  # real offsets and masks
    x = torch.randn(2, 8, 10, 12)
    reference = conv(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x)
    assert out.dtype == torch.float32
    # only the offset conv ran in bf16
    torch.testing.assert_close(out, reference, atol=0.1, rtol=0.05)
    out.square().mean().backward()
    assert conv.weight.grad is not None and conv.conv_offset.weight.grad is not None
