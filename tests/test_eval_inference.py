"""run_inference / evaluate_model with stand-in models on the real loader of the tiny world."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from ego3rt.eval.inference import run_inference
from ego3rt.eval.pipeline import evaluate_model, headline, score
from ego3rt.eval.results import ResultsWriter
from ego3rt.eval.segmentation import SegmentationMeter

SPLIT = "synth_val"


@dataclass
class _Out:
    det: list
    seg: torch.Tensor | None


class _Constant(nn.Module):
    """Predicts every map pixel with probability sigmoid(logit); det = [] (no detection head) or a token."""

    def __init__(self, logit: float, seg_shape: tuple[int, int], det: bool) -> None:
        super().__init__()
        self.logit, self.seg_shape, self.det = nn.Parameter(torch.tensor(logit)), seg_shape, det

    def forward(self, images, cameras) -> _Out:
        b = images.shape[0]
        seg = self.logit.expand(b, 5, *self.seg_shape)
        return _Out(det=[{"batch": b}] if self.det else [], seg=seg)


def _one_box(det: list) -> list[dict]:
    """Stand-in decoder: one car 10 m ahead per sample."""
    box = torch.tensor([[10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0, 0.0, 0.0]])
    return [{"boxes": box, "scores": torch.tensor([0.5]), "labels": torch.tensor([0]), "attributes": torch.tensor([-1])}
            for _ in range(det[0]["batch"])]


@pytest.fixture(scope="module")
def cfg(tiny_world, tmp_path_factory):
    from ego3rt.config import load_run_config

    cache = tmp_path_factory.mktemp("cache")
    return load_run_config("tiny", [
        f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}", "data.train_split=synth_train",
        f"data.val_split={SPLIT}", "data.resize_hw=[28, 50]", "data.cameras=[CAM_FRONT]", f"data.cache_dir={cache}",
        "train.workers=0", "eval.batch_size=3",
    ])


def test_segmentation_only_model_and_repeated_batches(cfg, tmp_path) -> None:
    from ego3rt.data import build_loader

    loader = build_loader(cfg, SPLIT, train=False, batch_size=3)
    batches = list(loader)
    assert all(b.maps is not None for b in batches)
    model = _Constant(5.0, cfg.grid.seg.shape, det=False)
    meter, writer = SegmentationMeter(), ResultsWriter()
    count = run_inference(model, batches + batches[:1], "cpu", _one_box, writer, meter)  # a padding repeat
    assert count == sum(len(b) for b in batches) + len(batches[0])
    assert writer.results == {}  # no detection head
    reference = SegmentationMeter()
    for b in batches:  # everything predicted: IoU = fraction of the map that is the class
        reference.update(torch.ones_like(b.maps), b.maps)
    assert meter.compute() == reference.compute()
    assert model.training  # restored

    metrics = evaluate_model(model, cfg, SPLIT, tmp_path, "cpu", _one_box, loader=batches)
    assert "detection" not in metrics and metrics["segmentation"]["num_samples"] == reference.compute()["num_samples"]
    assert json.loads((tmp_path / "metrics.json").read_text())["segmentation"]["iou"] == reference.compute()["iou"]
    assert score(headline(metrics)) == pytest.approx(reference.compute()["mIoU"])


def test_detection_stand_in_covers_every_sample(cfg, tmp_path) -> None:
    from ego3rt.data import build_loader

    batches = list(build_loader(cfg, SPLIT, train=False, batch_size=3))
    model = _Constant(-5.0, cfg.grid.seg.shape, det=True)
    metrics = evaluate_model(model, cfg, SPLIT, tmp_path, "cpu", _one_box, loader=batches[:-1])  # a skipped batch
    det = metrics["detection"]
    assert det["num_samples"] == sum(len(b) for b in batches)  # skipped samples are written as empty lists
    assert det["num_pred"] == sum(len(b) for b in batches[:-1])
    assert 0.0 <= det["mAP"] < 1.0 and score(headline(metrics)) == pytest.approx(det["NDS"])
    assert metrics["segmentation"]["iou"]["drivable_area"] in (0.0, None)
