"""Camera images: decode, resize / crop / pad with the intrinsics updated, normalisation
(the photometric distortion and the normalisation of training batches: :mod:`ego3rt.data.raw_images`).

Geometry (pixels as in :mod:`ego3rt.geometry`, continuous, centres at i + 0.5)::

    resize by (sx, sy):     u' = sx * u            K' = diag(sx, sy, 1) @ K
    crop at (left, top):    u' = u - left          K'[0, 2] -= left, K'[1, 2] -= top
    mirror (width Wc):      u' = Wc - u            K'[0] = Wc * K[2] - K[0]   (fx -> -fx, cx -> Wc - cx)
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


def read_image(path: str | Path, expected_hw: tuple[int, int], order: str = "rgb") -> np.ndarray:
    """(H, W, 3) uint8 in channel ``order`` ("rgb" or "bgr", the decoder's own and the cheaper one);
    UserError naming the file if it is missing, corrupt or not expected_hw.

    Decoded by OpenCV's libjpeg-turbo / libpng (faster than PIL, the same pixels for a baseline
    JPEG), EXIF orientation ignored as PIL does, grey images expanded to three channels.
    """
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise UserError(f"{path}: missing image file") from None
    except (IsADirectoryError, PermissionError) as error:
        raise UserError(f"{path}: cannot read the image ({error.strerror})") from None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if data.size else None
    if image is None:
        raise UserError(f"{path}: corrupt image (cannot be decoded: {_decode_failure(path)})")
    if image.shape[:2] != tuple(expected_hw):
        h, w = image.shape[:2]
        raise UserError(f"{path}: image is {w}x{h}, expected {expected_hw[1]}x{expected_hw[0]} from its sample_data")
    if order == "rgb":
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif order != "bgr":
        raise ValueError(f"order: expected 'rgb' or 'bgr', got {order!r}")
    return image


def _decode_failure(path: str | Path) -> str:
    """Why an image does not decode, in PIL's words (only asked once OpenCV has failed)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as file:
            file.load()
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as error:
        return str(error).splitlines()[0] if str(error) else type(error).__name__
    return "not an image OpenCV reads"


