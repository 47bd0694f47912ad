"""Sensor poses composed through the global frame, exactly as the nuScenes devkit does.

Every sample_data has its own ego pose (cameras fire at other times than the lidar), so a
camera's pose in the BEV frame (ego at the LIDAR_TOP key frame) is::

    bev_from_cam = bev_from_global @ global_from_ego(t_cam) @ ego(t_cam)_from_cam
                 = inv(global_from_ego(t_lidar)) @ global_from_ego(t_cam) @ ego_from_cam

``calibrated_sensor`` rows store ego_from_sensor; ``ego_pose`` rows store global_from_ego.
All matrices here are float64.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from ego3rt.geometry.transforms import make_transform, rigid_inverse


def transform_from_record(record: Mapping[str, Any]) -> Tensor:
    """(4, 4) float64 from a nuScenes record with ``translation`` and ``rotation`` (w, x, y, z)."""
    return make_transform(
        torch.tensor(record["rotation"], dtype=torch.float64),
        torch.tensor(record["translation"], dtype=torch.float64),
    )


def bev_from_sensor(
    calibrated_sensor: Mapping[str, Any], sensor_ego_pose: Mapping[str, Any], lidar_ego_pose: Mapping[str, Any]
) -> Tensor:
    """bev_from_sensor (4, 4) float64 for one sample_data, through the global frame."""
    ego_from_sensor = transform_from_record(calibrated_sensor)
    global_from_sensor_ego = transform_from_record(sensor_ego_pose)
    bev_from_global = rigid_inverse(transform_from_record(lidar_ego_pose))
    return bev_from_global @ global_from_sensor_ego @ ego_from_sensor


def global_from_bev(lidar_ego_pose: Mapping[str, Any]) -> Tensor:
    """global_from_bev (4, 4) float64: the ego pose of the sample's LIDAR_TOP key frame."""
    return transform_from_record(lidar_ego_pose)
