"""Camera images: decode, resize / crop / pad with the intrinsics updated, photometric distortion, normalisation.

Geometry (pixels as in :mod:`ego3rt.geometry`, continuous, centres at i + 0.5)::

    resize by (sx, sy):     u' = sx * u            K' = diag(sx, sy, 1) @ K
    crop at (left, top):    u' = u - left          K'[0, 2] -= left, K'[1, 2] -= top
    pad right / bottom:     u' = u                 K' = K, only the image size grows

Bilinear resizing with ``align_corners=False`` maps pixel centres exactly so, which is why the
intrinsics, the image and the boxes stay consistent (tested by projecting a marker).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ego3rt.errors import UserError

CAFFE_BGR_MEAN = (103.53, 116.28, 123.675)  # the authors' caffe-style ResNet: BGR, 0..255, std 1
IMAGENET_RGB_MEAN = (0.485, 0.456, 0.406)
IMAGENET_RGB_STD = (0.229, 0.224, 0.225)


def read_image(path: str | Path, expected_hw: tuple[int, int]) -> Tensor:
    """(3, H, W) uint8 RGB; UserError naming the file if it is missing, corrupt or not expected_hw."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as file:
            image = np.array(file.convert("RGB"))
    except FileNotFoundError:
        raise UserError(f"{path}: missing image file") from None
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as error:
        raise UserError(f"{path}: corrupt image (cannot be decoded: {str(error).splitlines()[0] if str(error) else type(error).__name__})") from None
    if image.shape[:2] != tuple(expected_hw):
        h, w = image.shape[:2]
        raise UserError(f"{path}: image is {w}x{h}, expected {expected_hw[1]}x{expected_hw[0]} from its sample_data")
    return torch.from_numpy(image).permute(2, 0, 1).contiguous()


@dataclass(frozen=True)
class ImageGeometry:
    """What happens to one source image: resize to resized_hw, crop at (left, top) to cropped_hw, pad to padded_hw."""

    source_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    left: int
    top: int
    cropped_hw: tuple[int, int]
    padded_hw: tuple[int, int]

    @property
    def scale(self) -> tuple[float, float]:
        """(sx, sy)"""
        return self.resized_hw[1] / self.source_hw[1], self.resized_hw[0] / self.source_hw[0]

    def intrinsics(self, k: Tensor) -> Tensor:
        """(..., 3, 3) intrinsics of the source image -> of the output image."""
        sx, sy = self.scale
        out = k * k.new_tensor([sx, sy, 1.0])[:, None]
        out[..., 0, 2] -= self.left
        out[..., 1, 2] -= self.top
        return out

    def apply(self, image: Tensor) -> Tensor:
        """(3, H0, W0) uint8 -> (3, Hc, Wc) uint8 resized and cropped (padding comes after normalisation)."""
        import torchvision.transforms.v2.functional as TF

        if tuple(image.shape[-2:]) != self.source_hw:
            raise ValueError(f"image: expected (3, {self.source_hw[0]}, {self.source_hw[1]}), got {tuple(image.shape)}")
        if self.resized_hw != self.source_hw:
            image = TF.resize(image, list(self.resized_hw), antialias=True)
        h, w = self.cropped_hw
        return image[:, self.top:self.top + h, self.left:self.left + w]


def plan_geometry(source_hw: tuple[int, int], data_cfg, train: bool, rng: random.Random | None = None) -> ImageGeometry:
    """The resize / crop / pad of one image under ``data_cfg`` (random crop offset only when training)."""
    resized = tuple(data_cfg.resize_hw)
    cropped = tuple(data_cfg.crop_hw) if data_cfg.crop_hw is not None else resized
    spare_h, spare_w = resized[0] - cropped[0], resized[1] - cropped[1]
    if train and data_cfg.random_crop:
        rng = rng or random
        top, left = rng.randint(0, spare_h), rng.randint(0, spare_w)
    else:
        top, left = spare_h, spare_w // 2  # bottom centre: keep the road, drop the sky
    d = data_cfg.pad_divisor
    padded = (math.ceil(cropped[0] / d) * d, math.ceil(cropped[1] / d) * d)
    return ImageGeometry(tuple(source_hw), resized, left, top, cropped, padded)


def photometric(image: Tensor, data_cfg, rng: random.Random | None = None) -> Tensor:
    """(3, H, W) uint8 RGB -> float32 RGB in [0, 255], distorted as mmdet's PhotoMetricDistortion.

    Each step with probability 1/2, in this order: brightness + U(-b, b); contrast * U(1 - c, 1 + c)
    (before or after the colour steps, at random); in HSV (OpenCV): saturation * U(1 - s, 1 + s),
    hue + U(-h, h) degrees (wrapping). Unlike mmdet the result is clipped to [0, 255].
    The geometry is never touched.
    """
    import cv2

    rng = rng or random
    x = image.permute(1, 2, 0).numpy().astype(np.float32)  # h w 3
    if rng.random() < 0.5:
        x += rng.uniform(-data_cfg.brightness, data_cfg.brightness)
    contrast_first = rng.random() < 0.5

    def contrast(a: np.ndarray) -> np.ndarray:
        if rng.random() < 0.5:
            a *= rng.uniform(1 - data_cfg.contrast, 1 + data_cfg.contrast)
        return a

    if contrast_first:
        x = contrast(x)
    saturate, shift = rng.random() < 0.5, rng.random() < 0.5
    if saturate or shift:
        hsv = cv2.cvtColor(np.clip(x, 0, 255), cv2.COLOR_RGB2HSV)  # h in [0, 360), s in [0, 1], v in [0, 255]
        if saturate:
            hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(1 - data_cfg.saturation, 1 + data_cfg.saturation), 0, 1)
        if shift:
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-data_cfg.hue, data_cfg.hue)) % 360
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if not contrast_first:
        x = contrast(x)
    return torch.from_numpy(np.clip(x, 0, 255)).permute(2, 0, 1).contiguous()


def normalize(images: Tensor, style: str) -> Tensor:
    """(..., 3, H, W) uint8 RGB -> float32: "caffe" BGR minus mean (std 1), or "imagenet" RGB / 255 standardised."""
    x = images.float()
    if style == "caffe":
        mean = x.new_tensor(CAFFE_BGR_MEAN)[:, None, None]
        return x.flip(-3) - mean
    if style == "imagenet":
        mean = x.new_tensor(IMAGENET_RGB_MEAN)[:, None, None]
        std = x.new_tensor(IMAGENET_RGB_STD)[:, None, None]
        return (x / 255.0 - mean) / std
    raise ValueError(f"style: expected 'caffe' or 'imagenet', got {style!r}")


def pad_to(images: Tensor, hw: tuple[int, int]) -> Tensor:
    """(..., C, H, W) -> (..., C, hw[0], hw[1]), zeros on the right and bottom."""
    h, w = images.shape[-2:]
    if h > hw[0] or w > hw[1]:
        raise ValueError(f"images: cannot pad ({h}, {w}) to the smaller {hw}")
    return torch.nn.functional.pad(images, (0, hw[1] - w, 0, hw[0] - h))
