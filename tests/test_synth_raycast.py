"""The ray caster against a slow per-ray reference, and its culling windows against no culling."""

from __future__ import annotations

import numpy as np
import pytest

from ego3rt.synth import SynthWorld, load_synth_config
from ego3rt.synth.lidar import lidar_directions, lidar_windows
from ego3rt.synth.raycast import GROUND, NOTHING, Boxes, cast
from ego3rt.synth.render import camera_rays, camera_windows
from ego3rt.synth.world import calibration_matrix


def _reference(origin: np.ndarray, d: np.ndarray, boxes: np.ndarray) -> tuple[float, int]:
    """Nearest hit of one ray: each face plane of each box, hit point inside that face; then the ground."""
    best, index = (-origin[2] / d[2], GROUND) if d[2] < -1e-9 else (np.inf, NOTHING)
    for k, (x, y, z, l, w, h, yaw) in enumerate(boxes):
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        o, v, half = rot.T @ (origin - [x, y, z]), rot.T @ d, np.array([l, w, h]) / 2
        for axis in range(3):
            for sign in (-1, 1):
                if abs(v[axis]) < 1e-12:
                    continue
                t = (sign * half[axis] - o[axis]) / v[axis]
                p = o + t * v
                others = [a for a in range(3) if a != axis]
                if 1e-6 < t < best and all(abs(p[a]) <= half[a] + 1e-9 for a in others):
                    best, index = t, k
    return best, index


def test_cast_matches_the_per_ray_reference():
    rng = np.random.default_rng(0)
    boxes = np.concatenate([rng.uniform(-6, 6, (10, 2)), rng.uniform(0.5, 2, (10, 1)), rng.uniform(0.5, 4, (10, 3)),
                            rng.uniform(-np.pi, np.pi, (10, 1))], -1)
    boxes[:, 2] = np.maximum(boxes[:, 2], boxes[:, 5] / 2)  # standing on the ground
    origin = np.array([0.3, -0.2, 1.7])
    dirs = rng.normal(size=(12, 20, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    full = (slice(None), slice(None))
    hits = cast(origin, dirs, Boxes.from_boxes(boxes), [full] * len(boxes))
    checked_boxes = 0
    for r in range(12):
        for c in range(20):
            t, k = _reference(origin, dirs[r, c], boxes)
            assert hits.index[r, c] == k
            if np.isfinite(t):
                assert hits.t[r, c] == pytest.approx(t, rel=1e-4, abs=1e-4)
            checked_boxes += k >= 0
    assert checked_boxes > 20  # the rays do hit boxes, not only the ground


@pytest.fixture(scope="module")
def world() -> SynthWorld:
    return SynthWorld(load_synth_config("tiny", ["image_size=[96, 54]"]))


def test_camera_windows_lose_no_pixel(world):
    solids = world.solids(0, 1)
    for cal in world.rig.cameras:
        global_from_cam = world.ego_pose(0, world.sensor_time(1, cal.timestamp_offset_us)) @ calibration_matrix(cal)
        k = np.array(cal.intrinsic)
        origin, dirs = camera_rays(k, global_from_cam, world.cfg.image_size)
        windows = camera_windows(solids.boxes, k, np.linalg.inv(global_from_cam), world.cfg.image_size)
        culled = cast(origin, dirs, solids.boxes, windows)
        everything = cast(origin, dirs, solids.boxes, [(slice(None), slice(None))] * len(solids.boxes))
        assert (culled.index == everything.index).all(), cal.channel
        np.testing.assert_array_equal(culled.coverage[: solids.num_agents], everything.coverage[: solids.num_agents])


def test_lidar_windows_lose_no_point(world):
    solids = world.solids(0, 1)
    global_from_lidar = world.ego_pose(0, world.sensor_time(1, 0)) @ calibration_matrix(world.rig.lidar)
    dirs = lidar_directions(32, 360) @ global_from_lidar[:3, :3].T
    origin = global_from_lidar[:3, 3]
    culled = cast(origin, dirs, solids.boxes, lidar_windows(solids.boxes, global_from_lidar, 360, 70.0), max_t=70.0)
    everything = cast(origin, dirs, solids.boxes, [(slice(None), slice(None))] * len(solids.boxes), max_t=70.0)
    assert (culled.index == everything.index).all()
    assert (culled.index >= 0).sum() > 500


def test_shadow_falls_away_from_the_sun():
    from ego3rt.synth.shadows import in_agent_shadows, shadow_polygons

    sun = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)  # 45 deg up, towards +x
    box = Boxes.from_boxes(np.array([[0.0, 0.0, 1.0, 2.0, 1.0, 2.0, 0.0]]))  # 2 m tall, x in [-1, 1]
    (poly,) = shadow_polygons(box, sun)
    assert poly[:, 0].min() == pytest.approx(-3.0) and poly[:, 0].max() == pytest.approx(1.0)
    points = np.array([[-2.9, 0.0], [-3.1, 0.0], [1.2, 0.0], [-2.0, 0.45], [-2.0, 0.55]])
    assert in_agent_shadows(points, [poly]).tolist() == [True, False, False, True, False]
