"""Detection evaluation with the devkit as referee, on the tiny synthetic world.

Perfect predictions (the ground truth itself, through our box vector and results writer) must
score mAP 1 / NDS 1; noisy ones less; the overlap breakdown's camera counts must agree with the
devkit's own camera-frame boxes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ego3rt.classes import ATTRIBUTE_INDEX, CLASS_INDEX
from ego3rt.errors import UserError
from ego3rt.eval.detection import evaluate_detection
from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
from ego3rt.eval.overlap import SampleCameras, cameras_seeing
from ego3rt.eval.ranges import across_line_of_sight
from ego3rt.eval.report import format_metrics
from ego3rt.eval.results import ResultsWriter
from ego3rt.geometry.boxes import boxes_from_nuscenes
from ego3rt.geometry.nuscenes_poses import global_from_bev
from ego3rt.geometry.transforms import rigid_inverse


def _world(tiny_world) -> tuple[str, str, str]:
    from ego3rt.synth.config import load_synth_config

    return str(tiny_world.dataroot), tiny_world.version, load_synth_config("tiny").val_split


@pytest.fixture(scope="module")
def nusc(tiny_world):
    dataroot, version, _ = _world(tiny_world)
    return open_nuscenes(dataroot, version)


ALL = "synth_all"  # the split of every scene (conftest's all_root)


def _ground_truth(nusc, token: str) -> dict[str, torch.Tensor]:
    """The sample's annotations as ego3rt predictions (BEV frame), with distinct scores in (0.5, 1]
    (with equal scores the devkit's interpolation reads the errors of one true positive per class).

    Annotations without lidar or radar points are left out: the devkit drops them from the
    ground truth, so a prediction on one would be a false positive.
    """
    from nuscenes.eval.detection.utils import category_to_detection_name

    sample = nusc.get("sample", token)
    lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    g_from_b = global_from_bev(nusc.get("ego_pose", lidar["ego_pose_token"]))
    rows = []
    for ann_token in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_token)
        name = category_to_detection_name(ann["category_name"])
        if name is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
            continue
        attrs = [nusc.get("attribute", a)["name"] for a in ann["attribute_tokens"]]
        rows.append((ann, CLASS_INDEX[name], ATTRIBUTE_INDEX[attrs[0]] if attrs else -1))
    f64 = lambda key: torch.tensor([r[0][key] for r in rows], dtype=torch.float64).reshape(len(rows), -1)  # noqa: E731
    velocity = torch.tensor(np.array([nusc.box_velocity(r[0]["token"])[:2] for r in rows]), dtype=torch.float64).reshape(-1, 2)
    boxes = boxes_from_nuscenes(f64("translation"), f64("size"), f64("rotation"), velocity, rigid_inverse(g_from_b))
    return {
        "boxes": boxes,
        "scores": 1.0 - 0.5 * torch.rand(len(rows), generator=torch.Generator().manual_seed(len(rows)), dtype=torch.float64),
        "labels": torch.tensor([r[1] for r in rows], dtype=torch.long),
        "attributes": torch.tensor([r[2] for r in rows], dtype=torch.long),
        "global_from_bev": g_from_b,
    }


def _write(nusc, split: str, path: Path, edit=None) -> Path:
    writer = ResultsWriter()
    for token in split_sample_tokens(nusc, split):
        pred = _ground_truth(nusc, token)
        if edit is not None:
            pred = edit(pred)
        writer.add(token, pred["boxes"], pred["scores"], pred["labels"], pred["attributes"], pred["global_from_bev"])
    return writer.write(path)


def test_perfect_predictions_score_one(tiny_world, all_root, tmp_path) -> None:
    version = tiny_world.version
    nusc = open_nuscenes(all_root, version)
    results = _write(nusc, ALL, tmp_path / "results.json")
    metrics = evaluate_detection(all_root, version, ALL, results, tmp_path / "eval", nusc=nusc)
    assert metrics["mAP"] == pytest.approx(1.0, abs=1e-9)
    assert metrics["NDS"] == pytest.approx(1.0, abs=1e-6)
    for key in ("mATE", "mASE", "mAOE", "mAVE", "mAAE"):
        assert metrics[key] == pytest.approx(0.0, abs=1e-6)
    assert all(row["AP"] == pytest.approx(1.0) for row in metrics["per_class"].values())
    assert json.loads((tmp_path / "eval" / "metrics_summary.json").read_text())["mean_ap"] == pytest.approx(1.0)
    regions = metrics["regions"]
    assert regions["non_overlap"]["num_gt"] + regions["overlap"]["num_gt"] <= metrics["num_gt"]
    assert regions["non_overlap"]["num_gt"] > 0 and regions["overlap"]["num_gt"] > 0
    for part in regions.values():
        assert part["num_pred"] == part["num_gt"]  # perfect boxes land in their ground truth's region
        for name, row in part["per_class"].items():  # the devkit: a class without ground truth scores 0
            present = name in part["classes_with_gt"]
            assert row["AP"] == pytest.approx(1.0 if present else 0.0)
            assert row["ATE"] == pytest.approx(0.0 if present else 1.0, abs=1e-6)
    bands = metrics["ranges"]["bands"]
    assert sum(band["num_gt"] for band in bands.values()) == metrics["num_gt"]  # the devkit keeps boxes within 50 m
    assert all(band["num_pred"] == band["num_gt"] for band in bands.values())
    for band in bands.values():
        assert band["mAP"] == pytest.approx(1.0) and all(ap in (None, pytest.approx(1.0)) for ap in band["AP"].values())
    assert any(ap is None for band in bands.values() for ap in band["AP"].values())  # cones and barriers stop at 30 m
    for sight in metrics["ranges"]["line_of_sight"].values():
        assert sight == {"AP_2m": pytest.approx(1.0), "AP_2m_across": pytest.approx(1.0)}
    assert "at 2 m across the line of sight" in format_metrics({"detection": metrics})


def test_boxes_at_the_wrong_range_in_the_right_direction_match_only_across(tiny_world, all_root, tmp_path) -> None:
    nusc = open_nuscenes(all_root, tiny_world.version)

    from nuscenes.eval.common.config import config_factory

    class_range = config_factory("detection_cvpr_2019").class_range
    limit = torch.tensor([class_range[name] for name in sorted(CLASS_INDEX, key=CLASS_INDEX.get)], dtype=torch.float64)

    def pull_in(pred):  # every centre 3 m nearer along its own ray from the ego (the BEV origin), not past it
        boxes = pred["boxes"].clone()  # (further out, the devkit's class ranges would drop boxes)
        r = boxes[:, :2].norm(dim=1, keepdim=True)
        boxes[:, :2] *= (1.0 - 3.0 / r).clamp(min=0.25)
        keep = r[:, 0] < limit[pred["labels"]]  # objects the devkit drops as too far must not come into range
        return {**{k: v[keep] for k, v in pred.items() if k != "global_from_bev"}, "boxes": boxes[keep],
                "global_from_bev": pred["global_from_bev"]}

    results = _write(nusc, ALL, tmp_path / "results.json", pull_in)
    metrics = evaluate_detection(all_root, tiny_world.version, ALL, results, tmp_path / "eval", nusc=nusc)
    sight = metrics["ranges"]["line_of_sight"]
    assert all(row["AP_2m_across"] == pytest.approx(1.0) for row in sight.values())
    assert sum(row["AP_2m"] for row in sight.values()) / len(sight) < 0.2  # 3 m off: only a neighbour can match


def test_distance_across_the_line_of_sight() -> None:
    class Box:
        def __init__(self, x, y):
            self.ego_translation = (x, y, 0.0)

    gt = Box(10.0, 0.0)
    assert across_line_of_sight(gt, Box(40.0, 1.0)) == pytest.approx(1.0)  # any range along the ray
    assert across_line_of_sight(gt, Box(5.0, -2.0)) == pytest.approx(2.0)
    assert across_line_of_sight(gt, Box(-10.0, 0.0)) == float("inf")  # behind the ego
    assert across_line_of_sight(Box(3.0, 4.0), Box(0.0, 5.0)) == pytest.approx(3.0)  # |(3,4) x (0,5)| / 5


def test_noisy_predictions_score_lower(tiny_world, all_root, tmp_path) -> None:
    nusc = open_nuscenes(all_root, tiny_world.version)

    def shift(pred):
        pred = dict(pred)
        boxes = pred["boxes"].clone()
        boxes[:, 0] += 0.7  # 0.7 m forward: misses the 0.5 m threshold, matches at 1, 2 and 4 m
        pred["boxes"] = boxes
        return pred

    results = _write(nusc, ALL, tmp_path / "results.json", shift)
    metrics = evaluate_detection(all_root, tiny_world.version, ALL, results, tmp_path / "eval", nusc=nusc, breakdown=False)
    for row in metrics["per_class"].values():  # about 3 of 4 thresholds (a neighbour may match at 0.5 m)
        assert 0.6 < row["AP"] < 0.76
    assert 0.6 < metrics["mATE"] < 0.8  # 0.7 m, or a closer neighbour
    assert metrics["NDS"] < 0.9 and "regions" not in metrics


def test_results_without_boxes_score_zero(tiny_world, nusc, tmp_path) -> None:
    dataroot, version, split = _world(tiny_world)
    results = _write(nusc, split, tmp_path / "results.json", lambda p: {**p, **{k: p[k][:0] for k in ("boxes", "scores", "labels", "attributes")}})
    metrics = evaluate_detection(dataroot, version, split, results, tmp_path / "eval", nusc=nusc)
    assert metrics["num_pred"] == 0 and metrics["num_gt"] > 0
    assert metrics["mAP"] == 0.0 and metrics["NDS"] == 0.0
    assert metrics["mATE"] == 1.0 and metrics["regions"]["overlap"]["mAP"] == 0.0


def test_missing_sample_and_unknown_split_rejected(tiny_world, nusc, tmp_path) -> None:
    dataroot, version, split = _world(tiny_world)
    results = _write(nusc, split, tmp_path / "results.json")
    data = json.loads(results.read_text())
    dropped = sorted(data["results"])[0]
    del data["results"][dropped]
    results.write_text(json.dumps(data))
    with pytest.raises(UserError, match=f"miss 1 of the split's .* samples \\(e.g. {dropped}\\)"):
        evaluate_detection(dataroot, version, split, results, tmp_path / "eval", nusc=nusc)
    with pytest.raises(UserError, match="--split nope: not a split of .*available: .*synth_val"):
        evaluate_detection(dataroot, version, "nope", results, tmp_path / "eval", nusc=nusc)
    with pytest.raises(UserError, match="--split val: needs a version ending in 'trainval'"):
        evaluate_detection(dataroot, version, "val", results, tmp_path / "eval", nusc=nusc)
    with pytest.raises(UserError, match="no folder v1.0-trainval/"):
        evaluate_detection(dataroot, "v1.0-trainval", split, results, tmp_path / "eval")


def test_camera_counts_agree_with_devkit_camera_frames(nusc) -> None:
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points

    cameras = SampleCameras(nusc)
    checked = 0
    for sample in nusc.sample[:3]:
        anns = [nusc.get("sample_annotation", a) for a in sample["anns"]]
        expected = dict.fromkeys((a["token"] for a in anns), 0)
        for channel, sd_token in sample["data"].items():
            sd = nusc.get("sample_data", sd_token)
            if sd["sensor_modality"] != "camera":
                continue
            _, boxes, intrinsic = nusc.get_sample_data(sd_token, box_vis_level=BoxVisibility.NONE)
            for box in boxes:
                depth = box.center[2]
                u, v = view_points(box.center[:, None], intrinsic, normalize=True)[:2, 0]
                if depth > 1e-5 and 0 <= u < sd["width"] and 0 <= v < sd["height"]:
                    expected[box.token] += 1
        bev_from_global, rigs = cameras(sample["token"])
        centres = torch.tensor([a["translation"] for a in anns], dtype=torch.float64)
        got = cameras_seeing(centres, bev_from_global, rigs)
        assert got.tolist() == [expected[a["token"]] for a in anns]
        checked += int((got >= 2).sum())
    assert checked > 0  # the overlap case is exercised


def test_region_breakdown_follows_the_predictions_region(tiny_world, all_root, tmp_path) -> None:
    """Drop every prediction whose centre two or more cameras see: the non-overlap region keeps
    its perfect scores, the overlap region loses every detection."""
    nusc = open_nuscenes(all_root, tiny_world.version)
    cameras = SampleCameras(nusc)
    current: dict[str, str] = {}

    def keep_single_view(pred):
        bev_from_global, rigs = cameras(current["token"])
        global_centres = pred["boxes"][:, :3] @ pred["global_from_bev"][:3, :3].T + pred["global_from_bev"][:3, 3]
        keep = cameras_seeing(global_centres, bev_from_global, rigs) < 2
        return {**{k: pred[k][keep] for k in ("boxes", "scores", "labels", "attributes")}, "global_from_bev": pred["global_from_bev"]}

    writer = ResultsWriter()
    for token in split_sample_tokens(nusc, ALL):
        current["token"] = token
        pred = keep_single_view(_ground_truth(nusc, token))
        writer.add(token, pred["boxes"], pred["scores"], pred["labels"], pred["attributes"], pred["global_from_bev"])
    results = writer.write(tmp_path / "results.json")
    metrics = evaluate_detection(all_root, tiny_world.version, ALL, results, tmp_path / "eval", nusc=nusc)
    single, multi = metrics["regions"]["non_overlap"], metrics["regions"]["overlap"]
    assert multi["num_pred"] == 0 and multi["num_gt"] > 0 and multi["mAP"] == 0.0
    assert single["num_pred"] == single["num_gt"]
    for name in single["classes_with_gt"]:
        assert single["per_class"][name]["AP"] == pytest.approx(1.0)
    assert 0.0 < metrics["mAP"] < 1.0
