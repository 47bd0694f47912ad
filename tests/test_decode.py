"""Decoding: ideal head maps give the boxes back; circle NMS equals a slow reference; attributes."""

from __future__ import annotations

import math

import pytest
import torch

from ego3rt.classes import ATTRIBUTE_INDEX, CLASS_INDEX, TASK_GROUPS
from ego3rt.geometry.grid import BevGrid
from ego3rt.postprocess import box_coder
from ego3rt.postprocess.attributes import attributes_from_logits, default_attributes
from ego3rt.postprocess.decode import circle_nms, decode_detections
from ego3rt.train.loss_config import DecodeConfig
from ego3rt.train.targets import TASK_OF_CLASS, LOCAL_INDEX

GRID = BevGrid(-6.0, 6.0, -6.0, 6.0, 0.6)  # 20 x 20
LOW = -12.0  # logit of "nothing here": sigmoid ~ 6e-6


def slow_circle_nms(xy: list[tuple[float, float]], scores: list[float], radius: float, squared: bool) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    kept: list[int] = []
    for i in order:
        ok = True
        for j in kept:
            d2 = (xy[i][0] - xy[j][0]) ** 2 + (xy[i][1] - xy[j][1]) ** 2
            if (d2 <= radius) if squared else (math.sqrt(d2) <= radius):
                ok = False
        if ok:
            kept.append(i)
    return kept


def ideal_heads(boxes: torch.Tensor, labels: torch.Tensor, scores: torch.Tensor, attr: torch.Tensor | None = None):
    """Head outputs (batch 1) that say exactly these boxes: logit(score) at the centre cells."""
    h, w = GRID.shape
    cells, code, _ = box_coder.encode(boxes, GRID)
    det = []
    for t, group in enumerate(TASK_GROUPS):
        mine = torch.tensor([TASK_OF_CLASS[int(label)] == t for label in labels], dtype=torch.bool)
        head = {k: v.clone() for k, v in box_coder.paint_code(cells[mine], code[mine], GRID).items()}
        heat = torch.full((1, len(group), h, w), LOW)
        local = torch.tensor([LOCAL_INDEX[int(label)] for label in labels[mine]], dtype=torch.long)
        heat[0, local, cells[mine, 1], cells[mine, 0]] = torch.logit(scores[mine])
        head["heatmap"] = heat
        if attr is not None:
            head["attr"] = torch.zeros(1, 8, h, w)
            head["attr"][0, attr[mine], cells[mine, 1], cells[mine, 0]] = 5.0
        det.append(head)
    return det


def test_circle_nms_matches_slow_reference():
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(60, 2, generator=g) * 6
    scores = torch.rand(60, generator=g)
    for radius, squared in ((0.7, True), (2.0, True), (1.0, False), (0.3, False)):
        got = circle_nms(xy, scores, radius, squared).tolist()
        assert got == slow_circle_nms(xy.tolist(), scores.tolist(), radius, squared)
    assert circle_nms(xy, scores, 2.0, True, max_keep=3).tolist() == slow_circle_nms(xy.tolist(), scores.tolist(), 2.0, True)[:3]
    assert circle_nms(xy[:0], scores[:0], 1.0).numel() == 0


def test_ideal_heads_decode_to_the_boxes():
    boxes = torch.tensor([
        [1.1, -2.3, 0.8, 4.5, 1.9, 1.6, 0.4, 3.0, 0.1],
        [-3.7, 2.5, 1.0, 0.7, 0.6, 1.8, -2.0, 0.5, 0.2],
        [4.0, 4.0, 1.5, 10.0, 2.8, 3.5, math.pi * 0.9, 0.0, 0.0],
        [-5.0, -5.0, 0.4, 0.5, 0.5, 1.0, 0.0, 0.0, 0.0],
    ])
    labels = torch.tensor([CLASS_INDEX[n] for n in ("car", "pedestrian", "bus", "traffic_cone")])
    scores = torch.tensor([0.9, 0.6, 0.75, 0.3])
    out = decode_detections(ideal_heads(boxes, labels, scores), GRID, DecodeConfig())
    assert len(out) == 1
    got = out[0]
    order = torch.tensor([0, 2, 1, 3])  # by score
    torch.testing.assert_close(got.boxes, boxes[order], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.scores, scores[order], atol=1e-6, rtol=1e-6)
    assert got.labels.tolist() == labels[order].tolist()
    expected_attr = ["vehicle.moving", "vehicle.stopped", "pedestrian.moving", None]
    assert got.attributes.tolist() == [ATTRIBUTE_INDEX[a] if a else -1 for a in expected_attr]


