"""One sample and a batch of samples, and ``collate`` (pads cameras and images, keeps the valid mask)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from ego3rt.data.images import pad_to
from ego3rt.data.raw_images import RawImages
from ego3rt.geometry.camera_rig import CameraRig


def _moved(item, device):
    moved = replace(item, **{f.name: _to(getattr(item, f.name), device) for f in fields(item) if f.name != "raw"})
    if item.raw is not None:
        moved = replace(moved, images=item.raw.to(device).finish()[0 if isinstance(item, Sample) else slice(None)], raw=None)
    return moved


def _to(value, device):
    if isinstance(value, (Tensor, CameraRig)):
        return value.to(device)
    if isinstance(value, list):
        return [_to(v, device) for v in value]
    return value


@dataclass
class Sample:
    """One sample, the fields of :class:`Batch` without the batch axis.

    images: (N, 3, H, W) float32 normalised, or None while ``raw`` holds them unfinished (a loader built
    with ``raw_images=True``: ``to(device)`` finishes them there); cameras: CameraRig with B = 1 (ego_from_cam in the
    BEV frame); boxes (M, 9) float32 BEV frame (NaN velocity where the devkit has none);
    labels (M,) long; attributes (M,) long (-1: none); maps (5, Hs, Ws) float32 or None;
    sample_token; global_from_bev (4, 4) float64; camera_names [N], the channel of each camera slot
    (a missing camera's slot too, see ``NuScenesDataset(allow_missing_cameras=True)``; ``cameras.valid`` says which are real);
    points (P, 3) float32 the key frame's lidar points in the BEV frame, or None (only loaded for depth supervision);
    content_hw (N, 2) long each camera's image size before padding (0 for a missing slot), or None (only loaded for
    the depth and perspective heads' training targets).
    """

    images: Tensor | None
    cameras: CameraRig
    boxes: Tensor
    labels: Tensor
    attributes: Tensor
    maps: Tensor | None
    sample_token: str
    global_from_bev: Tensor
    camera_names: list[str]
    raw: RawImages | None = None
    points: Tensor | None = None
    content_hw: Tensor | None = None

    def to(self, device: torch.device | str) -> "Sample":
        return _moved(self, device)


@dataclass
class Batch:
    """B samples. images (B, N, 3, H, W) float32, padding cameras and pixels are zero (None while ``raw``
    holds them as uint8: ``to(device)`` finishes them on the device, see :mod:`ego3rt.data.raw_images`).

    cameras: CameraRig (B, N), ``valid`` marks the real cameras; boxes / labels / attributes:
    lists of (M_b, 9) / (M_b,) / (M_b,); maps: (B, 5, Hs, Ws) float32 in {0, 1} on cfg.grid.seg,
    indexed [iy, ix], or None; sample_tokens [B]; global_from_bev (B, 4, 4) float64;
    camera_names [B][N_b] (each sample's slots; the padding cameras added by ``collate`` are not named);
    points: list of (P_b, 3) BEV-frame lidar points or None; content_hw (B, N, 2) or None (see :class:`Sample`).
    """

    images: Tensor | None
    cameras: CameraRig
    boxes: list[Tensor]
    labels: list[Tensor]
    attributes: list[Tensor]
    maps: Tensor | None
    sample_tokens: list[str]
    global_from_bev: Tensor
    camera_names: list[list[str]]
    raw: RawImages | None = None
    points: list[Tensor] | None = None
    content_hw: Tensor | None = None

    def to(self, device: torch.device | str) -> "Batch":
        """On ``device``, with ``images`` finished there from ``raw`` (uint8 crosses the bus, not float32)."""
        return _moved(self, device)

    def pin_memory(self) -> "Batch":
        """Called by DataLoader(pin_memory=True)."""
        pin = lambda t: t.pin_memory() if isinstance(t, Tensor) else t  # noqa: E731
        cams = self.cameras
        return replace(
            self,
            images=pin(self.images),
            raw=None if self.raw is None else self.raw.pin_memory(),
            cameras=replace(cams, intrinsics=pin(cams.intrinsics), ego_from_cam=pin(cams.ego_from_cam), valid=pin(cams.valid)),
            maps=pin(self.maps),
        )

    def __len__(self) -> int:
        return len(self.sample_tokens)


def _stacked(tensors: list[Tensor]) -> Tensor:
    """torch.stack, into shared memory inside a loader worker (sent to the main process without a copy)."""
    if len(tensors) == 1:
        return tensors[0][None]
    from torch.utils.data import get_worker_info

    out = None
    if get_worker_info() is not None:
        from ego3rt.data.raw_images import shared_empty

        out = shared_empty((len(tensors), *tensors[0].shape), tensors[0].dtype)
    return torch.stack(tensors, out=out)


def _images(images: list[Tensor], n: int, h: int, w: int) -> Tensor:
    """(B, n, 3, h, w) of per-sample (N_b, 3, H_b, W_b): stacked, or zero-padded when the sizes differ."""
    if all(i.shape == (n, 3, h, w) for i in images):  # nothing to pad: no zero fill (a view for B = 1)
        return _stacked(images)
    out = torch.zeros(len(images), n, 3, h, w, dtype=images[0].dtype)
    for b, image in enumerate(images):
        out[b, : image.shape[0]] = pad_to(image, (h, w))
    return out


def _raw(raws: list[RawImages], n: int, h: int, w: int) -> RawImages:
    if all(r.pixels.shape[1:] == (n, h, w, 3) for r in raws):
        pixels = _stacked([r.pixels[0] for r in raws])
    else:
        pixels = torch.zeros(len(raws), n, h, w, 3, dtype=torch.uint8)
        for b, r in enumerate(raws):
            _, count, height, width, _ = r.pixels.shape
            pixels[b, :count, :height, :width] = r.pixels[0]
    content = torch.zeros(len(raws), n, 2, dtype=torch.long)
    for b, r in enumerate(raws):
        content[b, : r.content_hw.shape[1]] = r.content_hw[0]
    photometric = None
    if all(r.photometric is not None for r in raws):
        from ego3rt.data.raw_images import IDENTITY

        photometric = torch.tensor([IDENTITY]).repeat(len(raws), n, 1)
        for b, r in enumerate(raws):
            photometric[b, : r.photometric.shape[1]] = r.photometric[0]
    return RawImages(pixels, content, photometric, raws[0].normalization)


def collate(samples: list[Sample]) -> Batch:
    """Stack samples, padding to the largest camera count (invalid identity cameras, zero images) and image size."""
    if not samples:
        raise ValueError("samples: expected at least one Sample")
    raw = [s.raw is not None for s in samples]
    if any(raw) and not all(raw):
        raise ValueError("samples: either every sample has raw images or none has")
    shapes = [s.raw.pixels.permute(0, 1, 4, 2, 3).shape[1:] if s.raw is not None else s.images.shape for s in samples]
    n = max(shape[0] for shape in shapes)
    h = max(shape[-2] for shape in shapes)
    w = max(shape[-1] for shape in shapes)
    cameras = CameraRig.stack([s.cameras.padded((h, w)) for s in samples])
    have_maps = [s.maps is not None for s in samples]
    if any(have_maps) and not all(have_maps):
        raise ValueError("samples: either every sample has map targets or none has")
    have_points = [s.points is not None for s in samples]
    if any(have_points) and not all(have_points):
        raise ValueError("samples: either every sample has lidar points or none has")
    return Batch(
        images=None if all(raw) else _images([s.images for s in samples], n, h, w),
        cameras=cameras,
        boxes=[s.boxes for s in samples],
        labels=[s.labels for s in samples],
        attributes=[s.attributes for s in samples],
        maps=torch.stack([s.maps for s in samples]) if all(have_maps) else None,
        sample_tokens=[s.sample_token for s in samples],
        global_from_bev=torch.stack([s.global_from_bev for s in samples]),
        camera_names=[list(s.camera_names) for s in samples],
        raw=_raw([s.raw for s in samples], n, h, w) if all(raw) else None,
        points=[s.points for s in samples] if all(have_points) else None,
        content_hw=_content([s.content_hw for s in samples], n) if all(s.content_hw is not None for s in samples) else None,
    )


def _content(sizes: list[Tensor], n: int) -> Tensor:
    """(B, n, 2) of per-sample (N_b, 2), zero for the padding cameras."""
    out = torch.zeros(len(sizes), n, 2, dtype=torch.long)
    for b, size in enumerate(sizes):
        out[b, : size.shape[0]] = size
    return out
