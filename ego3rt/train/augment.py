"""3D (BEV) feature augmentation: one random similarity per sample, applied to features, boxes and maps alike.

Per sample a rotation by theta ~ U(-22.5, 22.5) deg, a scale s ~ U(0.95, 1.05), a mirror x -> -x
and a mirror y -> -y, each applied or not as ``AugmentConfig.scheme`` draws it: "authors" (default,
the released configuration) applies rotation + scale together with p 0.5 and, with p 0.5, exactly
one mirror (x or y); "independent" draws the four by their own probabilities. In homogeneous 2D
metric coordinates of the BEV plane::

    aug_from_bev = Flip @ (s * Rot(theta))          p_aug = aug_from_bev @ p_bev
    bev_from_aug = inv(aug_from_bev)                (what ``warp_bev`` takes)

The model resamples its BEV features with ``warp_bev(bev, bev_from_aug, grid)``, so whatever
sat at p_bev appears at p_aug. Boxes follow the same map: centres and velocities through
aug_from_bev, the heading vector (cos yaw, sin yaw) through its linear part (a mirror turns
yaw into pi - yaw or -yaw), l and w times s. Unlike the authors' code (features shrink by 1/s
while boxes grow by s) features and boxes scale the same way. z and h are kept by default:
the warp scales the BEV plane only (``scale_height`` also scales them, as mmdet3d scales 3D boxes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ego3rt.geometry.boxes import BOX_DIM, H, L, VX, VY, W, X, Y, YAW, Z
from ego3rt.geometry.grid import BevGrid, warp_bev
from ego3rt.train.loss_config import AugmentConfig


def aug_from_bev_matrix(theta: Tensor, scale: Tensor, flip_x: Tensor, flip_y: Tensor) -> Tensor:
    """(B,) angles (rad), scales, bool mirrors -> aug_from_bev (B, 3, 3) = Flip @ (s Rot(theta))."""
    c, s = torch.cos(theta) * scale, torch.sin(theta) * scale
    fx = 1.0 - 2.0 * flip_x.to(theta.dtype)
    fy = 1.0 - 2.0 * flip_y.to(theta.dtype)
    m = torch.zeros(*theta.shape, 3, 3, dtype=theta.dtype, device=theta.device)
    m[..., 0, 0], m[..., 0, 1] = fx * c, -fx * s
    m[..., 1, 0], m[..., 1, 1] = fy * s, fy * c
    m[..., 2, 2] = 1.0
    return m


def draw_bev_from_aug(batch_size: int, cfg: AugmentConfig, generator: torch.Generator | None = None) -> Tensor:
    """Random bev_from_aug (B, 3, 3) on the CPU (identity where nothing was drawn or when disabled)."""
    rotate, scale_on, flip_x, flip_y, u = draw_decisions(batch_size, cfg, generator)
    theta = torch.where(rotate, (2 * u[:, 4] - 1) * math.radians(cfg.max_rotation_deg), 0.0)
    low, high = cfg.scale_range
    scale = torch.where(scale_on, low + u[:, 5] * (high - low), 1.0)
    return torch.linalg.inv(aug_from_bev_matrix(theta, scale, flip_x, flip_y)).float()


def draw_decisions(batch_size: int, cfg: AugmentConfig, generator: torch.Generator | None = None) -> tuple[Tensor, ...]:
    """Which transforms apply to each sample: rotate, scale, flip_x, flip_y (B,) bool, and the
    uniforms u (B, 6) they came from (u[:, 4] and u[:, 5] draw the angle and the scale)."""
    u = torch.rand(batch_size, 6, generator=generator, dtype=torch.float64)  # b 6, one row per sample
    if not cfg.enabled:
        never = torch.zeros(batch_size, dtype=torch.bool)
        return never, never, never, never, u
    if cfg.scheme == "authors":
        rotate = scale = u[:, 0] < cfg.rotate_scale_prob
        flip = u[:, 1] < cfg.flip_prob
        along_x = u[:, 2] < 0.5
        return rotate, scale, flip & along_x, flip & ~along_x, u
    return u[:, 0] < cfg.rotate_prob, u[:, 1] < cfg.scale_prob, u[:, 2] < cfg.flip_x_prob, u[:, 3] < cfg.flip_y_prob, u


def augment_boxes(boxes: Tensor, aug_from_bev: Tensor, scale_height: bool = False) -> Tensor:
    """BEV-frame boxes (M, 9) -> the same boxes in the augmented frame, (M, 9).

    aug_from_bev: (3, 3) similarity (rotation, uniform scale, mirrors, translation). A velocity
    with a NaN component comes out as (NaN, NaN); yaw is wrapped to (-pi, pi].
    """
    if boxes.dim() != 2 or boxes.shape[1] != BOX_DIM or aug_from_bev.shape != (3, 3):
        raise ValueError(f"boxes, aug_from_bev: expected (M, {BOX_DIM}) and (3, 3), got {tuple(boxes.shape)}, {tuple(aug_from_bev.shape)}")
    linear = aug_from_bev[:2, :2].to(boxes.dtype)
    scale = torch.sqrt(torch.linalg.det(linear).abs())
    heading = torch.stack([torch.cos(boxes[:, YAW]), torch.sin(boxes[:, YAW])], -1) @ linear.T  # m 2
    out = boxes.clone()
    out[:, X : Y + 1] = boxes[:, X : Y + 1] @ linear.T + aug_from_bev[:2, 2].to(boxes.dtype)
    out[:, L : W + 1] = boxes[:, L : W + 1] * scale
    if scale_height:
        out[:, Z] = boxes[:, Z] * scale
        out[:, H] = boxes[:, H] * scale
    out[:, YAW] = torch.atan2(heading[:, 1], heading[:, 0])
    velocity = boxes[:, VX : VY + 1]
    unknown = torch.isnan(velocity).any(dim=-1)  # one unknown component makes the whole velocity unknown
    out[:, VX : VY + 1] = torch.nan_to_num(velocity, nan=0.0) @ linear.T
    out[unknown, VX : VY + 1] = float("nan")
    return out


def augment_maps(maps: Tensor, bev_from_aug: Tensor, grid: BevGrid) -> tuple[Tensor, Tensor]:
    """Map targets (B, C, Hs, Ws) in {0, 1} on ``grid`` -> (augmented maps in {0, 1}, valid (B, 1, Hs, Ws)).

    Resampled with the same ``warp_bev`` as the features and re-binarised at 0.5; ``valid``
    is 0 where the augmented cell comes from outside the original map (unknown, not "empty").
    """
    warped = warp_bev(maps.float(), bev_from_aug.to(maps.device), grid)
    valid = warp_bev(torch.ones_like(maps[:, :1], dtype=torch.float32), bev_from_aug.to(maps.device), grid)
    return (warped >= 0.5).to(maps.dtype), (valid >= 0.5).float()


@dataclass
class BevAugmentation:
    """The augmentation of one batch: ``bev_from_aug`` (B, 3, 3) for the model's ``warp_bev``, and
    the matching transforms of that batch's targets.

        aug = BevAugmentation.draw(len(batch.boxes), cfg.train.augment, generator)
        boxes = aug.boxes(batch.boxes); maps, valid = aug.maps(batch.maps, cfg.grid.seg)
        out = model(batch, bev_from_aug=aug.bev_from_aug)
    """

    bev_from_aug: Tensor
    scale_height: bool = False

    @classmethod
    def draw(cls, batch_size: int, cfg: AugmentConfig, generator: torch.Generator | None = None) -> "BevAugmentation":
        return cls(draw_bev_from_aug(batch_size, cfg, generator), cfg.scale_height)

    @property
    def aug_from_bev(self) -> Tensor:
        return torch.linalg.inv(self.bev_from_aug.double()).float()

    def boxes(self, boxes: list[Tensor]) -> list[Tensor]:
        """Per-sample (M_b, 9) boxes -> the same in each sample's augmented frame."""
        if len(boxes) != len(self.bev_from_aug):
            raise ValueError(f"boxes: expected {len(self.bev_from_aug)} samples, got {len(boxes)}")
        a = self.aug_from_bev
        return [augment_boxes(box, a[b].to(box.device), self.scale_height) for b, box in enumerate(boxes)]

    def maps(self, maps: Tensor, grid: BevGrid) -> tuple[Tensor, Tensor]:
        """(B, C, Hs, Ws) map targets -> (augmented maps, valid mask (B, 1, Hs, Ws))."""
        return augment_maps(maps, self.bev_from_aug, grid)
