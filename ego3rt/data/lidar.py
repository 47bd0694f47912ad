"""A sample's LIDAR_TOP key-frame points in the BEV frame, read with the devkit's ``LidarPointCloud``.

Used for the auxiliary depth supervision (``model.depth_head``): the points are projected into the
cameras in the training step (:mod:`ego3rt.train.depth`). nuScenes stores (x, y, z, intensity,
ring) float32 per point in the lidar frame; ``bev_from_lidar`` (the record's, float64) moves them
into the BEV frame (the ego at the key frame), where the cameras' poses live.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ego3rt.errors import UserError


def sample_points(root: Path, lidar: dict) -> Tensor:
    """(P, 3) BEV-frame points of a record's ``lidar`` entry (:func:`ego3rt.data.records.lidar_record`)."""
    if lidar.get("error"):
        raise UserError(f"{lidar['error']} (model.depth_head needs the LIDAR_TOP calibration)")
    return read_lidar_points(root / lidar["filename"], lidar["bev_from_lidar"])


def read_lidar_points(path: Path, bev_from_lidar: Tensor) -> Tensor:
    """(P, 3) float32 BEV-frame points of the finite returns in ``path``; UserError naming the file if unreadable."""
    from nuscenes.utils.data_classes import LidarPointCloud

    if not path.is_file():
        raise UserError(f"{path}: missing lidar file (model.depth_head needs the LIDAR_TOP key frames)")
    size = path.stat().st_size
    if size == 0 or size % (5 * 4):
        raise UserError(f"{path}: not a nuScenes lidar file (expected float32 x, y, z, intensity, ring per point: "
                        f"a multiple of 20 bytes, got {size})")
    try:
        cloud = LidarPointCloud.from_file(str(path))
    except (OSError, ValueError, AssertionError) as error:
        raise UserError(f"{path}: not a readable nuScenes lidar file ({error})") from None
    xyz = cloud.points[:3].T.astype(np.float64)  # p 3, lidar frame
    xyz = xyz[np.isfinite(xyz).all(1)]
    pose = bev_from_lidar.double().numpy()
    return torch.from_numpy(xyz @ pose[:3, :3].T + pose[:3, 3]).float()
