"""What the scenes contain: every class near the ego with lidar points, attributes that agree with motion."""

from __future__ import annotations

import numpy as np
import pytest

from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES
from ego3rt.synth import SynthWorld, load_synth_config
from ego3rt.synth.lidar import scan
from ego3rt.synth.world import calibration_matrix

# nuScenes detection_cvpr_2019 class ranges (m)
CLASS_RANGE = {"car": 50, "truck": 50, "bus": 50, "trailer": 50, "construction_vehicle": 50, "pedestrian": 40,
               "motorcycle": 40, "bicycle": 40, "traffic_cone": 30, "barrier": 30}


@pytest.mark.parametrize("seed", [3, 7])
def test_every_scene_has_all_classes_with_points_in_range(seed):
    world = SynthWorld(load_synth_config("tiny", [f"seed={seed}"]))
    for scene in range(world.cfg.scenes):
        agents = world.scene(scene).agents
        names = agents.class_names()
        found = set()
        for k in range(world.cfg.samples_per_scene):
            pose = world.ego_pose(scene, world.sensor_time(k, 0)) @ calibration_matrix(world.rig.lidar)
            _, points = scan(world.solids(scene, k), pose, 32, 720, 70.0, np.random.default_rng(0))
            dist = np.linalg.norm(agents.xy_at(k * 0.5) - world.ego_pose(scene, k * 0.5)[:2, 3], axis=-1)
            found |= {n for n, p, d in zip(names, points, dist) if p > 0 and d < CLASS_RANGE[n]}
        assert found == set(DETECTION_CLASSES), f"seed {seed} scene {scene}: missing {set(DETECTION_CLASSES) - found}"


def test_attributes_agree_with_motion(tiny_world):
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(tiny_world.version, str(tiny_world.dataroot), verbose=False)
    seen = set()
    for ann in nusc.sample_annotation:
        speed = float(np.linalg.norm(np.nan_to_num(nusc.box_velocity(ann["token"])[:2])))
        names = [nusc.get("attribute", t)["name"] for t in ann["attribute_tokens"]]
        category = ann["category_name"]
        if category.startswith(("movable_object",)):
            assert names == []
            continue
        assert len(names) == 1 and names[0] in ATTRIBUTES
        attr = names[0]
        seen.add(attr)
        if attr in ("vehicle.moving", "pedestrian.moving"):
            assert speed > 0.5, (category, attr, speed)
        elif attr in ("vehicle.parked", "vehicle.stopped", "pedestrian.standing", "pedestrian.sitting_lying_down", "cycle.without_rider"):
            assert speed < 0.1, (category, attr, speed)
        assert attr.split(".")[0] == {"vehicle.motorcycle": "cycle", "vehicle.bicycle": "cycle"}.get(
            category, "pedestrian" if category.startswith("human") else "vehicle")
    assert {"vehicle.moving", "vehicle.parked", "pedestrian.moving", "pedestrian.standing",
            "cycle.with_rider", "cycle.without_rider"} <= seen


def test_moving_agents_head_where_they_go_and_some_turn():
    world = SynthWorld(load_synth_config("demo", ["scenes=4", "val_scenes=1"]))
    turns = 0
    for scene in range(world.cfg.scenes):
        agents = world.scene(scene).agents
        t = np.arange(0.0, 4.5, 0.05)
        pose = agents.pose_at(t)  # t m 3
        step = np.diff(pose[..., :2], axis=0)  # t-1 m 2
        speed = np.linalg.norm(step, axis=-1) / 0.05
        moving = speed > 0.5
        motion_yaw = np.arctan2(step[..., 1], step[..., 0])
        mid_yaw = (pose[1:, :, 2] + pose[:-1, :, 2]) / 2
        error = np.abs(np.angle(np.exp(1j * (motion_yaw - mid_yaw))))
        assert error[moving].max() < np.radians(3.0)
        assert (speed < 15.0).all()  # no jumps
        turns += int((np.abs(pose[-1, :, 2] - pose[0, :, 2]) > np.radians(20)).sum())
    assert turns >= 3


ORIENTED = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle")


HEADING_WORLD = ["scenes=8", "val_scenes=1", "samples_per_scene=2", "image_size=[64, 36]"]  # tiny's town, more scenes


@pytest.fixture(scope="module")
def heading_world(tmp_path_factory):
    """Eight scenes of the tiny preset's town at thumbnail size: the rarer oriented classes (one
    construction vehicle per scene) need more than the tiny world's two scenes to be counted."""
    from ego3rt.synth import generate

    return generate(tmp_path_factory.mktemp("headings") / "w", load_synth_config("tiny", HEADING_WORLD))


def test_headings_are_not_symmetric_under_a_half_turn(heading_world):
    """From the annotation tables: per class with an orientation, agents along a road face the way
    right-hand traffic goes on their side of it (Town.traffic_heading) far more often than the
    opposite way (carparks, intersections and crossings have no side and are left out). A world drawing yaw or
    yaw + pi at random (the old parked cycles, construction vehicles, walkers) gives both equally often."""
    from nuscenes.eval.detection.utils import category_to_detection_name
    from nuscenes.nuscenes import NuScenes
    from pyquaternion import Quaternion

    nusc = NuScenes(heading_world.version, str(heading_world.dataroot), verbose=False)
    town = SynthWorld(load_synth_config("tiny", HEADING_WORLD)).town
    counts = {name: [0, 0] for name in ORIENTED}  # with the traffic, against it
    first = {}
    for ann in nusc.sample_annotation:  # one heading per instance: its first annotation
        first.setdefault(ann["instance_token"], ann)
    for ann in first.values():
        name = category_to_detection_name(ann["category_name"])
        if name not in counts:
            continue
        x, y = ann["translation"][:2]
        if any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in town.carparks + town.intersections + tuple(r for r, _ in town.crossings)):
            continue
        yaw = Quaternion(ann["rotation"]).yaw_pitch_roll[0]
        agreement = np.cos(yaw - town.traffic_heading(np.array(ann["translation"][:2])))
        if abs(agreement) > 0.7:
            counts[name][int(agreement < 0)] += 1
    for name, (along, against) in counts.items():
        assert along >= 2, (name, counts)
        assert along >= 2 * against, (name, counts)


def test_cars_come_in_the_colours_of_a_fleet():
    """Cars are told by their shape, not by a class colour: over a world light (white, silver) and
    dark (black) cars are both common, and there are blue and red ones; every other class keeps its colour."""
    from ego3rt.synth.agents import BASE_COLOUR

    world = SynthWorld(load_synth_config("tiny", ["seed=5", "scenes=8"]))
    cars, others = [], []
    for scene in range(world.cfg.scenes):
        agents = world.scene(scene).agents
        for name, colour in zip(agents.class_names(), agents.colour):
            if name == "car":
                cars.append(colour)
            else:
                others.append(np.linalg.norm(colour - np.array(BASE_COLOUR[name])) < 0.5)
    cars = np.array(cars)
    luminance = cars @ np.array([0.2126, 0.7152, 0.0722])
    assert len(cars) >= 30
    assert (luminance > 0.5).mean() >= 0.2 and (luminance < 0.12).mean() >= 0.08, np.sort(luminance)
    assert (cars[:, 2] > cars[:, 0] + 0.15).any() and (cars[:, 0] > cars[:, 1] + 0.3).any()  # blue and red ones
    assert all(others)
