"""The spatially indexed map queries give the devkit's own masks, on many poses of two maps."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes.map_expansion.map_api import NuScenesMap

from ego3rt.data.maps import map_targets
from ego3rt.data.tables import open_map
from ego3rt.geometry.grid import BevGrid
from tests.test_data_world import LOCATION, lidar_pose, make_world


def _poses(centre: tuple[float, float], spread: float, count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        yaw = rng.uniform(-math.pi, math.pi)
        pose = np.eye(4)
        pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        pose[:2, 3] = np.asarray(centre) + rng.uniform(-spread, spread, 2)
        poses.append(pose)
    return poses


def _same_masks(root: Path, location: str, poses: list[np.ndarray], grid: BevGrid) -> None:
    fast = open_map(root, location, "log")
    devkit = NuScenesMap(dataroot=str(root), map_name=location)  # unpatched: every record intersected
    for pose in poses:
        np.testing.assert_array_equal(map_targets(fast, pose, grid), map_targets(devkit, pose, grid))


def test_the_handmade_map_including_a_divider_clipped_in_two(tmp_path: Path) -> None:
    root = make_world(tmp_path)
    centre = lidar_pose(0, 0)[:2, 3].tolist()
    poses = [lidar_pose(0, 0).numpy(), *_poses(centre, 20.0, 12, seed=0)]
    _same_masks(root, LOCATION, poses, BevGrid.square(16.0, 0.4))


def test_the_synthetic_town_on_random_poses(tiny_world) -> None:
    nodes = __import__("json").loads((Path(tiny_world.dataroot) / "maps" / "expansion" / "boston-seaport.json").read_text())["node"]
    xy = np.array([[n["x"], n["y"]] for n in nodes])
    centre, spread = tuple(xy.mean(0)), float((xy.max(0) - xy.min(0)).max() / 2)
    _same_masks(Path(tiny_world.dataroot), "boston-seaport", _poses(centre, spread, 16, seed=1), BevGrid.square(51.0, 0.75))