def test_nms_per_class_radius_semantics_and_threshold():
    """Two pedestrians 0.8 m apart: suppressed when 0.7 is a squared distance (0.64 <= 0.7), kept in metres.
    A car at the same place as a pedestrian is another class and survives; low scores are dropped."""
    boxes = torch.tensor([
        [0.1, 0.1, 1.0, 0.7, 0.7, 1.8, 0.0, 0.0, 0.0],
        [0.9, 0.1, 1.0, 0.7, 0.7, 1.8, 0.0, 0.0, 0.0],
        [0.1, 0.1, 1.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0],
        [-4.0, 3.0, 1.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0],
    ])
    labels = torch.tensor([CLASS_INDEX[n] for n in ("pedestrian", "pedestrian", "car", "car")])
    scores = torch.tensor([0.8, 0.7, 0.5, 0.09])
    heads = ideal_heads(boxes, labels, scores)
    squared = decode_detections(heads, GRID, DecodeConfig(local_maximum=False))[0]
    assert squared.scores.tolist() == pytest.approx([0.8, 0.5])
    metres = decode_detections(heads, GRID, DecodeConfig(nms_distance="metres", local_maximum=False))[0]
    assert metres.scores.tolist() == pytest.approx([0.8, 0.7, 0.5])


def test_max_per_class_and_per_sample():
    xs = torch.arange(8) * 1.5 - 5.5
    boxes = torch.zeros(8, 9)
    boxes[:, 0], boxes[:, 3:6] = xs, 1.0
    labels = torch.full((8,), CLASS_INDEX["car"])
    scores = torch.linspace(0.9, 0.2, 8)
    heads = ideal_heads(boxes, labels, scores)
    assert len(decode_detections(heads, GRID, DecodeConfig())[0].scores) == 8
    capped = decode_detections(heads, GRID, DecodeConfig(max_per_class=3))[0]
    assert capped.scores.tolist() == pytest.approx(scores[:3].tolist())
    assert len(decode_detections(heads, GRID, DecodeConfig(max_per_sample=5))[0].scores) == 5


