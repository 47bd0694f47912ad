"""Rendering agrees with the geometry and the map, as the devkit sees them."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from pyquaternion import Quaternion

pytest.importorskip("nuscenes")
from nuscenes.map_expansion.map_api import NuScenesMap  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.utils.geometry_utils import BoxVisibility, view_points  # noqa: E402

from ego3rt.synth import SynthWorld, load_synth_config, render_sample_camera  # noqa: E402
from ego3rt.synth.ground import DRIVABLE_LABELS  # noqa: E402

LAYERS = ["drivable_area", "ped_crossing", "walkway", "carpark_area", "road_divider", "lane_divider"]


@pytest.fixture(scope="module")
def nusc(tiny_world) -> NuScenes:
    return NuScenes(tiny_world.version, str(tiny_world.dataroot), verbose=False)


@pytest.fixture(scope="module")
def world() -> SynthWorld:
    return SynthWorld(load_synth_config("tiny"))


def test_devkit_projection_of_visible_boxes_lands_on_their_instance(nusc, world):
    checked = hit = 0
    scene_index = {s["token"]: i for i, s in enumerate(nusc.scene)}
    for sample in nusc.sample[::2]:
        scene = scene_index[sample["scene_token"]]
        k = int(round((sample["timestamp"] - world.lidar_timestamp(scene, 0)) / 5e5))
        for channel in ("CAM_FRONT", "CAM_BACK_LEFT", "CAM_FRONT_RIGHT"):
            rgb, ids, tokens = render_sample_camera(world, scene, k, channel)
            with Image.open(f"{nusc.dataroot}/{nusc.get('sample_data', sample['data'][channel])['filename']}") as image:
                on_disk = np.asarray(image)
            assert np.abs(on_disk.astype(int) - rgb).mean() < 8  # the same picture (up to JPEG)
            index = {t: i for i, t in enumerate(tokens)}
            _, boxes, intrinsic = nusc.get_sample_data(sample["data"][channel], box_vis_level=BoxVisibility.ANY)
            for box in boxes:
                ann = nusc.get("sample_annotation", box.token)
                if ann["visibility_token"] not in ("3", "4") or box.center[2] < 1.0:
                    continue
                u, v = view_points(box.center[:, None], intrinsic, normalize=True)[:2, 0]
                if not (0 <= u < ids.shape[1] and 0 <= v < ids.shape[0]):
                    continue
                me = index[box.token]
                if (ids == me).sum() < 0.5 * 50:  # mostly visible in another camera
                    continue
                checked += 1
                hit += ids[int(v), int(u)] == me
    print(f"centre on own instance: {hit}/{checked}")
    assert checked >= 20
    assert hit / checked >= 0.95, f"{hit}/{checked}"


def test_map_masks_around_the_ego_are_non_empty_and_match_the_ground(nusc, world, tiny_world):
    location = nusc.log[0]["location"]
    nusc_map = NuScenesMap(str(tiny_world.dataroot), location)
    for scene in nusc.scene:
        sample = nusc.get("sample", scene["first_sample_token"])
        pose = nusc.get("ego_pose", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["ego_pose_token"])
        x, y = pose["translation"][:2]
        yaw = Quaternion(pose["rotation"]).yaw_pitch_roll[0]
        masks = nusc_map.get_map_mask((x, y, 200.0, 200.0), np.degrees(yaw), LAYERS, canvas_size=(400, 400))
        assert masks.shape == (len(LAYERS), 400, 400)
        for name, mask in zip(LAYERS, masks):
            assert mask.any(), f"{scene['name']}: {name} is empty"
        # The drivable mask (ego frame: columns forward, rows left) equals the rendered ground's layer.
        iy, ix = np.mgrid[0:400, 0:400]
        fwd, left = (ix + 0.5) * 0.5 - 100.0, (iy + 0.5) * 0.5 - 100.0
        gx = x + fwd * np.cos(yaw) - left * np.sin(yaw)
        gy = y + fwd * np.sin(yaw) + left * np.cos(yaw)
        ground = np.isin(world.ground.lookup(np.stack([gx, gy], -1)), DRIVABLE_LABELS)
        assert (ground == (masks[0] > 0)).mean() > 0.98


def test_lidar_points_counts_are_honest(nusc, tiny_world):
    """Points inside each box (devkit's points_in_box, 5 cm slack) match num_lidar_pts."""
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import points_in_box

    sample = nusc.sample[1]
    lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    cloud = LidarPointCloud.from_file(f"{nusc.dataroot}/{lidar['filename']}")
    _, boxes, _ = nusc.get_sample_data(lidar["token"])
    agree = total = 0
    for box in boxes:
        n = nusc.get("sample_annotation", box.token)["num_lidar_pts"]
        box.wlh = box.wlh + 0.1
        inside = int(points_in_box(box, cloud.points[:3]).sum())
        if n > 0 or inside > 0:
            total += 1
            agree += abs(inside - n) <= max(2, 0.1 * n)
    print(f"num_lidar_pts agrees with points_in_box: {agree}/{total}")
    assert total >= 10 and agree / total >= 0.9


def test_map_table_semantic_prior(nusc):
    """The map table's PNG is on at every ego pose and leaves room for the devkit's ego-centric crops."""
    mask = nusc.map[0]["mask"]
    for sd in nusc.sample_data:
        x, y = nusc.get("ego_pose", sd["ego_pose_token"])["translation"][:2]
        assert mask.is_on_mask(x, y)[0]
        px, py = mask.to_pixel_coords(x, y)
        rows, cols = mask.mask().shape
        margin = 60.0 / mask.resolution  # render_ego_centric_map crops 40 m * sqrt(2) around the ego
        assert margin < px[0] < cols - margin and margin < py[0] < rows - margin


ORIENTED_STYLES = {"car": "CAR", "truck": "TRUCK", "bus": "BUS", "trailer": "TRAILER", "construction_vehicle": "CONSTRUCTION",
                   "pedestrian": "PEDESTRIAN", "motorcycle": "RIDER", "bicycle": "CYCLE"}


def _render_alone(world: SynthWorld, name: str, yaw_from_camera: float, distance: float):
    """One agent of class ``name`` (mean size, base colour) ``distance`` m ahead of CAM_FRONT, turned
    by ``yaw_from_camera`` from the ego's heading (pi: its front faces the camera); returns its pixels (P, 3) in [0, 1]."""
    from dataclasses import replace

    from ego3rt.synth import paint
    from ego3rt.synth.agents import BASE_COLOUR, MEAN_LWH
    from ego3rt.synth.raycast import Boxes
    from ego3rt.synth.render import render_camera
    from ego3rt.synth.world import calibration_matrix

    cal = world.rig.cameras[0]
    ego = world.ego_pose(0, 0.0)
    l, w, h = MEAN_LWH[name]
    x, y = (ego @ np.array([distance, 0.0, 0.0, 1.0]))[:2]
    yaw = np.arctan2(ego[1, 0], ego[0, 0]) + yaw_from_camera
    solids = replace(world.solids(0, 0), boxes=Boxes.from_boxes(np.array([[x, y, h / 2, l, w, h, yaw]])),
                     colour=np.array([BASE_COLOUR[name]], np.float32), style=np.array([getattr(paint, ORIENTED_STYLES[name])]),
                     state=np.array([paint.DRIVING]), num_agents=1, agent_shadows=(),
                     sun=np.array([0.0, 0.0, 1.0]))  # overhead: front and back faces get the same light
    rgb, ids, _ = render_camera(solids, np.array(cal.intrinsic), ego @ calibration_matrix(cal), world.cfg.image_size,
                                np.random.default_rng(0))
    return rgb[ids == 0].astype(np.float64) / 255


@pytest.mark.parametrize("name", list(ORIENTED_STYLES))
def test_front_and_back_of_every_oriented_class_look_different(world, name):
    """The same agent seen from its front and from its back: the mean colour of its pixels differs,
    so its heading can be told from one image (barriers and cones may stay symmetric)."""
    distance = 6.0 if name in ("pedestrian", "motorcycle", "bicycle") else 20.0 if name in ("bus", "trailer") else 12.0
    front = _render_alone(world, name, np.pi, distance)
    back = _render_alone(world, name, 0.0, distance)
    assert len(front) > 100 and len(back) > 100
    assert np.abs(front.mean(0) - back.mean(0)).max() > 0.025, (name, front.mean(0), back.mean(0))
    if name in ("car", "truck", "bus", "construction_vehicle", "motorcycle"):  # headlights ahead, red lamps behind
        white = lambda px: (px.min(1) > 0.8).sum()  # noqa: E731
        red = lambda px: ((px[:, 0] > 0.6) & (px[:, 1] < 0.2) & (px[:, 2] < 0.2) & (px[:, 0] > 3 * px[:, 1])).sum()  # noqa: E731
        assert white(front) > white(back) and red(back) > red(front), (name, white(front), white(back), red(front), red(back))
