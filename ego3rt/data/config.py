"""Dataset and image-preprocessing settings."""

from __future__ import annotations

from dataclasses import dataclass

NUSCENES_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")


@dataclass(frozen=True)
class DataConfig:
    dataroot: str = ""
    version: str = "v1.0-trainval"
    train_split: str = "train"
    val_split: str = "val"
    cameras: tuple[str, ...] = NUSCENES_CAMERAS
    # Images are resized to resize_hw, then padded (right/bottom) to a multiple of pad_divisor.
    resize_hw: tuple[int, int] = (900, 1500)
    pad_divisor: int = 32
