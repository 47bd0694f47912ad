"""benchmarks/bench_depth_ceiling.py: its pixel geometry against direct projection, and its oracle through the devkit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("nuscenes")
from pyquaternion import Quaternion  # noqa: E402

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import bench_depth_ceiling as ceiling  # noqa: E402


@pytest.fixture(scope="module")
def nusc(all_root, tiny_world):
    from ego3rt.eval.devkit import open_nuscenes

    return open_nuscenes(all_root, tiny_world.version)


def _kept_boxes(nusc, split: str):
    from nuscenes.eval.common.config import config_factory

    from ego3rt.eval.detection import _filtered_gt
    from ego3rt.eval.devkit import split_sample_tokens

    return _filtered_gt(nusc, split, split_sample_tokens(nusc, split), config_factory("detection_cvpr_2019"))


def test_one_delta_moves_the_contact_row_and_the_width_by_one_pixel(nusc):
    from ego3rt.eval.overlap import SampleCameras

    gt = _kept_boxes(nusc, "synth_all")
    cameras = SampleCameras(nusc)
    checked = 0
    for token in gt.sample_tokens[:3]:
        views = ceiling.sample_views(cameras, token)
        for box in gt[token]:
            center = np.array(box.translation)
            view = ceiling.best_view(views, center)
            if view is None or box.ego_dist < 8:
                continue
            rotation = Quaternion(box.rotation)
            delta_row, delta_width = ceiling.pixel_deltas(view, center, tuple(box.size), rotation)

            def pixels(shift: float) -> tuple[float, float]:
                corners = ceiling._corners(center + shift * view.sight(center), tuple(box.size), rotation)
                cam = view.to_cam(corners)
                bottom = np.argsort(corners[2])[:4]
                near = bottom[np.argmin(cam[2, bottom])]
                uv = ceiling._project(cam, view.intrinsic)
                return uv[1, near], uv[0].max() - uv[0].min()

            (row0, _), (row1, _) = pixels(-delta_row / 2), pixels(delta_row / 2)
            (_, width0), (_, width1) = pixels(-delta_width / 2), pixels(delta_width / 2)
            assert row0 - row1 == pytest.approx(1.0, rel=0.05)  # farther: nearer the horizon, a smaller row
            assert width0 - width1 == pytest.approx(1.0, rel=0.05)  # and narrower
            checked += 1
    assert checked >= 10


def test_camera_views_project_as_the_devkit_does(nusc):
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points

    from ego3rt.eval.overlap import SampleCameras

    sample = nusc.sample[0]
    channels = [c for c in sample["data"] if c.startswith("CAM_")]  # SampleCameras' order: the sample's own
    views = ceiling.sample_views(SampleCameras(nusc), sample["token"])
    assert len(views) == len(channels) == 6
    for channel, view in zip(channels, views):
        _, boxes, intrinsic = nusc.get_sample_data(sample["data"][channel], box_vis_level=BoxVisibility.ANY)
        assert boxes
        for box in boxes:
            ann = nusc.get("sample_annotation", box.token)
            ours = ceiling._project(view.to_cam(ceiling._corners(np.array(ann["translation"]), tuple(ann["size"]),
                                                                 Quaternion(ann["rotation"]))), view.intrinsic)
            theirs = view_points(box.corners(), intrinsic, normalize=True)[:2]
            np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_the_oracle_scores_by_its_pixels_and_exactly_when_exact(all_root, tiny_world, tmp_path):
    out = tmp_path / "ceiling"
    code = ceiling.main(["--data", str(all_root), "--version", tiny_world.version, "--split", "synth_all",
                         "--scales", "0.25,4", "--cues", "row,row+width", "--out", str(out)])
    assert code == 0
    table = json.loads((out / "depth_ceiling.json").read_text())
    rows = {(r["cue"], r["scale"]): r for r in table["rows"]}
    assert set(rows) == {("exact", 1.0), ("row", 0.25), ("row+width", 0.25), ("row", 4.0), ("row+width", 4.0)}
    exact = rows[("exact", 1.0)]
    assert exact["mATE"] < 1e-6 and exact["mAP"] > 0.95  # only boxes outside every image are missed
    assert table["num_seen"] <= table["num_kept"]
    # coarser pixels, larger errors: lower AP and larger translation errors; the width cue only helps
    assert rows[("row", 0.25)]["mAP"] < rows[("row", 4.0)]["mAP"] <= exact["mAP"] + 1e-9
    assert rows[("row", 0.25)]["mATE"] > rows[("row", 4.0)]["mATE"] > 0
    assert rows[("row+width", 0.25)]["mATE"] < rows[("row", 0.25)]["mATE"]
    # metres per pixel row scale as 1 / scale and grow with distance
    far = [rows[("row", s)]["car_m_per_row"] for s in (0.25, 4.0)]
    for band, value in far[0].items():
        if value is not None:
            assert value == pytest.approx(16 * far[1][band])
    assert "| 4 | 800x448 | row |" in (out / "depth_ceiling.md").read_text()
    # every oracle box is a ground-truth box moved along its line of sight only
    results = json.loads((out / "results" / "row-x0.25.json").read_text())["results"]
    scores = [b["detection_score"] for boxes in results.values() for b in boxes]
    assert len(set(scores)) == len(scores) == table["num_seen"]


def test_without_data_it_generates_the_world_preset_and_scores_its_validation_split(tmp_path):
    out = tmp_path / "generated"
    assert ceiling.main(["--world", "tiny", "--scales", "1", "--cues", "row", "--out", str(out)]) == 0
    table = json.loads((out / "depth_ceiling.json").read_text())
    assert table["split"] == "synth_val" and Path(table["data"]) == out / "world"
    assert [r["cue"] for r in table["rows"]] == ["exact", "row"]


def test_bad_arguments_end_in_one_line_and_leave_nothing(all_root, tmp_path):
    for args, start in ((["--data", str(all_root), "--scales", "0"], "error: --scales:"),
                        (["--data", str(all_root), "--cues", "row,size"], "error: --cues:"),
                        (["--data", str(all_root), "--split", "nope"], "error: --split"),
                        (["--data", str(tmp_path)], "error: --data"),
                        (["--version", "v1.0-synth"], "error: --version:")):
        done = subprocess.run([sys.executable, str(BENCHMARKS / "bench_depth_ceiling.py"),
                               *args, "--out", str(tmp_path / "no")], capture_output=True, text=True)
        assert done.returncode == 2 and done.stderr.startswith(start) and done.stderr.count("\n") == 1, done.stderr
        assert not (tmp_path / "no").exists()
