"""Camera images as loader workers send them: decoded, resized, cropped, still uint8; finished on the device.

A training sample at the paper's input is six 1504x928 images: 100 MB as normalised float32,
25 MB as uint8. A worker that decodes, resizes and copies (what only a CPU can do, or nvjpeg)
and leaves the per-pixel float work to the device (``Batch.to(device)``: photometric distortion,
normalisation, zero padding, a few elementwise passes on a GPU) sends a quarter of the bytes
through shared memory and does a fraction of the work, so one worker feeds several steps a second.

Photometric distortion, as mmdet's PhotoMetricDistortion (each step drawn with p = 1/2 by
:func:`draw_photometric`, in this order)::

    brightness   x + U(-b, b)                       contrast (first)   x * U(1 - c, 1 + c)
    saturation   S * U(1 - s, 1 + s) in HSV         hue                H + U(-h, h) degrees, wrapping
    contrast (last, when not first)                 every step clipped to [0, 255], in float32

HSV is OpenCV's float convention (H in [0, 360), S in [0, 1], V = max(R, G, B)); pixels that no
HSV step touches are left bit-exact (no round trip).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace

import torch
from torch import Tensor

PHOTOMETRIC_FIELDS = ("brightness", "contrast_first", "saturation", "hue", "contrast_last")  # the last axis of params
IDENTITY = (0.0, 1.0, 1.0, 0.0, 1.0)


def draw_photometric(data_cfg, rng: random.Random | None = None) -> tuple[float, ...]:
    """One image's distortion parameters (:data:`PHOTOMETRIC_FIELDS`), drawn in mmdet's order of steps."""
    rng = rng or random
    brightness = rng.uniform(-data_cfg.brightness, data_cfg.brightness) if rng.random() < 0.5 else 0.0
    contrast_first = rng.random() < 0.5
    first = rng.uniform(1 - data_cfg.contrast, 1 + data_cfg.contrast) if contrast_first and rng.random() < 0.5 else 1.0
    saturate, shift = rng.random() < 0.5, rng.random() < 0.5
    saturation = rng.uniform(1 - data_cfg.saturation, 1 + data_cfg.saturation) if saturate else 1.0
    hue = rng.uniform(-data_cfg.hue, data_cfg.hue) if shift else 0.0
    last = rng.uniform(1 - data_cfg.contrast, 1 + data_cfg.contrast) if not contrast_first and rng.random() < 0.5 else 1.0
    return brightness, first, saturation, hue, last


def rgb_to_hsv(rgb: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(..., 3, H, W) RGB in [0, 255] -> H [0, 360), S [0, 1], V [0, 255], each (..., H, W)."""
    r, g, b = rgb.unbind(-3)
    v, _ = rgb.max(-3)
    delta = v - rgb.min(-3).values
    s = torch.where(v > 0, delta / v.clamp_min(1e-12), torch.zeros_like(v))
    safe = delta.clamp_min(1e-12)
    h = torch.where(v == r, (g - b) / safe, torch.where(v == g, 2.0 + (b - r) / safe, 4.0 + (r - g) / safe)) * 60.0
    h = torch.where(delta > 0, torch.remainder(h, 360.0), torch.zeros_like(h))
    return h, s, v


