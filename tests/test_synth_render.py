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
