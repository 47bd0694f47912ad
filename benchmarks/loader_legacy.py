"""The training loader's image pipeline as it was before issue 13, kept as bench_loader's reference.

PIL decoding to RGB, OpenCV resize, mmdet's photometric distortion in float HSV, a zero-filled
float32 buffer per sample sent through the DataLoader's shared-memory copy. Not used by ego3rt.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from ego3rt.data.batch import Sample
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.data.images import _mean_std, plan_geometry
from ego3rt.errors import UserError
from ego3rt.geometry.camera_rig import CameraRig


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


class LegacyDataset(NuScenesDataset):
    """NuScenesDataset whose ``load`` is the pre-issue-13 one (same records, same draws, the old pixel pipeline)."""

    def load(self, i: int, rng: random.Random | None = None) -> Sample:
        record = self.index.records[i]
        data = self.cfg.data
        geometries = [plan_geometry(cam["hw"], data, self.train, rng) for cam in record["images"]]
        size = (max(g.padded_hw[0] for g in geometries), max(g.padded_hw[1] for g in geometries))
        n = len(geometries)
        images = torch.zeros(n, 3, *size)
        intrinsics, poses = torch.eye(3).repeat(n, 1, 1), torch.eye(4).repeat(n, 1, 1)
        valid = torch.ones(1, n, dtype=torch.bool)
        for slot, (cam, geometry) in enumerate(zip(record["images"], geometries)):
            image = geometry.apply(read_image(self.root / cam["filename"], cam["hw"]))
            if self.train and data.photometric:
                image = photometric(image, data, rng)
            normalize_into(images[slot], image, data.normalization)
            intrinsics[slot], poses[slot] = geometry.intrinsics(cam["intrinsic"]), cam["bev_from_cam"]
        cameras = CameraRig(intrinsics=intrinsics[None], ego_from_cam=poses[None], image_size=size, valid=valid)
        maps = self.index.map_of(i)
        return Sample(images=images, cameras=cameras, boxes=record["boxes"].float(), labels=record["labels"].clone(),
                      attributes=record["attributes"].clone(), maps=None if maps is None else torch.from_numpy(maps).float(),
                      sample_token=record["token"], global_from_bev=record["global_from_bev"].clone(),
                      camera_names=[cam["channel"] for cam in record["images"]])
