"""The cameras of a batch: intrinsics, extrinsics, image size and which cameras exist."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from ego3rt.geometry.transforms import check_rigid, rigid_inverse, transform_points

MIN_DEPTH = 1e-5  # a point is in front of a camera when its depth exceeds this (official code)


@dataclass(frozen=True)
class CameraRig:
    """The cameras of B samples, padded to N cameras each.

    intrinsics:  (B, N, 3, 3) pixel_from_cam, pixels as in :mod:`ego3rt.geometry`.
    ego_from_cam: (B, N, 4, 4) BEV (ego at the LIDAR_TOP key frame) from camera (OpenCV).
    image_size:  (H, W) of the (padded) image tensor every camera of the batch shares.
    valid:       (B, N) bool, False for padding cameras (their matrices are identity).
    """

    intrinsics: Tensor
    ego_from_cam: Tensor
    image_size: tuple[int, int]
    valid: Tensor

    def __post_init__(self) -> None:
        b, n = self.valid.shape
        if self.intrinsics.shape != (b, n, 3, 3):
            raise ValueError(f"intrinsics: expected shape ({b}, {n}, 3, 3), got {tuple(self.intrinsics.shape)}")
        if self.ego_from_cam.shape != (b, n, 4, 4):
            raise ValueError(f"ego_from_cam: expected shape ({b}, {n}, 4, 4), got {tuple(self.ego_from_cam.shape)}")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise ValueError(f"image_size: expected (H, W) > 0, got {self.image_size}")

    @property
    def batch_size(self) -> int:
        return self.valid.shape[0]

    @property
    def num_cameras(self) -> int:
        return self.valid.shape[1]

    @property
    def cam_from_ego(self) -> Tensor:
        """(B, N, 4, 4)"""
        return rigid_inverse(self.ego_from_cam)

    def validate(self) -> None:
        """Raise ValueError (naming the field) on NaN, non-rigid extrinsics or singular intrinsics of valid cameras."""
        k = self.intrinsics[self.valid]
        if not torch.isfinite(k).all():
            raise ValueError("cameras.intrinsics: contains NaN or inf")
        if k.numel() and (torch.linalg.det(k.double()).abs() < 1e-9).any():
            raise ValueError("cameras.intrinsics: singular matrix (expected fx, fy > 0 and last row [0, 0, 1])")
        check_rigid(self.ego_from_cam[self.valid], "cameras.ego_from_cam")
        if (self.valid.sum(dim=1) == 0).any():
            raise ValueError("cameras.valid: a sample has zero valid cameras (expected at least one per sample)")

    def project(self, points_ego: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Project ego-frame points into every camera of their own sample.

        points_ego: (B, P, 3)
        returns: pixels (B, N, P, 2) as (u, v), depth (B, N, P), in_image (B, N, P) bool;
        in_image requires a valid camera, depth > 1e-5 and 0 <= u < W, 0 <= v < H.
        """
        points_cam = transform_points(self.cam_from_ego, points_ego[:, None])  # b n p 3
        depth = points_cam[..., 2]
        uvw = points_cam @ self.intrinsics.transpose(-1, -2)  # b n p 3
        pixels = uvw[..., :2] / depth.clamp(min=MIN_DEPTH)[..., None]
        h, w = self.image_size
        in_image = (
            self.valid[:, :, None]
            & (depth > MIN_DEPTH)
            & (pixels[..., 0] >= 0) & (pixels[..., 0] < w)
            & (pixels[..., 1] >= 0) & (pixels[..., 1] < h)
        )
        return pixels, depth, in_image

    def resized(self, scale_x: float, scale_y: float, image_size: tuple[int, int]) -> "CameraRig":
        """The rig after resizing every image by (scale_x, scale_y) to image_size (H, W)."""
        scale = torch.tensor([scale_x, scale_y, 1.0], dtype=self.intrinsics.dtype, device=self.intrinsics.device)
        return replace(self, intrinsics=self.intrinsics * scale[:, None], image_size=tuple(image_size))

    def cropped(self, left: float, top: float, image_size: tuple[int, int]) -> "CameraRig":
        """The rig after cropping every image at (left, top) to image_size (H, W)."""
        k = self.intrinsics.clone()
        k[..., 0, 2] -= left
        k[..., 1, 2] -= top
        return replace(self, intrinsics=k, image_size=tuple(image_size))

    def padded(self, image_size: tuple[int, int]) -> "CameraRig":
        """The rig after zero-padding every image on the right and bottom to image_size (H, W)."""
        h, w = image_size
        if h < self.image_size[0] or w < self.image_size[1]:
            raise ValueError(f"image_size: padding must not shrink {self.image_size} to {image_size}")
        return replace(self, image_size=(h, w))

    def to(self, device: torch.device | str, dtype: torch.dtype | None = None) -> "CameraRig":
        return replace(
            self,
            intrinsics=self.intrinsics.to(device, dtype or self.intrinsics.dtype),
            ego_from_cam=self.ego_from_cam.to(device, dtype or self.ego_from_cam.dtype),
            valid=self.valid.to(device),
        )

    def select(self, index: Tensor | slice | int) -> "CameraRig":
        """The rig of a subset of the batch (index over B)."""
        if isinstance(index, int):
            index = slice(index, index + 1)
        return replace(self, intrinsics=self.intrinsics[index], ego_from_cam=self.ego_from_cam[index], valid=self.valid[index])

    @staticmethod
    def stack(rigs: list["CameraRig"]) -> "CameraRig":
        """Concatenate rigs over B, padding each to the largest camera count with invalid identity cameras."""
        if not rigs:
            raise ValueError("rigs: expected at least one CameraRig")
        sizes = {r.image_size for r in rigs}
        if len(sizes) != 1:
            raise ValueError(f"rigs: all image sizes must agree after preprocessing, got {sorted(sizes)}")
        n = max(r.num_cameras for r in rigs)

        def pad(x: Tensor, fill: Tensor) -> Tensor:
            extra = n - x.shape[1]
            if extra == 0:
                return x
            return torch.cat([x, fill.to(x).expand(x.shape[0], extra, *fill.shape)], dim=1)

        eye3, eye4 = torch.eye(3), torch.eye(4)
        return CameraRig(
            intrinsics=torch.cat([pad(r.intrinsics, eye3) for r in rigs]),
            ego_from_cam=torch.cat([pad(r.ego_from_cam, eye4) for r in rigs]),
            image_size=rigs[0].image_size,
            valid=torch.cat([pad(r.valid, torch.zeros((), dtype=torch.bool)) for r in rigs]),
        )
