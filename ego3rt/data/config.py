"""Dataset and image-preprocessing settings (defaults: the real nuScenes and the authors' input pipeline)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ego3rt.config.checks import at_least, in_range, non_negative

NUSCENES_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")


@dataclass(frozen=True)
class DataConfig:
    """Where the data is and how an image becomes a network input.

    Image pipeline (geometry folded into the intrinsics, see :mod:`ego3rt.data.images`)::

        source (H0, W0) --resize--> resize_hw, or (H0 * sy, W0 * sx) by resize_scale
                        [training: x s ~ U(resize_jitter)] --crop--> crop_hw (or what evaluation keeps)
                        --mirror (training, flip_prob)--> --pad right/bottom--> multiple of pad_divisor
                                                              (to_divisor "crop": cut to one, before the mirror)

    Official: 1600x900 -> 1500x900 (fx, cx * 0.9375) -> pad to 1504x928, caffe BGR, std 1. The
    default resize_scale (0.9375, 1) gives exactly that on nuScenes, and the same non-uniform
    squeeze on any other image size (a synthetic 352x198 world: 330x198 -> 352x224).
    """

    dataroot: str = ""
    version: str = "v1.0-trainval"
    train_split: str = "train"
    val_split: str = "val"
    cameras: tuple[str, ...] = NUSCENES_CAMERAS
    # Images are resized to resize_hw (H, W) when set, else by resize_scale (sx, sy) (sizes
    # rounded), then optionally cropped, then padded (right/bottom) to a multiple of pad_divisor.
    resize_hw: tuple[int, int] | None = None
    resize_scale: tuple[float, float] = (0.9375, 1.0)
    # (H, W) crop after resizing; None keeps the whole image. Evaluation crops at the bottom
    # centre; training crops at a random offset when random_crop is true.
    crop_hw: tuple[int, int] | None = None
    random_crop: bool = False
    # Training only: each image is resized by a further factor s drawn uniformly from this (low, high)
    # range (both axes, drawn per image), then cut at a random offset to the size evaluation keeps
    # when s > 1, or padded (right / bottom) to it when s < 1: BEVDet's image-view scale augmentation.
    # The intrinsics follow (fx, fy, cx, cy * s, minus the offset), so every projection stays exact and
    # the BEV targets are unchanged; batch shapes are those of evaluation. (1, 1): off (the authors').
    resize_jitter: tuple[float, float] = (1.0, 1.0)
    # Training only: mirror each image left-right with this probability (drawn per image), the
    # intrinsics mirrored with it (fx -> -fx, cx -> W - cx), so every projection stays exact and the
    # BEV targets are unchanged (the image-view flip of BEVDet's augmentation). 0: never (the authors').
    flip_prob: float = 0.0
    pad_divisor: int = 32
    # How an image that is not a multiple of pad_divisor becomes one: "pad" adds zeros on the right and
    # bottom (the authors'); "crop" (ours) cuts it to the largest multiple inside, as crop_hw cuts (evaluation
    # keeps the bottom centre: the sky goes, the road stays; training with random_crop: a random offset), so
    # the network computes no padding. A synthetic 352x198 image: 352x192 instead of 352x224.
    to_divisor: Literal["pad", "crop"] = "pad"
    # "caffe": BGR, minus mean, std 1 (the authors' ResNet); "imagenet": RGB in [0, 1], ImageNet mean/std;
    # "auto": what the backbone weights expect (model.backbone.pretrained; caffe without a file),
    # resolved when the config is loaded and recorded so in every checkpoint (ego3rt.pretrained).
    normalization: Literal["auto", "caffe", "imagenet"] = "auto"
    # Photometric distortion in training, as mmdet's PhotoMetricDistortion (each step p = 1/2):
    # brightness + U(-32, 32) of 255, contrast and saturation * U(0.5, 1.5), hue + U(-18, 18) deg.
    # Never touches the geometry.
    photometric: bool = True
    brightness: float = 32.0
    contrast: float = 0.5
    saturation: float = 0.5
    hue: float = 18.0
    # BEV map targets from the map expansion; when the root has no maps/expansion folder
    # the batch's maps are None.
    maps: bool = True
    # Index cache folder; "" means $EGO3RT_CACHE, else <dataroot>/.ego3rt_cache.
    cache_dir: str = ""
    # Processes rasterising map targets while building the index (0: one per CPU, at most 16).
    index_workers: int = 0
    # Refuse to build a missing index (training on a cluster: run `ego3rt index` once beforehand).
    index_required: bool = False
    # Training targets only: leave out boxes whose nuScenes visibility level (1: 0-40 %, 2: 40-60 %,
    # 3: 60-80 %, 4: 80-100 % of the object visible in the 6 images) is below this; 0 keeps every box
    # the devkit keeps (the authors' choice). Evaluation always scores every box the devkit keeps.
    min_train_visibility: int = 0
    # Skip samples with bad input (with a warning and a count) instead of raising.
    skip_bad: bool = False

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ValueError("cameras: expected at least one camera channel")
        if self.resize_hw is not None and min(self.resize_hw) <= 0:
            raise ValueError(f"resize_hw: expected positive (H, W), got {self.resize_hw}")
        if min(self.resize_scale) <= 0:
            raise ValueError(f"resize_scale: expected positive (sx, sy), got {self.resize_scale}")
        if self.crop_hw is not None and min(self.crop_hw) <= 0:
            raise ValueError(f"crop_hw: expected positive (H, W), got {self.crop_hw}")
        if self.crop_hw is not None and self.resize_hw is not None and (self.crop_hw[0] > self.resize_hw[0] or self.crop_hw[1] > self.resize_hw[1]):
            raise ValueError(f"crop_hw: expected no larger than resize_hw {self.resize_hw}, got {self.crop_hw}")
        if self.pad_divisor <= 0:
            raise ValueError(f"pad_divisor: expected a positive integer, got {self.pad_divisor}")
        kept = self.crop_hw or self.resize_hw
        if self.to_divisor == "crop" and kept is not None and min(kept) < self.pad_divisor:
            raise ValueError(f"to_divisor: crop needs an image of at least pad_divisor ({self.pad_divisor}) pixels a side, "
                             f"got {list(kept)} (H, W)")
        if len(set(self.cameras)) != len(self.cameras) or not all(self.cameras):
            raise ValueError(f"cameras: expected distinct camera channels, got {list(self.cameras)}")
        non_negative(brightness=self.brightness)
        in_range(0.0, 1.0, contrast=self.contrast, saturation=self.saturation)
        in_range(0.0, 180.0, hue=self.hue)
        at_least(0, index_workers=self.index_workers)
        in_range(0, 4, min_train_visibility=self.min_train_visibility)
        in_range(0.0, 1.0, flip_prob=self.flip_prob)
        low, high = self.resize_jitter
        if not 0 < low <= high:
            raise ValueError(f"resize_jitter: expected (low, high) with 0 < low <= high, got {list(self.resize_jitter)}")

    def split(self, train: bool) -> str:
        return self.train_split if train else self.val_split
