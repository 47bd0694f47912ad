"""The decode step costs nothing: a perfectly trained head, decoded with each shipped preset's decode
settings on that preset's grid, scores mAP >= 0.99 with every TP error < 0.01 through the devkit.

The oracle (``ego3rt.train.oracle``) draws each object's training Gaussian scaled by a distinct score
(with equal scores the devkit's interpolation reads the errors of only the first-ranked true
positive of a class) and writes its box code at its centre cell, on the tiny world's two scenes.
"""

from __future__ import annotations

import pytest
import torch

from ego3rt.config import load_run_config, preset_names
from ego3rt.data.index import load_index
from ego3rt.eval.detection import evaluate_detection
from ego3rt.eval.results import ResultsWriter
from ego3rt.postprocess.decode import decode_detections
from ego3rt.train.oracle import distinct_scores, oracle_heads


def _decode_oracle(cfg, split: str) -> ResultsWriter:
    writer = ResultsWriter(max_boxes=cfg.eval.max_boxes_per_sample)
    for i, record in enumerate(load_index(cfg, split, False).records):
        boxes, labels = record["boxes"].float(), record["labels"]
        heads = oracle_heads(boxes, labels, distinct_scores(len(labels), seed=i), cfg.grid.det, cfg.train.loss,
                             record["attributes"])
        detections = decode_detections(heads, cfg.grid.det, cfg.eval.decode)[0]
        writer.add(record["token"], detections.boxes, detections.scores, detections.labels, detections.attributes,
                   record["global_from_bev"])
    return writer


@pytest.mark.parametrize("preset", preset_names())
def test_decoded_oracle_scores_perfectly(preset, tiny_world, all_root, tmp_path):
    cfg = load_run_config(preset, [f"data.dataroot={all_root}", f"data.version={tiny_world.version}", "data.maps=false",
                                   "model.det_head=true", f"data.cache_dir={tmp_path / 'cache'}"])
    results = _decode_oracle(cfg, "synth_all").write(tmp_path / "results.json")
    metrics = evaluate_detection(all_root, tiny_world.version, "synth_all", results, tmp_path / "eval", breakdown=False)
    per_class = {name: round(row["AP"], 3) for name, row in metrics["per_class"].items()}
    assert metrics["mAP"] >= 0.99, (preset, per_class)
    for key in ("mATE", "mASE", "mAOE", "mAVE", "mAAE"):
        assert metrics[key] < 0.01, (preset, key, metrics[key])


def test_the_oracle_gives_distinct_peaks_and_the_codes_back():
    """Two cars one cell apart keep their own peaks (their scores) and decode to themselves."""
    from ego3rt.geometry.grid import BevGrid
    from ego3rt.train.loss_config import LossConfig

    grid = BevGrid.square(12.0, 0.6)
    boxes = torch.tensor([[1.0, 1.0, 0.8, 4.5, 1.9, 1.6, 0.3, 2.0, 0.0], [1.0, 3.1, 0.8, 4.5, 1.9, 1.6, -2.0, 0.0, 0.0]])
    scores = torch.tensor([0.9, 0.7])
    heads = oracle_heads(boxes, torch.tensor([0, 0]), scores, grid, LossConfig())
    assert torch.sigmoid(heads[0]["heatmap"]).max() == pytest.approx(0.9, abs=1e-6)
    got = decode_detections(heads, grid, load_run_config("main").eval.decode)[0]
    assert got.scores.tolist() == pytest.approx(scores.tolist(), abs=1e-5)
    torch.testing.assert_close(got.boxes, boxes, atol=1e-4, rtol=1e-4)
    assert distinct_scores(50).unique().numel() == 50
