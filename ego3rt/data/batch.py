"""One sample and a batch of samples, and ``collate`` (pads cameras and images, keeps the valid mask)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from ego3rt.data.images import pad_to
from ego3rt.geometry.camera_rig import CameraRig


def _to(value, device):
    if isinstance(value, (Tensor, CameraRig)):
        return value.to(device)
    if isinstance(value, list):
        return [_to(v, device) for v in value]
    return value


@dataclass
class Sample:
    """One sample, the fields of :class:`Batch` without the batch axis.

    images: (N, 3, H, W) float32 normalised; cameras: CameraRig with B = 1 (ego_from_cam in the
    BEV frame); boxes (M, 9) float32 BEV frame (NaN velocity where the devkit has none);
    labels (M,) long; attributes (M,) long (-1: none); maps (5, Hs, Ws) float32 or None;
    sample_token; global_from_bev (4, 4) float64; camera_names [N], the channel of each camera slot
    (a missing camera's slot too, see ``NuScenesDataset(allow_missing_cameras=True)``; ``cameras.valid`` says which are real).
    """

    images: Tensor
    cameras: CameraRig
    boxes: Tensor
    labels: Tensor
    attributes: Tensor
    maps: Tensor | None
    sample_token: str
    global_from_bev: Tensor
    camera_names: list[str]

    def to(self, device: torch.device | str) -> "Sample":
        return replace(self, **{f.name: _to(getattr(self, f.name), device) for f in fields(self)})


@dataclass
class Batch:
    """B samples. images (B, N, 3, H, W) float32, padding cameras and pixels are zero.

    cameras: CameraRig (B, N), ``valid`` marks the real cameras; boxes / labels / attributes:
    lists of (M_b, 9) / (M_b,) / (M_b,); maps: (B, 5, Hs, Ws) float32 in {0, 1} on cfg.grid.seg,
    indexed [iy, ix], or None; sample_tokens [B]; global_from_bev (B, 4, 4) float64;
    camera_names [B][N_b] (each sample's slots; the padding cameras added by ``collate`` are not named).
    """

    images: Tensor
    cameras: CameraRig
    boxes: list[Tensor]
    labels: list[Tensor]
    attributes: list[Tensor]
    maps: Tensor | None
    sample_tokens: list[str]
    global_from_bev: Tensor
    camera_names: list[list[str]]

    def to(self, device: torch.device | str) -> "Batch":
        return replace(self, **{f.name: _to(getattr(self, f.name), device) for f in fields(self)})

    def pin_memory(self) -> "Batch":
        """Called by DataLoader(pin_memory=True)."""
        pin = lambda t: t.pin_memory() if isinstance(t, Tensor) else t  # noqa: E731
        cams = self.cameras
        return replace(
            self,
            images=pin(self.images),
            cameras=replace(cams, intrinsics=pin(cams.intrinsics), ego_from_cam=pin(cams.ego_from_cam), valid=pin(cams.valid)),
            maps=pin(self.maps),
        )

    def __len__(self) -> int:
        return len(self.sample_tokens)


def collate(samples: list[Sample]) -> Batch:
    """Stack samples, padding to the largest camera count (invalid identity cameras, zero images) and image size."""
    if not samples:
        raise ValueError("samples: expected at least one Sample")
    n = max(s.images.shape[0] for s in samples)
    h = max(s.images.shape[-2] for s in samples)
    w = max(s.images.shape[-1] for s in samples)
    if all(s.images.shape == (n, 3, h, w) for s in samples):  # nothing to pad: no zero fill (a view for B = 1)
        images = samples[0].images[None] if len(samples) == 1 else torch.stack([s.images for s in samples])
    else:
        images = torch.zeros(len(samples), n, 3, h, w, dtype=samples[0].images.dtype)
        for i, s in enumerate(samples):
            images[i, : s.images.shape[0]] = pad_to(s.images, (h, w))
    cameras = CameraRig.stack([s.cameras.padded((h, w)) for s in samples])
    have_maps = [s.maps is not None for s in samples]
    if any(have_maps) and not all(have_maps):
        raise ValueError("samples: either every sample has map targets or none has")
    return Batch(
        images=images,
        cameras=cameras,
        boxes=[s.boxes for s in samples],
        labels=[s.labels for s in samples],
        attributes=[s.attributes for s in samples],
        maps=torch.stack([s.maps for s in samples]) if all(have_maps) else None,
        sample_tokens=[s.sample_token for s in samples],
        global_from_bev=torch.stack([s.global_from_bev for s in samples]),
        camera_names=[list(s.camera_names) for s in samples],
    )
