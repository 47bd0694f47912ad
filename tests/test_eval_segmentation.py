"""SegmentationMeter against a slow per-pixel reference, plus hand-checked values and the table."""

from __future__ import annotations

import json

import pytest
import torch

from ego3rt.classes import MAP_CLASSES
from ego3rt.eval.report import format_metrics, write_metrics
from ego3rt.eval.segmentation import SegmentationMeter


def _reference_iou(batches: list[tuple[torch.Tensor, torch.Tensor]], threshold: float) -> list[float]:
    """Count every pixel of every batch in plain Python loops."""
    c = batches[0][0].shape[1]
    inter, union = [0] * c, [0] * c
    for probs, target in batches:
        for k in range(c):
            for p, t in zip(probs[:, k].flatten().tolist(), target[:, k].flatten().tolist()):
                pred = p > threshold
                inter[k] += int(pred and t)
                union[k] += int(pred or t)
    return [i / u if u else float("nan") for i, u in zip(inter, union)]


def test_meter_equals_reference_over_batches() -> None:
    g = torch.Generator().manual_seed(0)
    batches = [(torch.rand(b, 5, 6, 7, generator=g), torch.rand(b, 5, 6, 7, generator=g) > 0.6) for b in (2, 1, 3)]
    meter = SegmentationMeter(sweep=(0.3, 0.7))
    for probs, target in batches:
        meter.update(probs, target)
    result = meter.compute()
    assert result["num_samples"] == 6 and result["threshold"] == 0.5
    assert result["sweep"]["thresholds"] == [0.3, 0.5, 0.7]
    for t, threshold in enumerate((0.3, 0.5, 0.7)):
        expected = _reference_iou(batches, threshold)
        got = [result["sweep"]["iou"][name][t] for name in MAP_CLASSES]
        assert got == pytest.approx(expected, abs=1e-12)
    assert [result["iou"][n] for n in MAP_CLASSES] == pytest.approx(_reference_iou(batches, 0.5), abs=1e-12)
    assert result["mIoU"] == pytest.approx(sum(_reference_iou(batches, 0.5)) / 5)


def test_meter_hand_checked_values_and_empty_class() -> None:
    probs = torch.zeros(1, 2, 2, 2)
    target = torch.zeros(1, 2, 2, 2, dtype=torch.bool)
    probs[0, 0] = torch.tensor([[0.9, 0.6], [0.4, 0.1]])  # predicted at 0.5: two pixels
    target[0, 0] = torch.tensor([[True, False], [True, False]])  # one shared, union three
    meter = SegmentationMeter(class_names=("a", "b"), sweep=(0.2, 0.8))
    meter.update(probs, target)
    result = meter.compute()
    assert result["iou"]["a"] == pytest.approx(1 / 3)
    assert result["iou"]["b"] is None  # neither present nor predicted anywhere
    assert result["mIoU"] == pytest.approx(1 / 3)
    assert result["sweep"]["iou"]["a"] == pytest.approx([2 / 3, 1 / 3, 1 / 2])  # 0.2: 3 pred, 2 shared; 0.8: 1 of 2
    assert result["sweep"]["best"]["a"] == {"threshold": 0.2, "iou": pytest.approx(2 / 3)}


def test_meter_valid_mask_excludes_pixels() -> None:
    probs = torch.tensor([[[[1.0, 1.0, 1.0, 1.0, 0.5]]]])  # exactly 0.5 is not > 0.5
    target = torch.tensor([[[[True, False, True, False, True]]]])
    valid = torch.tensor([[[[True, True, False, False, True]]]])
    meter = SegmentationMeter(class_names=("a",), sweep=())
    meter.update(probs, target, valid)
    assert meter.compute()["iou"]["a"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="valid"):
        meter.update(probs, target, valid[..., :4])


def test_meter_rejects_bad_shapes() -> None:
    meter = SegmentationMeter()
    with pytest.raises(ValueError, match="probs"):
        meter.update(torch.rand(1, 4, 3, 3), torch.zeros(1, 4, 3, 3))
    with pytest.raises(ValueError, match="target"):
        meter.update(torch.rand(1, 5, 3, 3), torch.zeros(1, 5, 3, 4))


