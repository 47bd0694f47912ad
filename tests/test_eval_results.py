"""Results writer and validator: round trip through the nuScenes fields, and one-line rejections."""

from __future__ import annotations

import copy
import json
import math

import pytest
import torch

from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES
from ego3rt.errors import UserError
from ego3rt.eval.results import DEFAULT_ATTRIBUTE, ResultsWriter, sample_results
from ego3rt.eval.validate import load_results, validate_results
from ego3rt.geometry.boxes import boxes_from_nuscenes
from ego3rt.geometry.transforms import make_transform, matrix_from_yaw, rigid_inverse


def _random_boxes(k: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    centre = (torch.rand(k, 3, generator=g, dtype=torch.float64) - 0.5) * 80
    size = torch.rand(k, 3, generator=g, dtype=torch.float64) * 4 + 0.3
    yaw = (torch.rand(k, 1, generator=g, dtype=torch.float64) - 0.5) * 2 * math.pi
    vel = torch.randn(k, 2, generator=g, dtype=torch.float64) * 3
    return torch.cat([centre, size, yaw, vel], dim=1)


def _global_from_bev() -> torch.Tensor:
    rot = matrix_from_yaw(torch.tensor(2.3, dtype=torch.float64))
    return make_transform(rot, torch.tensor([411.3, 1180.8, 0.0], dtype=torch.float64))


def test_writer_round_trip_through_nuscenes_fields() -> None:
    boxes = _random_boxes(7)
    scores = torch.linspace(0.1, 0.9, 7, dtype=torch.float64)
    labels = torch.arange(7) % len(DETECTION_CLASSES)
    attributes = torch.tensor([5, -1, 6, -1, -1, 0, 3])
    g_from_b = _global_from_bev()
    rows = sample_results("tok", boxes, scores, labels, attributes, g_from_b)
    order = torch.argsort(scores, descending=True)
    assert [r["detection_score"] for r in rows] == scores[order].tolist()  # best first
    back = boxes_from_nuscenes(
        torch.tensor([r["translation"] for r in rows], dtype=torch.float64),
        torch.tensor([r["size"] for r in rows], dtype=torch.float64),
        torch.tensor([r["rotation"] for r in rows], dtype=torch.float64),
        torch.tensor([r["velocity"] for r in rows], dtype=torch.float64),
        rigid_inverse(g_from_b),
    )
    expected = boxes[order]
    torch.testing.assert_close(back[:, :6], expected[:, :6])
    torch.testing.assert_close(back[:, 7:], expected[:, 7:])
    yaw_diff = torch.remainder(back[:, 6] - expected[:, 6] + math.pi, 2 * math.pi) - math.pi
    assert yaw_diff.abs().max() < 1e-9
    for row, label, attribute in zip(rows, labels[order].tolist(), attributes[order].tolist()):
        assert row["detection_name"] == DETECTION_CLASSES[label]
        assert row["attribute_name"] == (ATTRIBUTES[attribute] if attribute >= 0 else DEFAULT_ATTRIBUTE[row["detection_name"]])
        assert row["sample_token"] == "tok"


def test_writer_keeps_500_best_and_zeroes_nan_velocity(tmp_path) -> None:
    boxes = _random_boxes(600)
    boxes[0, 7] = float("nan")
    scores = torch.rand(600, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    scores[0] = 2.0  # keep the NaN-velocity box
    writer = ResultsWriter()
    writer.add("a", boxes, scores, torch.zeros(600, dtype=torch.long), None, _global_from_bev())
    writer.add("b", boxes[:0], scores[:0], torch.zeros(0, dtype=torch.long), None, _global_from_bev())
    path = writer.write(tmp_path / "results.json")
    data = load_results(path)
    assert data["meta"]["use_camera"] is True
    assert len(data["results"]["a"]) == 500 and data["results"]["b"] == []
    kept = sorted(r["detection_score"] for r in data["results"]["a"])
    assert kept == sorted(scores.tolist())[-500:]
    assert all(math.isfinite(v) for v in data["results"]["a"][0]["velocity"])
    assert validate_results(data, ["a", "b"], str(path)) == 500
    with pytest.raises(ValueError, match="twice"):
        writer.add("a", boxes, scores, torch.zeros(600, dtype=torch.long), None, _global_from_bev())


def test_writer_rejects_bad_tensors() -> None:
    boxes = _random_boxes(3)
    with pytest.raises(ValueError, match="boxes"):
        sample_results("t", boxes[:, :7], torch.ones(3), torch.zeros(3, dtype=torch.long), None, torch.eye(4))
    with pytest.raises(ValueError, match="labels"):
        sample_results("t", boxes, torch.ones(3), torch.tensor([0, 1, 10]), None, torch.eye(4))
    with pytest.raises(ValueError, match="attributes"):
        sample_results("t", boxes, torch.ones(3), torch.zeros(3, dtype=torch.long), torch.tensor([0, 8, -1]), torch.eye(4))


def _valid_file() -> dict:
    rows = sample_results("s1", _random_boxes(2), torch.tensor([0.9, 0.4]), torch.tensor([0, 5]), None, torch.eye(4, dtype=torch.float64))
    return {"meta": {"use_camera": True}, "results": {"s1": rows, "s2": []}}


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("results"), "field 'results' missing"),
        (lambda d: d["results"].pop("s2"), r"miss 1 of the split's 2 samples \(e.g. s2\)"),
        (lambda d: d["results"].update(s3=[]), "not in the split"),
        (lambda d: d["results"]["s1"][0].update(detection_name="van"), r"results\[s1\]\[0\].detection_name"),
        (lambda d: d["results"]["s1"][1].update(size=[1.0, 2.0]), r"results\[s1\]\[1\].size: expected 3 finite"),
        (lambda d: d["results"]["s1"][1].update(size=[1.0, 0.0, 2.0]), r"size: expected \(w, l, h\) > 0"),
        (lambda d: d["results"]["s1"][0].update(translation=[1.0, float("nan"), 0.0]), "translation"),
        (lambda d: d["results"]["s1"][0].update(detection_score=1), "detection_score: expected a finite float"),
        (lambda d: d["results"]["s1"][0].update(attribute_name="vehicle.flying"), "attribute_name"),
        (lambda d: d["results"]["s1"][0].update(rotation=[0.0, 0.0, 0.0, 0.0]), "rotation"),
        (lambda d: d["results"]["s1"][0].update(sample_token="s2"), "sample_token: expected s1"),
        (lambda d: d["results"].update(s1=d["results"]["s1"][:1] * 501), "501 boxes, at most 500"),
    ],
)
def test_validator_rejects_malformed_results(edit, message) -> None:
    data = _valid_file()
    assert validate_results(copy.deepcopy(data), ["s1", "s2"]) == 2
    edit(data)
    with pytest.raises(UserError, match=message) as info:
        validate_results(data, ["s1", "s2"], "results.json")
    assert "\n" not in str(info.value)


def test_load_results_rejects_missing_and_non_json(tmp_path) -> None:
    with pytest.raises(UserError, match="not found"):
        load_results(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{results: ")
    with pytest.raises(UserError, match="not a JSON file"):
        load_results(bad)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_valid_file()))
    assert set(load_results(good)["results"]) == {"s1", "s2"}
