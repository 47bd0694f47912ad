"""Camera images: decode, resize / crop / pad with the intrinsics updated, photometric distortion, normalisation.

Geometry (pixels as in :mod:`ego3rt.geometry`, continuous, centres at i + 0.5)::

    resize by (sx, sy):     u' = sx * u            K' = diag(sx, sy, 1) @ K
    crop at (left, top):    u' = u - left          K'[0, 2] -= left, K'[1, 2] -= top
    pad right / bottom:     u' = u                 K' = K, only the image size grows

Resizing that samples at pixel centres (OpenCV, or ``align_corners=False``) maps them exactly so,
which is why the intrinsics, the image and the boxes stay consistent (tested by projecting a marker).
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


def read_image(path: str | Path, expected_hw: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB; UserError naming the file if it is missing, corrupt or not expected_hw."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as file:
            image = np.array(file.convert("RGB"))  # writable, for torch.from_numpy
    except FileNotFoundError:
        raise UserError(f"{path}: missing image file") from None
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as error:
        raise UserError(f"{path}: corrupt image (cannot be decoded: {str(error).splitlines()[0] if str(error) else type(error).__name__})") from None
    if image.shape[:2] != tuple(expected_hw):
        h, w = image.shape[:2]
        raise UserError(f"{path}: image is {w}x{h}, expected {expected_hw[1]}x{expected_hw[0]} from its sample_data")
    return image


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

    def apply(self, image: np.ndarray) -> np.ndarray:
        """(H0, W0, 3) -> (Hc, Wc, 3) resized and cropped (a view when nothing is resized); padding comes later.

        OpenCV's INTER_LINEAR / INTER_AREA sample at pixel centres (u' + 0.5 = sx (u + 0.5)), the
        convention the intrinsics above assume; INTER_AREA (box filter) when shrinking.
        """
        import cv2

        if image.shape[:2] != self.source_hw:
            raise ValueError(f"image: expected ({self.source_hw[0]}, {self.source_hw[1]}, 3), got {image.shape}")
        if self.resized_hw != self.source_hw:
            shrink = self.resized_hw[0] <= self.source_hw[0] and self.resized_hw[1] <= self.source_hw[1]
            interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            image = cv2.resize(image, (self.resized_hw[1], self.resized_hw[0]), interpolation=interpolation)
        h, w = self.cropped_hw
        return image[self.top:self.top + h, self.left:self.left + w]


def plan_geometry(source_hw: tuple[int, int], data_cfg, train: bool, rng: random.Random | None = None) -> ImageGeometry:
    """The resize / crop / pad of one image under ``data_cfg`` (random crop offset only when training)."""
    if data_cfg.resize_hw is not None:
        resized = tuple(data_cfg.resize_hw)
    else:
        sx, sy = data_cfg.resize_scale
        resized = (max(1, round(source_hw[0] * sy)), max(1, round(source_hw[1] * sx)))
    cropped = tuple(data_cfg.crop_hw) if data_cfg.crop_hw is not None else resized
    if cropped[0] > resized[0] or cropped[1] > resized[1]:
        raise UserError(f"data.crop_hw: {list(cropped)} is larger than the resized image {list(resized)} (H, W)")
    spare_h, spare_w = resized[0] - cropped[0], resized[1] - cropped[1]
    if train and data_cfg.random_crop:
        rng = rng or random
        top, left = rng.randint(0, spare_h), rng.randint(0, spare_w)
    else:
        top, left = spare_h, spare_w // 2  # bottom centre: keep the road, drop the sky
    d = data_cfg.pad_divisor
    padded = (math.ceil(cropped[0] / d) * d, math.ceil(cropped[1] / d) * d)
    return ImageGeometry(tuple(source_hw), resized, left, top, cropped, padded)


def photometric(image: np.ndarray, data_cfg, rng: random.Random | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> RGB in [0, 255] (uint8, or float32 after the HSV steps), as mmdet's PhotoMetricDistortion.

    Each step with probability 1/2, in this order: brightness + U(-b, b); contrast * U(1 - c, 1 + c)
    (before or after the colour steps, at random); in HSV (OpenCV, float): saturation *
    U(1 - s, 1 + s), hue + U(-h, h) degrees (wrapping). Unlike mmdet, values are clipped to
    [0, 255] after each step. The geometry is never touched.
    """
    import cv2

    rng = rng or random
    brightness = rng.uniform(-data_cfg.brightness, data_cfg.brightness) if rng.random() < 0.5 else 0.0
    contrast_first = rng.random() < 0.5
    alpha, beta = 1.0, brightness
    if contrast_first and rng.random() < 0.5:
        factor = rng.uniform(1 - data_cfg.contrast, 1 + data_cfg.contrast)
        alpha, beta = factor, brightness * factor  # (x + b) * a in one saturating pass
    x = cv2.convertScaleAbs(image, alpha=alpha, beta=beta) if (alpha, beta) != (1.0, 0.0) else image
    saturate, shift = rng.random() < 0.5, rng.random() < 0.5
    if saturate or shift:
        hsv = cv2.cvtColor(x.astype(np.float32), cv2.COLOR_RGB2HSV)  # h in [0, 360), s in [0, 1], v in [0, 255]
        if saturate:
            s = hsv[..., 1]
            s *= rng.uniform(1 - data_cfg.saturation, 1 + data_cfg.saturation)
            np.minimum(s, 1.0, out=s)
        if shift:
            h = hsv[..., 0]
            h += rng.uniform(-data_cfg.hue, data_cfg.hue)
            h[h >= 360] -= 360
            h[h < 0] += 360
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)  # within [0, 255] up to rounding
        np.maximum(x, 0, out=x)
        np.minimum(x, 255, out=x)
    if not contrast_first and rng.random() < 0.5:
        factor = rng.uniform(1 - data_cfg.contrast, 1 + data_cfg.contrast)
        if x.dtype == np.uint8:
            x = cv2.convertScaleAbs(x, alpha=factor)
        else:
            x *= factor
            np.minimum(x, 255, out=x)
    return x


