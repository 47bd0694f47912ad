"""3D boxes: ego3rt's box vector and its exact mapping to and from nuScenes.

ego3rt box vector, (M, 9), in the BEV frame::

    (x, y, z, l, w, h, yaw, vx, vy)

           +y (left)
            ^     ______________
            |    |      w       |        l: extent along the heading (box +x)
            |    |  l ------->  |        w: extent across it (box +y)
            |    |______________|        yaw: heading about +z, from +x to +y
            +--------------------> +x (forward)

nuScenes stores ``size = (w, l, h)`` and the rotation of the box's own axes in the
global frame, whose +x is the heading. So ``l = size[1], w = size[0], h = size[2]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ego3rt.geometry.transforms import (
    matrix_from_quaternion,
    matrix_from_yaw,
    quaternion_from_matrix,
    yaw_from_matrix,
)

BOX_DIM = 9
X, Y, Z, L, W, H, YAW, VX, VY = range(BOX_DIM)


def lwh_from_wlh(wlh: Tensor) -> Tensor:
    """(..., 3) nuScenes (w, l, h) -> ego3rt (l, w, h)."""
    return wlh[..., [1, 0, 2]]


def wlh_from_lwh(lwh: Tensor) -> Tensor:
    """(..., 3) ego3rt (l, w, h) -> nuScenes (w, l, h)."""
    return lwh[..., [1, 0, 2]]


def boxes_from_nuscenes(
    translation: Tensor, size_wlh: Tensor, rotation: Tensor, velocity: Tensor, bev_from_global: Tensor
) -> Tensor:
    """nuScenes annotations (global frame) -> ego3rt boxes in the BEV frame.

    translation: (M, 3) global box centres; size_wlh: (M, 3); rotation: (M, 4) global
    quaternions (w, x, y, z); velocity: (M, 2) or (M, 3) global m/s (NaN allowed);
    bev_from_global: (4, 4).
    returns (M, 9).
    """
    rot_bev = bev_from_global[:3, :3]
    centre = translation @ rot_bev.T + bev_from_global[:3, 3]
    yaw = yaw_from_matrix(rot_bev @ matrix_from_quaternion(rotation))
    vel3 = torch.cat([velocity[:, :2], torch.zeros_like(velocity[:, :1])], -1)
    vel = (vel3 @ rot_bev.T)[:, :2]
    return torch.cat([centre, lwh_from_wlh(size_wlh), yaw[:, None], vel], dim=-1)


def nuscenes_from_boxes(boxes: Tensor, global_from_bev: Tensor) -> dict[str, Tensor]:
    """ego3rt boxes (M, 9) in the BEV frame -> nuScenes global fields.

    returns translation (M, 3), size (M, 3) as (w, l, h), rotation (M, 4) as (w, x, y, z),
    velocity (M, 2) in the global frame.
    """
    rot = global_from_bev[:3, :3]
    centre = boxes[:, :3] @ rot.T + global_from_bev[:3, 3]
    rotation = quaternion_from_matrix(rot @ matrix_from_yaw(boxes[:, YAW]))
    vel3 = torch.cat([boxes[:, VX:VY + 1], torch.zeros_like(boxes[:, :1])], -1)
    return {
        "translation": centre,
        "size": wlh_from_lwh(boxes[:, L:H + 1]),
        "rotation": rotation,
        "velocity": (vel3 @ rot.T)[:, :2],
    }


def transform_boxes(boxes: Tensor, a_from_b: Tensor) -> Tensor:
    """Boxes (M, 9) in frame b -> (M, 9) in frame a, for a rigid a_from_b (4, 4).

    Centre and velocity are rotated (the velocity in the ground plane), the yaw becomes the heading
    of the rotated box axis in frame a; sizes are unchanged. Computed in a_from_b's dtype.
    """
    boxes = boxes.to(a_from_b.dtype)
    rot = a_from_b[:3, :3]
    centre = boxes[:, :3] @ rot.T + a_from_b[:3, 3]
    yaw = yaw_from_matrix(rot @ matrix_from_yaw(boxes[:, YAW]))
    vel3 = torch.cat([boxes[:, VX:VY + 1], torch.zeros_like(boxes[:, :1])], -1)
    return torch.cat([centre, boxes[:, L:H + 1], yaw[:, None], (vel3 @ rot.T)[:, :2]], dim=-1)


def box_corners(boxes: Tensor) -> Tensor:
    """(M, 9 or 7) -> (M, 8, 3) corners in the order of nuscenes ``Box.corners()``.

    Corners 0-3 face forward (+l/2), 4-7 backward; 0, 1, 4, 5 on the left (+w/2) ...
    exactly as the devkit: x = l/2 [1 1 1 1 -1 -1 -1 -1], y = w/2 [1 -1 -1 1 1 -1 -1 1],
    z = h/2 [1 1 -1 -1 1 1 -1 -1].
    """
    sx = boxes.new_tensor([1, 1, 1, 1, -1, -1, -1, -1])
    sy = boxes.new_tensor([1, -1, -1, 1, 1, -1, -1, 1])
    sz = boxes.new_tensor([1, 1, -1, -1, 1, 1, -1, -1])
    local = torch.stack([sx * boxes[:, L, None], sy * boxes[:, W, None], sz * boxes[:, H, None]], -1) / 2  # m 8 3
    rot = matrix_from_yaw(boxes[:, YAW])  # m 3 3
    return local @ rot.transpose(-1, -2) + boxes[:, None, :3]

