"""The synthetic world as the official nuScenes devkit reads it (the devkit is the referee)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ego3rt.classes import DETECTION_CLASSES
from ego3rt.synth.config import load_synth_config

nuscenes = pytest.importorskip("nuscenes")
from nuscenes.eval.detection.utils import category_to_detection_name  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")


@pytest.fixture(scope="module")
def nusc(tiny_world) -> NuScenes:
    return NuScenes(tiny_world.version, str(tiny_world.dataroot), verbose=False)


def test_every_sample_has_all_sensors_and_files(tiny_world, nusc):
    cfg = load_synth_config("tiny")
    assert len(nusc.scene) == cfg.scenes and len(nusc.sample) == cfg.scenes * cfg.samples_per_scene
    for sample in nusc.sample:
        assert set(sample["data"]) == set(CAMERAS) | {"LIDAR_TOP"}
        for channel, token in sample["data"].items():
            sd = nusc.get("sample_data", token)
            path = Path(tiny_world.dataroot) / sd["filename"]
            if channel == "LIDAR_TOP":
                points = np.fromfile(path, dtype=np.float32).reshape(-1, 5)
                assert len(points) > 10_000 and np.isfinite(points).all()
                assert set(np.unique(points[:, 4]).astype(int)) <= set(range(32))
            else:
                with Image.open(path) as image:
                    assert image.size == (sd["width"], sd["height"]) == cfg.image_size
                k = np.array(nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])["camera_intrinsic"])
                assert 0 < k[0, 2] < sd["width"] and 0 < k[1, 2] < sd["height"]


def test_chains_and_instances_are_consistent(nusc):
    for scene in nusc.scene:
        tokens, token = [], scene["first_sample_token"]
        while token:
            tokens.append(token)
            token = nusc.get("sample", token)["next"]
        assert len(tokens) == scene["nbr_samples"] and tokens[-1] == scene["last_sample_token"]
    for inst in nusc.instance:
        chain, token = [], inst["first_annotation_token"]
        while token:
            chain.append(nusc.get("sample_annotation", token))
            token = chain[-1]["next"]
        assert len(chain) == inst["nbr_annotations"] and chain[-1]["token"] == inst["last_annotation_token"]
        assert all(a["instance_token"] == inst["token"] for a in chain)


def test_all_ten_classes_with_lidar_points_in_every_split(tiny_world, nusc):
    scene_of = {s["token"]: s["name"] for s in nusc.scene}
    for split, scenes in tiny_world.splits.items():
        seen = Counter()
        for ann in nusc.sample_annotation:
            if scene_of[nusc.get("sample", ann["sample_token"])["scene_token"]] in scenes and ann["num_lidar_pts"] > 0:
                seen[category_to_detection_name(ann["category_name"])] += 1
        assert set(seen) == set(DETECTION_CLASSES), f"{split}: missing {set(DETECTION_CLASSES) - set(seen)}"