def _mean_std(style: str) -> tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...], float]:
    """(source RGB channel of each output channel, mean, std, input scale) of a normalisation style."""
    if style == "caffe":
        return (2, 1, 0), CAFFE_BGR_MEAN, (1.0, 1.0, 1.0), 1.0
    if style == "imagenet":
        return (0, 1, 2), IMAGENET_RGB_MEAN, IMAGENET_RGB_STD, 1.0 / 255.0
    raise ValueError(f"style: expected 'caffe' or 'imagenet', got {style!r} (resolve 'auto' with ego3rt.pretrained.resolve_normalization)")


def normalize(images: Tensor, style: str) -> Tensor:
    """(..., 3, H, W) uint8 RGB -> float32: "caffe" BGR minus mean (std 1), or "imagenet" RGB / 255 standardised."""
    order, mean, std, scale = _mean_std(style)
    x = images.float()[..., list(order), :, :] * scale
    return (x - x.new_tensor(mean)[:, None, None]) / x.new_tensor(std)[:, None, None]


def normalize_into(out: Tensor, image: np.ndarray, style: str) -> Tensor:
    """Write (H, W, 3) RGB (uint8 or float) normalised into the top-left of ``out`` (3, Hp, Wp) float32; the rest is left as is.

    The same values as :func:`normalize`, without intermediate full-size copies.
    """
    order, mean, std, scale = _mean_std(style)
    h, w = image.shape[:2]
    source = torch.from_numpy(np.ascontiguousarray(image))
    for c, k in enumerate(order):
        plane = out[c, :h, :w]
        plane.copy_(source[..., k])
        if scale != 1.0:
            plane.mul_(scale)
        plane.sub_(mean[c])
        if std[c] != 1.0:
            plane.div_(std[c])
    return out


def pad_to(images: Tensor, hw: tuple[int, int]) -> Tensor:
    """(..., C, H, W) -> (..., C, hw[0], hw[1]), zeros on the right and bottom."""
    h, w = images.shape[-2:]
    if h > hw[0] or w > hw[1]:
        raise ValueError(f"images: cannot pad ({h}, {w}) to the smaller {hw}")
    return torch.nn.functional.pad(images, (0, hw[1] - w, 0, hw[0] - h))