def test_table_and_metrics_json(tmp_path) -> None:
    meter = SegmentationMeter()
    meter.update(torch.full((1, 5, 2, 2), 0.9), torch.ones(1, 5, 2, 2))
    metrics = {"split": "synth_val", "segmentation": meter.compute(), "detection": {
        "mAP": 0.5, "NDS": 0.6, "mATE": 0.1, "mASE": 0.2, "mAOE": 0.3, "mAVE": None, "mAAE": 0.5, "num_samples": 3,
        "per_class": {"car": {"AP": 0.5, "ATE": 0.1, "ASE": 0.2, "AOE": 0.3, "AVE": None, "AAE": 0.5}},
        "regions": {"overlap": {"mAP": 0.4, "NDS": 0.5, "num_gt": 4}},
    }}
    table = format_metrics(metrics)
    assert "drivable_area" in table and "car" in table and "overlap (4 gt)" in table and "optimistic" in table
    assert "0.500" in table and "1.000" in table
    path = write_metrics(metrics, tmp_path)
    assert json.loads(path.read_text())["detection"]["mAVE"] is None


def test_meter_keys_count_each_sample_once_across_merged_meters() -> None:
    g = torch.Generator().manual_seed(3)
    probs, target = torch.rand(3, 5, 4, 4, generator=g), torch.rand(3, 5, 4, 4, generator=g) > 0.5
    reference = SegmentationMeter()
    reference.update(probs, target)
    rank0, rank1 = SegmentationMeter(), SegmentationMeter()
    rank0.update(probs[:2], target[:2], keys=["a", "b"])
    rank1.update(probs[2:], target[2:], keys=["c"])
    rank1.update(probs[:1], target[:1], keys=["a"])  # a padding repeat from a DistributedSampler
    rank0.merge(rank1.state())
    assert rank0.compute() == reference.compute()


def test_a_class_absent_from_the_ground_truth_is_named_in_the_table() -> None:
    """A split without carparks: IoU 0 as soon as one pixel is predicted, and the table says why."""
    g = torch.Generator().manual_seed(5)
    probs, target = torch.rand(2, 5, 4, 4, generator=g), torch.rand(2, 5, 4, 4, generator=g) > 0.5
    target[:, 3] = False  # no carpark anywhere
    valid = torch.ones(2, 1, 4, 4, dtype=torch.bool)
    valid[0, :, 0] = False  # 4 of the 32 pixels not counted
    meter = SegmentationMeter()
    meter.update(probs, target, valid)
    result = meter.compute()
    expected = (target & valid).sum((0, 2, 3)).double() / valid.sum()
    assert [result["truth_fraction"][n] for n in MAP_CLASSES] == pytest.approx(expected.tolist(), abs=1e-12)
    assert result["truth_fraction"]["carpark_area"] == 0 and result["iou"]["carpark_area"] == 0
    table = format_metrics({"segmentation": result})
    carpark = next(line for line in table.splitlines() if line.startswith("carpark_area"))
    assert carpark.endswith("(none in the ground truth)")
    assert "carpark_area: no pixel of the split's ground truth" in table
    assert "none in the ground truth" not in next(line for line in table.splitlines() if line.startswith("drivable_area"))


def test_a_class_neither_present_nor_predicted_has_no_iou_and_the_mean_says_so() -> None:
    """No carpark in the truth and none predicted: IoU None, the mean over the other four, and the table says both."""
    g = torch.Generator().manual_seed(6)
    probs, target = torch.rand(2, 5, 4, 4, generator=g), torch.rand(2, 5, 4, 4, generator=g) > 0.5
    target[:, 3], probs[:, 3] = False, 0.1  # no carpark, and nothing predicted at 0.5
    meter = SegmentationMeter()
    meter.update(probs, target)
    result = meter.compute()
    assert result["iou"]["carpark_area"] is None
    others = [v for n, v in result["iou"].items() if n != "carpark_area"]
    assert result["mIoU"] == pytest.approx(sum(others) / 4)
    table = format_metrics({"segmentation": result})
    assert next(line for line in table.splitlines() if line.startswith("mean")).endswith("(over 4 of 5 classes)")
    assert "carpark_area: neither in the ground truth nor predicted at 0.5, so no IoU; the mean leaves it out" in table
    assert "its IoU is 0; the mean includes it" not in table
