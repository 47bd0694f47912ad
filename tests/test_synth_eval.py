"""The official DetectionEval scores the synthetic ground truth as predictions at mAP 1 / NDS 1."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("nuscenes")
from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402
from nuscenes.eval.detection.utils import category_to_detection_name  # noqa: E402
from nuscenes.nuscenes import NuScenes  # noqa: E402


def _results(nusc: NuScenes, scenes: list[str], rng: np.random.Generator | None) -> dict:
    """GT boxes with lidar points as predictions of every sample of ``scenes`` (noisy with an rng)."""
    scene_tokens = {s["token"] for s in nusc.scene if s["name"] in scenes}
    results = {}
    order = np.random.default_rng(123)  # distinct scores: the devkit then reads every true positive's errors
    for sample in nusc.sample:
        if sample["scene_token"] not in scene_tokens:
            continue
        boxes = []
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            name = category_to_detection_name(ann["category_name"])
            if ann["num_lidar_pts"] == 0 or name is None:
                continue
            translation = np.array(ann["translation"])
            velocity = nusc.box_velocity(token)[:2]
            if rng is not None:
                translation[:2] += rng.normal(0.0, 0.6, 2)
                velocity = velocity + rng.normal(0.0, 1.0, 2)
            attrs = [nusc.get("attribute", t)["name"] for t in ann["attribute_tokens"]]
            boxes.append({
                "sample_token": sample["token"], "translation": translation.tolist(), "size": ann["size"],
                "rotation": ann["rotation"], "velocity": np.nan_to_num(velocity).tolist(), "detection_name": name,
                "detection_score": float(order.uniform(0.5, 1.0)) if rng is None else float(rng.uniform(0.1, 1.0)),
                "attribute_name": attrs[0] if attrs else "",
            })
        results[sample["token"]] = boxes
    return {"meta": {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False},
            "results": results}


def _evaluate(nusc, split, results, tmp_path):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(results))
    evaluator = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(path), eval_set=split,
                              output_dir=str(tmp_path), verbose=False)
    metrics, _ = evaluator.evaluate()
    return metrics


def test_ground_truth_scores_perfect_and_noise_scores_lower(tiny_world, tmp_path):
    nusc = NuScenes(tiny_world.version, str(tiny_world.dataroot), verbose=False)
    for split, scenes in tiny_world.splits.items():
        perfect = _evaluate(nusc, split, _results(nusc, scenes, None), tmp_path)
        assert perfect.mean_ap == pytest.approx(1.0, abs=1e-6), split
        assert perfect.nd_score == pytest.approx(1.0, abs=1e-6), split
        assert all(ap == pytest.approx(1.0) for ap in perfect.mean_dist_aps.values())
    noisy = _evaluate(nusc, split, _results(nusc, scenes, np.random.default_rng(0)), tmp_path)
    assert noisy.nd_score < 0.9 and noisy.mean_ap < 0.95
