"""Network-input images back to displayable RGB: the inverse of :func:`ego3rt.data.images.normalize`."""

from __future__ import annotations

import torch
from torch import Tensor

from ego3rt.data.images import CAFFE_BGR_MEAN, IMAGENET_RGB_MEAN, IMAGENET_RGB_STD


def denormalize(images: Tensor, style: str) -> Tensor:
    """(..., 3, H, W) normalised float -> (..., 3, H, W) RGB float in [0, 1].

    style: "caffe" (BGR, 0..255 minus the mean, std 1) or "imagenet" (RGB / 255, standardised),
    as ``cfg.data.normalization``. Zero padding comes back as the mean colour.
    """
    if images.ndim < 3 or images.shape[-3] != 3:
        raise ValueError(f"images: expected (..., 3, H, W), got {tuple(images.shape)}")
    x = images.detach().float()
    if style == "caffe":
        bgr = x + x.new_tensor(CAFFE_BGR_MEAN)[:, None, None]
        rgb = bgr.flip(-3) / 255.0
    elif style == "imagenet":
        rgb = x * x.new_tensor(IMAGENET_RGB_STD)[:, None, None] + x.new_tensor(IMAGENET_RGB_MEAN)[:, None, None]
    else:
        raise ValueError(f"style: expected 'caffe' or 'imagenet', got {style!r}")
    return rgb.clamp(0.0, 1.0)


def to_uint8(images: Tensor) -> Tensor:
    """(..., 3, H, W) float in [0, 1] -> uint8 (rounded)."""
    return (images.clamp(0, 1) * 255).round().to(torch.uint8)


def content_size(images: Tensor) -> tuple[int, int]:
    """(H, W) of the picture inside right/bottom zero padding of normalised images (..., 3, H, W).

    The last row / column holding any non-zero value of any image ends the content.
    """
    occupied = images.detach().abs().flatten(0, -3).amax(0) > 0  # h w
    rows = torch.nonzero(occupied.any(1)).flatten()
    cols = torch.nonzero(occupied.any(0)).flatten()
    if len(rows) == 0:
        return tuple(images.shape[-2:])  # all zero: nothing to trim
    return int(rows[-1]) + 1, int(cols[-1]) + 1