def test_attribute_head_is_used_when_present():
    boxes = torch.tensor([[1.0, 1.0, 1.0, 1.8, 0.6, 1.7, 0.0, 5.0, 0.0], [-3.0, -3.0, 1.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    labels = torch.tensor([CLASS_INDEX["bicycle"], CLASS_INDEX["car"]])
    attr = torch.tensor([ATTRIBUTE_INDEX["cycle.without_rider"], ATTRIBUTE_INDEX["vehicle.moving"]])
    out = decode_detections(ideal_heads(boxes, labels, torch.tensor([0.9, 0.8]), attr), GRID, DecodeConfig())[0]
    assert out.attributes.tolist() == attr.tolist()


def test_default_attributes_table():
    names = ("car", "car", "bus", "bus", "pedestrian", "pedestrian", "bicycle", "motorcycle", "trailer", "barrier")
    speeds = (1.0, 0.1, 1.0, 0.0, 1.0, 0.1, 0.5, 0.0, 0.0, 3.0)
    labels = torch.tensor([CLASS_INDEX[n] for n in names])
    velocity = torch.stack([torch.tensor(speeds) * 0.6, torch.tensor(speeds) * 0.8], -1)
    expected = ["vehicle.moving", "vehicle.parked", "vehicle.moving", "vehicle.stopped", "pedestrian.moving",
                "pedestrian.standing", "cycle.with_rider", "cycle.without_rider", "vehicle.parked", None]
    assert default_attributes(labels, velocity).tolist() == [ATTRIBUTE_INDEX[a] if a else -1 for a in expected]


def test_attributes_from_logits_respect_the_class():
    logits = torch.zeros(3, 8)
    logits[:, ATTRIBUTE_INDEX["pedestrian.moving"]] = 9.0  # best overall, but valid for pedestrians only
    logits[:, ATTRIBUTE_INDEX["vehicle.stopped"]] = 4.0
    labels = torch.tensor([CLASS_INDEX["pedestrian"], CLASS_INDEX["truck"], CLASS_INDEX["traffic_cone"]])
    assert attributes_from_logits(logits, labels).tolist() == [ATTRIBUTE_INDEX["pedestrian.moving"],
                                                               ATTRIBUTE_INDEX["vehicle.stopped"], -1]


def test_targets_then_decode_give_the_ground_truth_back():
    """build_targets -> heads that are 'certain' exactly at the target peaks -> decode_detections = GT."""
    from ego3rt.train.loss_config import LossConfig
    from ego3rt.train.targets import build_targets

    names = ("car", "truck", "construction_vehicle", "bus", "trailer", "pedestrian", "motorcycle", "bicycle",
             "barrier", "traffic_cone")
    g = torch.Generator().manual_seed(5)
    boxes = torch.zeros(len(names), 9)
    boxes[:, 0] = torch.arange(len(names)) * 1.1 - 5.0  # distinct cells, one box of every class
    boxes[:, 1] = torch.where(torch.arange(len(names)) % 2 == 0, 1.0, -1.0) * (torch.rand(len(names), generator=g) * 5 + 0.5)
    boxes[:, 2:6] = torch.rand(len(names), 4, generator=g) + 0.5
    boxes[:, 6] = torch.rand(len(names), generator=g) * 6 - 3
    boxes[:, 7:9] = torch.rand(len(names), 2, generator=g)
    labels = torch.tensor([CLASS_INDEX[n] for n in names])
    targets = build_targets([boxes], [labels], GRID, LossConfig())
    h, w = GRID.shape
    det = []
    for group, target in zip(TASK_GROUPS, targets):
        n = int(target.mask[0].sum())
        index = target.index[0, :n]
        head = box_coder.paint_code(torch.stack([index % w, index // w], -1), target.code[0, :n], GRID)
        head["heatmap"] = torch.where(target.heatmap == 1, 4.0, LOW)  # sigmoid(4) = 0.982 at every peak
        det.append(head)
    got = decode_detections(det, GRID, DecodeConfig(nms_distance="metres"))[0]
    assert len(got.labels) == len(names)
    order = torch.argsort(got.labels)
    expected = torch.argsort(labels)
    torch.testing.assert_close(got.boxes[order], boxes[expected], atol=1e-5, rtol=1e-5)
    assert got.labels[order].tolist() == labels[expected].tolist()


def test_attribute_validity_and_defaults_agree_with_the_devkit():
    from nuscenes.eval.detection.utils import detection_name_to_rel_attributes

    from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES
    from ego3rt.postprocess.attributes import valid_attributes

    table = valid_attributes()
    labels = torch.arange(len(DETECTION_CLASSES))
    defaults = torch.stack([default_attributes(labels, torch.full((len(labels), 2), v)) for v in (0.0, 5.0)])
    for c, name in enumerate(DETECTION_CLASSES):
        relevant = detection_name_to_rel_attributes(name)
        assert [a for a, ok in zip(ATTRIBUTES, table[c].tolist()) if ok] == relevant, name
        for attr in defaults[:, c].tolist():
            assert (ATTRIBUTES[attr] in relevant) if attr >= 0 else not relevant, name


def test_local_maximum_keeps_one_peak_per_blob_on_a_coarse_grid():
    """3 m cells (tiny preset): circle NMS (<= 2.35 m) cannot merge neighbouring cells of one Gaussian,
    the 3x3 local-maximum option can."""
    from ego3rt.train.loss_config import LossConfig
    from ego3rt.train.targets import build_targets

    grid = BevGrid.square(48.0, 3.0)
    boxes = torch.tensor([[10.0, 5.0, 0.8, 4.5, 2.0, 1.6, 0.3, 1.0, 0.0], [-20.0, 13.0, 0.8, 4.5, 2.0, 1.6, 0.0, 0.0, 0.0]])
    targets = build_targets([boxes], [torch.tensor([0, 0])], grid, LossConfig())
    head = {k: torch.zeros(1, c, *grid.shape) for k, c in box_coder.HEAD_CHANNELS.items()}
    head["heatmap"] = torch.logit(targets[0].heatmap.clamp(1e-6, 1 - 1e-6))  # a perfectly learnt Gaussian
    det = [head] + [{**{k: torch.zeros(1, c, *grid.shape) for k, c in box_coder.HEAD_CHANNELS.items()},
                     "heatmap": torch.full((1, len(g), *grid.shape), LOW)} for g in TASK_GROUPS[1:]]
    assert len(decode_detections(det, grid, DecodeConfig(local_maximum=False))[0].scores) > 2
    peaks = decode_detections(det, grid, DecodeConfig(local_maximum=True))[0]
    assert len(peaks.scores) == 2 and peaks.scores.tolist() == pytest.approx([1.0, 1.0], abs=1e-5)


def test_local_maximum_applies_only_to_the_named_task_groups():
    """local_maximum = ("car",): the car group keeps one box per learnt Gaussian, the barrier+cone group
    (cones in neighbouring cells) keeps every cell of its blob above the score threshold."""
    from ego3rt.train.loss_config import LossConfig
    from ego3rt.train.targets import build_targets

    grid = BevGrid.square(48.0, 3.0)
    car = [10.0, 5.0, 0.8, 4.5, 2.0, 1.6, 0.3, 1.0, 0.0]
    cone = [-20.0, 13.0, 0.3, 0.4, 0.4, 1.0, 0.0, 0.0, 0.0]
    targets = build_targets([torch.tensor([car, cone])], [torch.tensor([CLASS_INDEX["car"], CLASS_INDEX["traffic_cone"]])],
                            grid, LossConfig())
    det = []
    for target in targets:
        head = {k: torch.zeros(1, c, *grid.shape) for k, c in box_coder.HEAD_CHANNELS.items()}
        head["heatmap"] = torch.logit(target.heatmap.clamp(1e-6, 1 - 1e-6))  # a perfectly learnt Gaussian
        det.append(head)
    cone_group = TASK_GROUPS.index(("barrier", "traffic_cone"))
    every = decode_detections(det, grid, DecodeConfig(local_maximum=False))[0]
    named = decode_detections(det, grid, DecodeConfig(local_maximum=("car",)))[0]
    both = decode_detections(det, grid, DecodeConfig(local_maximum=("car", "barrier+traffic_cone")))[0]
    cars, cones = CLASS_INDEX["car"], CLASS_INDEX["traffic_cone"]
    assert (every.labels == cars).sum() > 1 and (every.labels == cones).sum() > 1
    assert (named.labels == cars).sum() == 1 and (named.labels == cones).sum() == (every.labels == cones).sum()
    assert (both.labels == cars).sum() == 1 and (both.labels == cones).sum() == 1
    assert DecodeConfig(local_maximum=("car",)).peaks_only(TASK_GROUPS[cone_group]) is False
    assert DecodeConfig(local_maximum=()).peaks_only(("car",)) is False


def test_an_unknown_task_group_for_local_maximum_is_refused_with_the_closest_name():
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError

    with pytest.raises(UserError, match=r"eval.decode.local_maximum.*'cars'.*did you mean 'car'"):
        load_run_config("tiny", ["eval.decode.local_maximum=[cars]"])
    with pytest.raises(UserError, match=r"eval.decode.local_maximum"):
        load_run_config("tiny", ["eval.decode.local_maximum=3"])