@dataclass(frozen=True)
class ImageGeometry:
    """What happens to one source image: resize to resized_hw, crop at (left, top) to cropped_hw,
    mirror left-right if ``flip``, pad to padded_hw."""

    source_hw: tuple[int, int]
    resized_hw: tuple[int, int]
    left: int
    top: int
    cropped_hw: tuple[int, int]
    padded_hw: tuple[int, int]
    flip: bool = False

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
        if self.flip:  # u' = Wc - u: the first row becomes Wc * (last row) - (first row)
            out[..., 0, :] = self.cropped_hw[1] * out[..., 2, :] - out[..., 0, :]
        return out

    def apply(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(H0, W0, 3) -> (Hc, Wc, 3) resized, cropped and mirrored (a view when nothing is resized);
        padding comes later.

        ``out``: a (>= Hc, >= Wc, 3) uint8 array (rows may be padded) to write into instead, resizing
        straight into it when nothing is cropped; its top-left (Hc, Wc, 3) view is returned.
        OpenCV's INTER_LINEAR / INTER_AREA sample at pixel centres (u' + 0.5 = sx (u + 0.5)), the
        convention the intrinsics above assume; INTER_AREA (box filter) only when shrinking below
        half size, where bilinear sampling would skip pixels (a third of its cost above).
        """
        import cv2

        if image.shape[:2] != self.source_hw:
            raise ValueError(f"image: expected ({self.source_hw[0]}, {self.source_hw[1]}, 3), got {image.shape}")
        h, w = self.cropped_hw
        target = None if out is None else out[:h, :w]
        if self.resized_hw != self.source_hw:
            sx, sy = self.scale
            interpolation = cv2.INTER_AREA if min(sx, sy) < 0.5 else cv2.INTER_LINEAR
            direct = target is not None and self.cropped_hw == self.resized_hw and not self.flip
            image = cv2.resize(image, (self.resized_hw[1], self.resized_hw[0]), dst=target if direct else None,
                               interpolation=interpolation)
            if direct:
                return target
        image = image[self.top:self.top + h, self.left:self.left + w]
        if self.flip:
            image = image[:, ::-1]
        if target is None:
            return image
        target[...] = image
        return target


def plan_geometry(source_hw: tuple[int, int], data_cfg, train: bool, rng: random.Random | None = None) -> ImageGeometry:
    """The resize / crop / mirror / pad of one image under ``data_cfg`` (resize jitter, random crop
    offset and mirror only when training; nothing is drawn from rng for an augmentation that is off).

    With resize jitter the image is resized by a further s ~ U(low, high), then cut at a random
    offset to the size evaluation keeps (s > 1) or kept whole (s < 1); either way it is padded to
    evaluation's padded size, so batch shapes do not depend on the draw. ``to_divisor`` "crop" cuts
    the kept size down to a multiple of ``pad_divisor`` (nothing is then padded but jitter's shrink).
    """
    rng = rng or random
    if data_cfg.resize_hw is not None:
        resized = tuple(data_cfg.resize_hw)
    else:
        sx, sy = data_cfg.resize_scale
        resized = (max(1, round(source_hw[0] * sy)), max(1, round(source_hw[1] * sx)))
    cropped = tuple(data_cfg.crop_hw) if data_cfg.crop_hw is not None else resized
    if cropped[0] > resized[0] or cropped[1] > resized[1]:
        raise UserError(f"data.crop_hw: {list(cropped)} is larger than the resized image {list(resized)} (H, W)")
    d = data_cfg.pad_divisor
    if data_cfg.to_divisor == "crop":
        if min(cropped) < d:
            raise UserError(f"data.to_divisor: crop: the image {list(cropped)} (H, W) is smaller than data.pad_divisor {d}")
        cropped = (cropped[0] // d * d, cropped[1] // d * d)
    padded = (math.ceil(cropped[0] / d) * d, math.ceil(cropped[1] / d) * d)
    jitter = train and tuple(data_cfg.resize_jitter) != (1.0, 1.0)
    if jitter:
        s = rng.uniform(*data_cfg.resize_jitter)
        resized = (max(1, round(resized[0] * s)), max(1, round(resized[1] * s)))
        cropped = (min(cropped[0], resized[0]), min(cropped[1], resized[1]))
    spare_h, spare_w = resized[0] - cropped[0], resized[1] - cropped[1]
    if train and (data_cfg.random_crop or jitter):
        top, left = rng.randint(0, spare_h), rng.randint(0, spare_w)
    else:
        top, left = spare_h, spare_w // 2  # bottom centre: keep the road, drop the sky
    flip = bool(train and data_cfg.flip_prob > 0 and rng.random() < data_cfg.flip_prob)
    return ImageGeometry(tuple(source_hw), resized, left, top, cropped, padded, flip)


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


def normalize_into(out: Tensor, image: np.ndarray, style: str, order: str = "rgb") -> Tensor:
    """Write (H, W, 3) uint8 or float (channel ``order`` "rgb" or "bgr") normalised into the top-left of
    ``out`` (3, Hp, Wp) float32; the rest is left as is.

    The same values as :func:`normalize`, without intermediate full-size copies: one pass per plane.
    """
    channels, mean, std, scale = _mean_std(style)
    if order == "bgr":
        channels = tuple(2 - k for k in channels)
    h, w = image.shape[:2]
    planes = out[:, :h, :w].numpy()  # c h w, a view of out
    for c, k in enumerate(channels):
        plane = planes[c]
        np.subtract(image[..., k], mean[c] / scale, out=plane, dtype=np.float32)  # (x - mean / s)
        factor = scale / std[c]
        if factor != 1.0:
            plane *= factor  # (x - mean / s) * s / std = (x * s - mean) / std
    return out


def pad_to(images: Tensor, hw: tuple[int, int]) -> Tensor:
    """(..., C, H, W) -> (..., C, hw[0], hw[1]), zeros on the right and bottom."""
    h, w = images.shape[-2:]
    if h > hw[0] or w > hw[1]:
        raise ValueError(f"images: cannot pad ({h}, {w}) to the smaller {hw}")
    return torch.nn.functional.pad(images, (0, hw[1] - w, 0, hw[0] - h))
