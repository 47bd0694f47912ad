"""``NuScenesDataset``: samples of any nuScenes-format root (real or synthetic) from its cached index.

The devkit is only used to build the index (:mod:`ego3rt.data.index`); ``dataset[i]`` reads
the images and the cached records, so training never queries the devkit per step.
"""

from __future__ import annotations

import random
import warnings
from pathlib import Path

import torch
from torch.utils.data import Dataset

from ego3rt.data.batch import Sample
from ego3rt.data.images import plan_geometry, read_image
from ego3rt.data.index import Index, load_index
from ego3rt.data.lidar import sample_points
from ego3rt.data.raw_images import IDENTITY, RawImages, draw_photometric, image_buffer
from ego3rt.errors import UserError
from ego3rt.geometry.camera_rig import CameraRig


class NuScenesDataset(Dataset):
    """Samples of ``split`` under ``cfg.data`` on ``cfg.grid``.

    train: random crop (if configured) and photometric distortion. skip_bad (or
    ``cfg.data.skip_bad``): samples with bad input are skipped with a warning and counted
    (``self.skipped`` at index time, ``self.bad_loads`` for images that fail to decode,
    which are replaced by the next good sample), instead of raising UserError.
    allow_missing_cameras (evaluation and inference): a sample lacking some of ``data.cameras``
    keeps their slots as padding cameras (zero image, ``valid`` False), with one warning naming
    them, instead of raising UserError; every sample then has ``len(data.cameras)`` camera slots.
    raw_images: samples carry :class:`ego3rt.data.raw_images.RawImages` (uint8, photometric
    parameters) and ``images`` None; ``Sample.to`` / ``Batch.to(device)`` finish them on the
    device. Otherwise ``images`` are finished here (the same values).
    Training samples of a model with a depth head (``model.depth_head.enabled``) also carry the key
    frame's lidar ``points`` (:mod:`ego3rt.data.lidar`); ``lidar`` True / False: every sample does / none does.
    """

    def __init__(self, cfg, split: str, train: bool, skip_bad: bool = False, allow_missing_cameras: bool = False,
                 raw_images: bool = False, lidar: bool | None = None) -> None:
        if cfg.data.normalization == "auto":  # a config not made by load_run_config
            from ego3rt.pretrained import resolve_normalization

            cfg = resolve_normalization(cfg)
            if cfg.data.normalization == "auto":
                raise UserError(f"model.backbone.pretrained: no such file {cfg.model.backbone.pretrained!r} "
                                f"(data.normalization 'auto' follows it)")
        self.cfg = cfg
        self.raw_images = raw_images
        self.split = split
        self.train = train
        self.skip_bad = skip_bad or cfg.data.skip_bad
        self.root = Path(cfg.data.dataroot)
        self.index: Index = load_index(cfg, split, self.skip_bad, allow_missing=allow_missing_cameras)
        self.bad_loads = 0
        for hw in sorted({tuple(cam["hw"]) for r in self.index.records for cam in r["images"]}):
            plan_geometry(hw, cfg.data, train=False)  # a size the image settings cannot take fails here, before any run writes
        model = getattr(cfg, "model", None)
        self.points = (train and model is not None and model.depth_head.enabled) if lidar is None else lidar
        self.content_sizes = train and model is not None and model.perspective_head.enabled  # its targets need them
        self.missing_cameras = sorted({c for r in self.index.records for c in r.get("missing", [])},
                                      key=list(cfg.data.cameras).index)
        if self.missing_cameras:
            lacking = sum(1 for r in self.index.records if r.get("missing"))
            warnings.warn(f"split '{split}': {lacking} of {len(self)} samples lack camera(s) {', '.join(self.missing_cameras)} "
                          f"of data.cameras; their slots are masked (the model sees the other cameras)", stacklevel=2)

    @property
    def skipped(self) -> list[str]:
        """Messages of the samples the index left out (only with skip_bad)."""
        return self.index.skipped

    @property
    def records(self) -> list[dict]:
        return self.index.records

    def __len__(self) -> int:
        return len(self.index.records)

    def __getitem__(self, key: int | tuple[int, int]) -> Sample:
        """Sample ``key``, or ``(index, seed)``: then its augmentation draws from ``random.Random(seed)``
        (see :class:`ego3rt.data.loader.AugmentationSeeds`), else from the process's ``random``."""
        i, rng = (key[0], random.Random(key[1])) if isinstance(key, tuple) else (key, None)
        if not self.skip_bad:
            return self.load(i, rng)
        for step in range(len(self)):
            j = (i + step) % len(self)
            try:
                return self.load(j, rng)
            except UserError as error:
                self.bad_loads += 1
                warnings.warn(f"skip_bad: {error} (sample {j} skipped; {self.bad_loads} bad loads so far in this process)", stacklevel=2)
        raise UserError(f"split '{self.split}': no sample could be loaded")

    def load(self, i: int, rng: random.Random | None = None) -> Sample:
        """Sample i, raising UserError on bad input; training augmentation draws from rng (default: ``random``)."""
        record = self.index.records[i]
        data = self.cfg.data
        geometries = [plan_geometry(cam["hw"], data, self.train, rng) for cam in record["images"]]
        # cameras of other source sizes: pad all to the largest (right / bottom, intrinsics unchanged)
        size = (max(g.padded_hw[0] for g in geometries), max(g.padded_hw[1] for g in geometries))
        slots = record.get("slots", list(range(len(geometries))))  # camera slot of each image
        n_slots = len(data.cameras) if "slots" in record else len(geometries)
        # Decoded in OpenCV's BGR (kept for caffe), resized once straight into the uint8 buffer
        # (padding and missing slots zero); the float work is RawImages.finish.
        style = data.normalization
        pixels = image_buffer((n_slots, *size, 3), torch.uint8, shared=self.raw_images)  # n h w 3
        content = torch.zeros(n_slots, 2, dtype=torch.long)  # n 2: each image's (h, w) before padding
        params = torch.tensor([IDENTITY] * n_slots) if self.train and data.photometric else None  # n 5
        intrinsics, poses = torch.eye(3).repeat(n_slots, 1, 1), torch.eye(4).repeat(n_slots, 1, 1)
        valid = torch.zeros(1, n_slots, dtype=torch.bool)
        order = "rgb" if style == "imagenet" else "bgr"
        for slot, cam, geometry in zip(slots, record["images"], geometries):
            buffer = pixels[slot].numpy()  # h w 3, a view
            h, w = geometry.apply(read_image(self.root / cam["filename"], cam["hw"], order=order), out=buffer).shape[:2]
            buffer[h:] = 0
            buffer[:h, w:] = 0
            content[slot] = torch.tensor([h, w])
            if params is not None:
                params[slot] = torch.tensor(draw_photometric(data, rng))
            intrinsics[slot], poses[slot], valid[0, slot] = geometry.intrinsics(cam["intrinsic"]), cam["bev_from_cam"], True
        pixels[~valid[0]] = 0
        raw = RawImages(pixels[None], content[None], None if params is None else params[None], style)
        images = None if self.raw_images else raw.finish()[0]
        cameras = CameraRig(intrinsics=intrinsics[None], ego_from_cam=poses[None], image_size=size, valid=valid)  # 1 n
        maps = self.index.map_of(i)
        keep = slice(None)
        if self.train and data.min_train_visibility:  # unknown visibility (0) is kept
            level = record["visibility"]
            keep = (level >= data.min_train_visibility) | (level == 0)
        return Sample(
            images=images,
            raw=raw if self.raw_images else None,
            cameras=cameras,
            boxes=record["boxes"][keep].float(),
            labels=record["labels"][keep].clone(),
            attributes=record["attributes"][keep].clone(),
            maps=None if maps is None else torch.from_numpy(maps).float(),
            sample_token=record["token"],
            global_from_bev=record["global_from_bev"].clone(),
            camera_names=list(data.cameras) if "slots" in record else [cam["channel"] for cam in record["images"]],
            points=sample_points(self.root, record["lidar"]) if self.points else None,
            content_hw=content if self.points or self.content_sizes else None,
        )
