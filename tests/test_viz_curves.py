"""Training curves from log records, devkit PR curves, dataset-statistics heat map."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from matplotlib.image import imread

from ego3rt.errors import UserError
from ego3rt.geometry.grid import BevGrid
from ego3rt.viz.curves import (
    BOOKKEEPING, draw_pr_curves, group_sums, load_metric_data, render_pr_curves, render_training_curves, split_log,
)
from ego3rt.viz.stats import class_counts, location_heatmap, render_stats
from ego3rt.viz.style import new_figure


def log_records() -> list[dict]:
    records = []
    for step in range(1, 31):
        records.append({"kind": "train", "step": step, "epoch": (step - 1) // 10, "lr": 1e-3 * step / 30,
                        "loss": 3.75 / step, "det.car.heatmap": 2.0 / step, "det.car.box": 1.0 / step, "seg.walkway": 0.5 / step,
                        "depth": 0.25 / step,
                        "samples_per_s": 4.0 + step % 3, "grad_norm": 10.0})
        if step % 10 == 0:
            records.append({"kind": "eval", "step": step, "epoch": step // 10 - 1,
                            "detection": {"mAP": 0.01 * step, "NDS": 0.015 * step, "per_class": {"car": {"AP": 0.1}}},
                            "segmentation": {"mIoU": 0.02 * step, "threshold": 0.5, "iou": {"walkway": float("nan")}}})
    return records


def test_split_log_series() -> None:
    train, evaluation = split_log(log_records())
    assert [s for s, _ in train["loss"]] == list(range(1, 31))
    assert train["det.car.heatmap"][1] == (2, 1.0)
    sums = group_sums({k: v for k, v in train.items() if k not in BOOKKEEPING and k != "loss"})
    assert sorted(sums) == ["depth", "det", "seg"] and sums["det"][2] == (3, pytest.approx(1.0))
    assert sums["depth"][1] == (2, pytest.approx(0.125))
    assert evaluation["detection.mAP"] == [(10, 0.1), (20, 0.2), (30, pytest.approx(0.3))]
    assert "segmentation.iou.walkway" not in evaluation  # NaN is left out, not plotted as a gap value


def test_training_curves_picture(tmp_path) -> None:
    path = render_training_curves(tmp_path / "curves.png", log_records(), size_px=(800, 600))
    image = imread(path)
    assert image.shape[:2] == (600, 800) and image[..., :3].std() > 0.05
    with pytest.raises(UserError, match="log.jsonl"):
        render_training_curves(tmp_path / "none.png", [{"kind": "note"}])


def write_eval_dir(folder) -> tuple[dict, dict]:
    """A devkit evaluation output made of hand-made metric data (one known PR curve per class and threshold)."""
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.data_classes import DetectionMetricData, DetectionMetricDataList, DetectionMetrics

    cfg = config_factory("detection_cvpr_2019")
    md_list, metrics = DetectionMetricDataList(), DetectionMetrics(cfg)
    n = DetectionMetricData.nelem
    recall = np.linspace(0, 1, n)
    for i, name in enumerate(cfg.class_names):
        for dist in cfg.dist_ths:
            precision = np.clip(1 - recall * (0.2 + 0.1 * i) / dist, 0, 1)
            md = DetectionMetricData(recall, precision, np.linspace(1, 0, n), *(np.zeros(n) for _ in range(5)))
            md_list.set(name, dist, md)
            metrics.add_label_ap(name, dist, float(precision.mean()))
        for tp in ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err"):
            metrics.add_label_tp(name, tp, 0.5)
    metrics.add_runtime(1.0)
    summary = metrics.serialize()
    details = md_list.serialize()
    (folder / "metrics_summary.json").write_text(json.dumps(summary))
    (folder / "metrics_details.json").write_text(json.dumps(details))
    return summary, details


def test_pr_curves_draw_the_devkit_data(tmp_path) -> None:
    _, details = write_eval_dir(tmp_path)
    metrics, md_list = load_metric_data(tmp_path)
    axes = draw_pr_curves(new_figure(1000, 500), metrics, md_list)
    assert len(axes) == 10
    car = axes[0]
    curves = [line for line in car.lines if len(line.get_xdata()) > 2]
    assert len(curves) == 4  # one per distance threshold
    np.testing.assert_allclose(curves[0].get_ydata(), details["car:0.5"]["precision"])
    path = render_pr_curves(tmp_path / "pr.png", tmp_path, size_px=(1000, 500))
    image = imread(path)
    assert image.shape[:2] == (500, 1000) and image[..., :3].std() > 0.05
    with pytest.raises(UserError, match="metrics_details.json"):
        (tmp_path / "metrics_details.json").unlink()
        load_metric_data(tmp_path)


def test_location_heatmap_against_loop() -> None:
    grid = BevGrid(x_min=-4.0, x_max=6.0, y_min=-3.0, y_max=3.0, resolution=0.5)
    torch.manual_seed(0)
    xy = torch.rand(400, 2) * torch.tensor([14.0, 10.0]) - torch.tensor([6.0, 5.0])
    heat = location_heatmap(xy, grid)
    reference = torch.zeros(grid.shape, dtype=torch.long)
    for x, y in xy.tolist():
        if -4.0 <= x < 6.0 and -3.0 <= y < 3.0:
            reference[int((y + 3.0) // 0.5), int((x + 4.0) // 0.5)] += 1  # [iy, ix]
    assert torch.equal(heat, reference)
    assert class_counts(torch.tensor([0, 0, 9, 5]))["car"] == 2


def test_stats_picture(tmp_path) -> None:
    grid = BevGrid.square(10.0, 0.5)
    xy = torch.randn(300, 2) * 3
    path = render_stats(tmp_path / "stats.png", location_heatmap(xy, grid), class_counts(torch.randint(0, 10, (300,))),
                        grid, size_px=(900, 400))
    image = imread(path)
    assert image.shape[:2] == (400, 900) and image[..., :3].std() > 0.05


def ground_truth_results(nusc, split: str) -> dict:
    """The split's annotations (those the devkit keeps) as a results file's content, score 1."""
    from nuscenes.eval.detection.utils import category_to_detection_name

    from ego3rt.eval.devkit import split_sample_tokens

    results = {}
    for token in split_sample_tokens(nusc, split):
        boxes = []
        for ann_token in nusc.get("sample", token)["anns"]:
            ann = nusc.get("sample_annotation", ann_token)
            name = category_to_detection_name(ann["category_name"])
            if name is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:  # the devkit drops these from the GT
                continue
            attributes = [nusc.get("attribute", a)["name"] for a in ann["attribute_tokens"]]
            boxes.append({"sample_token": token, "translation": ann["translation"], "size": ann["size"],
                          "rotation": ann["rotation"], "velocity": [0.0, 0.0], "detection_name": name,
                          "detection_score": 1.0, "attribute_name": attributes[0] if attributes else ""})
        results[token] = boxes
    meta = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}
    return {"meta": meta, "results": results}


def test_write_metric_data_with_the_devkit(tiny_world, tmp_path) -> None:
    """Ground-truth annotations as results: the devkit's metric details give car AP 1 and draw as PR curves."""
    from types import SimpleNamespace

    from ego3rt.eval.devkit import open_nuscenes
    from ego3rt.viz.visualize import metric_details

    split = next(name for name in tiny_world.splits if name.endswith("val"))
    nusc = open_nuscenes(tiny_world.dataroot, tiny_world.version)
    cfg = SimpleNamespace(data=SimpleNamespace(dataroot=str(tiny_world.dataroot), version=tiny_world.version))
    eval_dir = tmp_path / "eval"
    eval_dir.mkdir()
    with pytest.raises(UserError, match="neither metrics_details.json nor results.json"):
        metric_details(eval_dir, cfg, split, tmp_path / "scratch")
    content = ground_truth_results(nusc, split)
    (eval_dir / "results.json").write_text(json.dumps({**content, "results": {k: [] for k in content["results"]}}))
    assert metric_details(eval_dir, cfg, split, tmp_path / "scratch") is None  # no boxes: nothing to score
    (eval_dir / "results.json").write_text(json.dumps(content))
    details = metric_details(eval_dir, cfg, split, tmp_path / "scratch")
    assert details == tmp_path / "scratch"
    metrics, md_list = load_metric_data(details)
    assert metrics.get_label_ap("car", 2.0) == pytest.approx(1.0)
    path = render_pr_curves(tmp_path / "pr.png", details, size_px=(1000, 500))
    assert imread(path).shape[:2] == (500, 1000)
    assert metric_details(details, cfg, split, tmp_path / "unused") == details  # details present: used as they are