def hsv_to_rgb(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    """The inverse of :func:`rgb_to_hsv`: (..., H, W) each -> (..., 3, H, W) RGB."""
    sector = h / 60.0
    channels = []
    for n in (5.0, 3.0, 1.0):  # R, G, B: v - v s clamp(min(k, 4 - k), 0, 1), k = (n + H / 60) mod 6
        k = torch.remainder(n + sector, 6.0)
        channels.append(v - v * s * torch.minimum(k, 4.0 - k).clamp(0.0, 1.0))
    return torch.stack(channels, -3)


def photometric(x: Tensor, params: Tensor, rgb_order: bool) -> Tensor:
    """x (B, N, 3, H, W) float in [0, 255] (RGB, or BGR when not ``rgb_order``); params (B, N, 5) -> distorted x."""
    p = params.to(x.device, x.dtype)[..., None, None, None]  # b n 5 1 1 1
    brightness, first, saturation, hue, last = p.unbind(2)  # b n 1 1 1 each
    x = ((x + brightness) * first).clamp(0.0, 255.0)
    touched = ((params[..., 2] != 1.0) | (params[..., 3] != 0.0)).to(x.device)  # b n: an HSV step was drawn
    if bool(touched.any()):
        rgb = x if rgb_order else x.flip(-3)
        h, s, v = rgb_to_hsv(rgb)
        h = torch.remainder(h + hue[:, :, 0], 360.0)
        s = (s * saturation[:, :, 0]).clamp(0.0, 1.0)
        moved = hsv_to_rgb(h, s, v).clamp(0.0, 255.0)
        moved = moved if rgb_order else moved.flip(-3)
        x = torch.where(touched[..., None, None, None], moved, x)
    return (x * last).clamp(0.0, 255.0)


def image_buffer(shape: tuple[int, ...], dtype: torch.dtype = torch.float32, zero: bool = False,
                 shared: bool = True) -> torch.Tensor:
    """An uninitialised tensor; in a loader worker (and ``shared``), in shared memory from the start, so that
    handing it to the main process copies nothing (as ``default_collate`` does for its batches)."""
    from torch.utils.data import get_worker_info

    if not shared or get_worker_info() is None:
        return torch.zeros(shape, dtype=dtype) if zero else torch.empty(shape, dtype=dtype)
    out = shared_empty(shape, dtype)
    return out.zero_() if zero else out


def shared_empty(shape: tuple[int, ...], dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """An uninitialised tensor whose storage is shared memory (what DataLoader workers send without a copy)."""
    numel = math.prod(shape)
    storage = torch.empty(0, dtype=dtype)._typed_storage()._new_shared(numel)
    return torch.empty(0, dtype=dtype).set_(storage).view(shape)


@dataclass
class RawImages:
    """B samples' camera images before the float work.

    pixels (B, N, H, W, 3) uint8 (the decoder's layout), in the channel order of ``normalization``
    (caffe: BGR, imagenet: RGB), zero outside each image; content_hw (B, N, 2) int64, each image's size before
    padding (0 x 0 for a missing camera); photometric (B, N, 5) float32 (:data:`PHOTOMETRIC_FIELDS`)
    or None (evaluation); normalization "caffe" | "imagenet".
    """

    pixels: Tensor
    content_hw: Tensor
    photometric: Tensor | None
    normalization: str

    def to(self, device: torch.device | str) -> "RawImages":
        non_blocking = self.pixels.is_pinned()
        return replace(self, pixels=self.pixels.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> "RawImages":
        return replace(self, pixels=self.pixels.pin_memory())

    def finish(self, kernel: str = "auto") -> Tensor:
        """(B, N, 3, H, W) float32 on the pixels' device: distorted (when drawn), normalised, padding zero.

        kernel: "torch" (batched elementwise ops: the one for GPUs), "opencv" (per image, OpenCV's
        SIMD float HSV: the one for CPUs, three to four times faster there than "torch"), or "auto"
        (by the pixels' device). Both compute the same HSV model; they agree to float rounding.
        """
        if kernel == "opencv" or (kernel == "auto" and self.pixels.device.type == "cpu"):
            return self._finish_opencv()
        from ego3rt.data.images import _mean_std

        _, mean, std, scale = _mean_std(self.normalization)
        x = self.pixels.permute(0, 1, 4, 2, 3).float().contiguous()  # b n 3 h w
        if self.photometric is not None:
            x = photometric(x, self.photometric, rgb_order=self.normalization == "imagenet")
        mean_t = x.new_tensor([m / scale for m in mean])[:, None, None]
        factor = x.new_tensor([scale / s for s in std])[:, None, None]
        x = x.sub_(mean_t) if bool((factor == 1.0).all()) else x.sub_(mean_t).mul_(factor)
        h, w = x.shape[-2:]
        content = self.content_hw.to(x.device)
        rows = torch.arange(h, device=x.device) < content[..., 0, None]  # b n h
        cols = torch.arange(w, device=x.device) < content[..., 1, None]  # b n w
        inside = (rows[..., :, None] & cols[..., None, :])[:, :, None]  # b n 1 h w
        return x.mul_(inside)

    def _finish_opencv(self) -> Tensor:
        import numpy as np

        from ego3rt.data.images import normalize_into

        b, n, h, w, _ = self.pixels.shape
        out = image_buffer((b, n, 3, h, w))  # in a worker: shared memory, sent without a copy
        rgb = self.normalization == "imagenet"
        for i in range(b):
            for j in range(n):
                ch, cw = self.content_hw[i, j].tolist()
                out[i, j, :, ch:] = 0.0
                out[i, j, :, :ch, cw:] = 0.0
                if ch == 0:
                    continue
                image = self.pixels[i, j, :ch, :cw].numpy()  # ch cw 3 uint8
                if self.photometric is not None and tuple(self.photometric[i, j].tolist()) != IDENTITY:
                    image = _photometric_opencv(image, self.photometric[i, j].tolist(), rgb)
                normalize_into(out[i, j], image, self.normalization, order="rgb" if rgb else "bgr")
        return out.to(self.pixels.device)


def _clip(x, high: float) -> None:
    """In place, to [0, high] (np.minimum / np.maximum: several times faster than np.clip)."""
    import numpy as np

    np.minimum(x, np.float32(high), out=x)
    np.maximum(x, np.float32(0.0), out=x)


def _photometric_opencv(image, params: list[float], rgb_order: bool):
    """:func:`photometric` of one (H, W, 3) uint8 image with OpenCV / NumPy: (H, W, 3) float32.

    HSV to RGB stays within [0, V] (S in [0, 1]), so the result needs no clipping there.
    """
    import cv2
    import numpy as np

    brightness, first, saturation, hue, last = params
    x = image.astype(np.float32)
    if brightness != 0.0 or first != 1.0:
        x += np.float32(brightness)
        x *= np.float32(first)
        _clip(x, 255.0)
    if saturation != 1.0 or hue != 0.0:
        forward, back = (cv2.COLOR_RGB2HSV, cv2.COLOR_HSV2RGB) if rgb_order else (cv2.COLOR_BGR2HSV, cv2.COLOR_HSV2BGR)
        hsv = cv2.cvtColor(x, forward)  # h in [0, 360), s in [0, 1], v in [0, 255]
        if hue != 0.0:
            h = hsv[..., 0]
            h += np.float32(hue)
            np.remainder(h, np.float32(360.0), out=h)
        if saturation != 1.0:
            s = hsv[..., 1]
            s *= np.float32(saturation)
            _clip(s, 1.0)
        x = cv2.cvtColor(hsv, back)
    if last != 1.0:
        x *= np.float32(last)
        _clip(x, 255.0)
    return x
