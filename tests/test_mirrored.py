"""Mirrored passes of the heads (ego3rt.eval.mirrored): outputs read from a mirrored BEV map back exactly."""

from __future__ import annotations

import math

import pytest
import torch

from ego3rt.config import load_run_config
from ego3rt.eval.mirrored import MirroredPass, check_symmetric, unmirror_task
from ego3rt.geometry.grid import BevGrid
from ego3rt.postprocess.decode import decode_detections
from ego3rt.train.augment import aug_from_bev_matrix, augment_boxes
from ego3rt.train.loss_config import LossConfig
from ego3rt.train.oracle import distinct_scores, oracle_heads

GRID = BevGrid.square(12.0, 0.6)


def _boxes(count: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Boxes of every class well inside GRID, with headings all round and velocities."""
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(count, 6, generator=g)
    boxes = torch.zeros(count, 9)
    boxes[:, 0], boxes[:, 1] = (u[:, 0] - 0.5) * 20, (u[:, 1] - 0.5) * 20
    boxes[:, 2], boxes[:, 3:6] = 0.8, torch.tensor([4.0, 1.8, 1.5])
    boxes[:, 6] = (u[:, 2] * 2 - 1) * math.pi
    boxes[:, 7], boxes[:, 8] = (u[:, 3] - 0.5) * 10, (u[:, 4] - 0.5) * 10
    labels = (u[:, 5] * 10).long().clamp(max=9)
    return boxes, labels


def _mirror(which: str) -> torch.Tensor:
    no, yes = torch.tensor([False]), torch.tensor([True])
    return aug_from_bev_matrix(torch.zeros(1), torch.ones(1), yes if which == "x" else no, yes if which == "y" else no)[0]


@pytest.mark.parametrize("mirror", ["x", "y"])
def test_heads_of_mirrored_boxes_map_back_to_the_boxes(mirror):
    """The oracle heads of the mirrored boxes, mapped back, decode to the original boxes and scores."""
    boxes, labels = _boxes(40)
    scores = distinct_scores(len(boxes))
    decode = load_run_config("main").eval.decode
    mirrored = augment_boxes(boxes, _mirror(mirror))
    assert not torch.allclose(mirrored[:, :2], boxes[:, :2])  # the mirror moved them
    heads = oracle_heads(mirrored, labels, scores, GRID, LossConfig())
    back = [unmirror_task(task, mirror) for task in heads]
    want = decode_detections(oracle_heads(boxes, labels, scores, GRID, LossConfig()), GRID, decode)[0]
    got = decode_detections(back, GRID, decode)[0]
    assert len(got.scores) == len(want.scores) > 30
    torch.testing.assert_close(got.scores, want.scores)
    torch.testing.assert_close(got.labels, want.labels)
    torch.testing.assert_close(got.boxes, want.boxes, atol=1e-4, rtol=1e-4)


def test_unmirrored_none_is_the_identity_and_heatmaps_only_flip():
    boxes, labels = _boxes(10, seed=1)
    task = oracle_heads(boxes, labels, distinct_scores(10), GRID, LossConfig())[0]
    assert all(torch.equal(a, b) for a, b in zip(unmirror_task(task, "none").values(), task.values()))
    back = unmirror_task(task, "x")
    torch.testing.assert_close(back["heatmap"], task["heatmap"].flip(-1))
    torch.testing.assert_close(back["dim"], task["dim"].flip(-1))
    torch.testing.assert_close(back["rot"][:, 0], task["rot"][:, 0].flip(-1))  # sin kept under x
    torch.testing.assert_close(back["rot"][:, 1], -task["rot"][:, 1].flip(-1))  # cos negated


def test_a_grid_off_centre_is_refused_by_name():
    with pytest.raises(ValueError, match=r"grid.det: expected a grid symmetric about the ego .* got x \[-10.0, 20.0\]"):
        check_symmetric(BevGrid(-10.0, 20.0, -15.0, 15.0, 1.5), "grid.det")


def test_mirrored_pass_of_a_model_runs_its_heads_on_the_flipped_bev():
    """MirroredPass("x") equals the model's heads run on bev.flip(-1), mapped back; "none" is the model."""
    from tests.test_model import tiny, two_samples

    model = tiny().eval()
    images, cameras = two_samples()
    with torch.no_grad():
        out = model(images, cameras)
        same = MirroredPass(model, "none")(images, cameras)
        got = MirroredPass(model, "x")(images, cameras)
        heads = model.det_head(model.bev_encoder(out.bev.flip(-1)))
    torch.testing.assert_close(same.det[0]["heatmap"], out.det[0]["heatmap"])
    want = unmirror_task({k: v.float() for k, v in heads[0].items()}, "x")
    for name in want:
        torch.testing.assert_close(got.det[0][name], want[name])
    torch.testing.assert_close(got.seg, model.seg_head(model.bev_encoder(out.bev.flip(-1))).float().flip(-1))
    with pytest.raises(ValueError, match="mirror: expected one of none, x, y, got 'z'"):
        MirroredPass(model, "z")
