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


def test_some_objects_in_the_overlap_of_two_cameras(nusc):
    from nuscenes.utils.geometry_utils import BoxVisibility

    sample = nusc.sample[0]
    seen = Counter()
    for channel in CAMERAS:
        _, boxes, _ = nusc.get_sample_data(sample["data"][channel], box_vis_level=BoxVisibility.ANY)
        seen.update(b.token for b in boxes)
    # ANY counts each camera that shows part of a box: some boxes are in two cameras at once.
    assert any(n >= 2 and nusc.get("sample_annotation", t)["num_lidar_pts"] > 0 for t, n in seen.items())


def test_any_rig_and_mini_scene_names(tmp_path, rig_file):
    import json

    from nuscenes.eval.common.loaders import load_gt
    from nuscenes.eval.detection.data_classes import DetectionBox

    from ego3rt.synth import generate

    data = json.loads(rig_file.read_text())
    data["cameras"] = {k: v for k, v in data["cameras"].items() if k in ("CAM_FRONT", "CAM_BACK")}
    rig = tmp_path / "rig2.json"
    rig.write_text(json.dumps(data))
    cfg = load_synth_config("tiny", [f"rig={rig}", "scene_names=mini", "version=v1.0-mini", "samples_per_scene=2",
                                     "image_size=[64, 36]", "blocks=[2, 2]"])
    world = generate(tmp_path / "w", cfg)
    nusc = NuScenes("v1.0-mini", str(world.dataroot), verbose=False)
    assert [s["name"] for s in nusc.scene] == ["scene-0061", "scene-0103"]
    assert all(set(s["data"]) == {"CAM_FRONT", "CAM_BACK", "LIDAR_TOP"} for s in nusc.sample)
    gt = load_gt(nusc, "mini_val", DetectionBox)  # the devkit's built-in split finds our val scene
    assert len(gt.sample_tokens) == 2 and sum(len(gt[t]) for t in gt.sample_tokens) > 10
