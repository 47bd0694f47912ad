"""Gaussian focal, L1 box, attribute and map BCE losses against hand values and slow references."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from ego3rt.classes import CLASS_INDEX, MAP_CLASSES, TASK_GROUPS
from ego3rt.geometry.grid import BevGrid
from ego3rt.postprocess import box_coder
from ego3rt.train.loss_config import LossConfig
from ego3rt.train.losses import DetectionLoss, SegmentationLoss, gaussian_focal_loss, group_name
from ego3rt.train.targets import build_targets

GRID = BevGrid(-4.8, 4.8, -4.8, 4.8, 0.6)  # 16 x 16


def slow_focal(logits: torch.Tensor, target: torch.Tensor, alpha: float, gamma: float) -> float:
    total = 0.0
    for x, y in zip(logits.flatten().tolist(), target.flatten().tolist()):
        p = min(max(1 / (1 + math.exp(-x)), 1e-4), 1 - 1e-4)
        total += -((1 - p) ** alpha) * math.log(p) if y == 1 else -((1 - y) ** gamma) * p**alpha * math.log(1 - p)
    return total


def head_maps(b: int, n_cls: int, attr: bool = False, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    h, w = GRID.shape
    shapes = {"heatmap": n_cls, "reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2} | ({"attr": 8} if attr else {})
    return {k: torch.randn(b, c, h, w, generator=g).requires_grad_() for k, c in shapes.items()}


def sample_batch():
    boxes = [
        torch.tensor([[1.0, -2.0, 0.8, 4.5, 1.9, 1.6, 0.4, 3.0, float("nan")],
                      [-3.0, 2.5, 1.0, 0.7, 0.7, 1.8, -2.0, 0.5, 0.2]]),
        torch.tensor([[0.3, 0.3, 1.5, 10.0, 2.8, 3.5, 1.0, 0.0, 0.0],
                      [-2.0, -3.1, 0.7, 4.0, 2.0, 1.5, 3.0, -1.0, 2.0]]),
    ]
    labels = [torch.tensor([CLASS_INDEX["car"], CLASS_INDEX["pedestrian"]]),
              torch.tensor([CLASS_INDEX["bus"], CLASS_INDEX["car"]])]
    attributes = [torch.tensor([6, 0]), torch.tensor([-1, 5])]
    return boxes, labels, attributes


def test_focal_hand_values():
    # p = 0.5 at a peak: -(0.5)^2 log 0.5; at target 0.5: -(0.5)^4 (0.5)^2 log 0.5
    assert gaussian_focal_loss(torch.zeros(1, 1, 1, 1), torch.ones(1, 1, 1, 1)).item() == pytest.approx(0.25 * math.log(2))
    assert gaussian_focal_loss(torch.zeros(1, 1, 1, 1), torch.full((1, 1, 1, 1), 0.5)).item() == pytest.approx(
        0.0625 * 0.25 * math.log(2))


def test_focal_matches_slow_reference_and_clamps():
    boxes, labels, _ = sample_batch()
    target = build_targets(boxes, labels, GRID, LossConfig())[0].heatmap
    logits = torch.randn(target.shape, generator=torch.Generator().manual_seed(2)) * 4
    logits[0, 0, 0, 0] = 30.0  # clamped at 1 - 1e-4: finite loss
    got = gaussian_focal_loss(logits, target, 2.0, 4.0).item()
    assert got == pytest.approx(slow_focal(logits, target, 2.0, 4.0), rel=1e-5)


def test_detection_loss_hand_checked_box_term():
    """All-zero regression maps: box loss = 0.25 * sum_c w_c |code_c| / (objects + 1e-4), NaN targets skipped."""
    boxes, labels, attributes = sample_batch()
    cfg = LossConfig()
    targets = build_targets(boxes, labels, GRID, cfg, attributes)
    det = [{k: torch.zeros_like(v) for k, v in head_maps(2, len(g)).items()} for g in TASK_GROUPS]
    losses = DetectionLoss(cfg)(det, targets)
    _, code0, _ = box_coder.encode(boxes[0][:1], GRID)
    _, code1, _ = box_coder.encode(boxes[1][1:], GRID)
    weights = torch.tensor(cfg.code_weights)
    expected = 0.25 * ((code0[0, :9].abs() * weights[:9]).sum() + (code1[0].abs() * weights).sum()) / (2 + 1e-4)
    assert losses["det.car.box"].item() == pytest.approx(expected.item(), rel=1e-5)
    assert torch.isfinite(losses["det.total"])
    assert losses["det.total"].item() == pytest.approx(sum(v.item() for k, v in losses.items() if k != "det.total"), rel=1e-6)
    assert losses["det.truck+construction_vehicle.box"].item() == 0.0  # no trucks


def test_perfect_regression_gives_zero_box_loss_and_focal_is_normalised_by_positives():
    boxes, labels, attributes = sample_batch()
    cfg = LossConfig()
    targets = build_targets(boxes, labels, GRID, cfg, attributes)
    det = []
    for group, target in zip(TASK_GROUPS, targets):
        head = head_maps(2, len(group))
        dense = {k: torch.zeros_like(v) for k, v in head.items()}
        for b in range(2):
            n = int(target.mask[b].sum())
            index = target.index[b, :n]
            cells = torch.stack([index % GRID.shape[1], index // GRID.shape[1]], -1)
            for k, v in box_coder.paint_code(cells, target.code[b, :n], GRID).items():
                dense[k][b] = v[0]
        dense["heatmap"] = head["heatmap"].detach()
        det.append(dense)
    losses = DetectionLoss(cfg)(det, targets)
    for group in TASK_GROUPS:
        assert losses[f"det.{group_name(group)}.box"].item() == pytest.approx(0.0, abs=1e-6)
    focal = gaussian_focal_loss(det[0]["heatmap"], targets[0].heatmap)
    assert losses["det.car.heatmap"].item() == pytest.approx(focal.item() / 2, rel=1e-6)  # two cars


def test_gradients_reach_every_head_map():
    boxes, labels, attributes = sample_batch()
    targets = build_targets(boxes, labels, GRID, LossConfig(), attributes)
    det = [head_maps(2, len(g), attr=True, seed=i) for i, g in enumerate(TASK_GROUPS)]
    losses = DetectionLoss(LossConfig())(det, targets)
    losses["det.total"].backward()
    car = det[0]
    ix, iy = box_coder.encode(boxes[0][:1], GRID)[0][0].tolist()
    for name, tensor in car.items():
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all(), name
        assert tensor.grad[0, :, iy, ix].abs().sum() > 0, name
    # the car's vy target is NaN: no gradient into that channel, vx does get one
    assert car["vel"].grad[0, 1, iy, ix] == 0 and car["vel"].grad[0, 0, iy, ix] != 0
    assert "det.car.attr" in losses and losses["det.barrier+traffic_cone.attr"].item() == 0.0


def test_attribute_loss_is_cross_entropy_at_centres():
    boxes, labels, attributes = sample_batch()
    cfg = LossConfig(attribute_weight=1.0)
    targets = build_targets(boxes, labels, GRID, cfg, attributes)
    det = [head_maps(2, len(g), attr=True, seed=i) for i, g in enumerate(TASK_GROUPS)]
    losses = DetectionLoss(cfg)(det, targets)
    (ix0, iy0), (ix1, iy1) = box_coder.encode(torch.cat([boxes[0][:1], boxes[1][1:]]), GRID)[0].tolist()
    logits = torch.stack([det[0]["attr"][0, :, iy0, ix0], det[0]["attr"][1, :, iy1, ix1]])
    expected = F.cross_entropy(logits, torch.tensor([6, 5]))
    assert losses["det.car.attr"].item() == pytest.approx(expected.item(), rel=1e-6)


def test_segmentation_loss_per_class_weights_and_valid_mask():
    g = torch.Generator().manual_seed(0)
    seg = torch.randn(2, 5, 6, 7, generator=g)
    maps = (torch.rand(2, 5, 6, 7, generator=g) > 0.5).float()
    weights = (1.0, 2.0, 0.5, 1.0, 3.0)
    losses = SegmentationLoss(LossConfig(seg_weights=weights))(seg, maps)
    for c, name in enumerate(MAP_CLASSES):
        expected = weights[c] * F.binary_cross_entropy(torch.sigmoid(seg[:, c]), maps[:, c])
        assert losses[f"seg.{name}"].item() == pytest.approx(expected.item(), rel=1e-5)
    valid = torch.zeros(2, 1, 6, 7)
    valid[:, :, :3] = 1
    masked = SegmentationLoss(LossConfig())(seg, maps, valid)
    expected = F.binary_cross_entropy(torch.sigmoid(seg[:, 0, :3]), maps[:, 0, :3])
    assert masked["seg.drivable_area"].item() == pytest.approx(expected.item(), rel=1e-5)
    with pytest.raises(ValueError, match="seg, maps"):
        SegmentationLoss(LossConfig())(seg, maps[:, :4])


STEPS, LR = 80, 0.3


@pytest.fixture
def one_thread():
    """Tiny tensors: intra-op threads only add synchronisation (10x slower on a loaded 2-core machine)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_minimising_the_loss_over_free_head_maps_decodes_to_the_ground_truth(one_thread):
    """Free per-cell parameters trained by DetectionLoss alone end up saying the GT boxes to the decoder."""
    from ego3rt.postprocess.decode import decode_detections
    from ego3rt.train.loss_config import DecodeConfig

    boxes, labels, attributes = sample_batch()
    boxes = [b.nan_to_num(0.0) for b in boxes]
    cfg = LossConfig()
    targets = build_targets(boxes, labels, GRID, cfg, attributes)
    torch.manual_seed(0)
    det = [{k: (v.detach() * 0.01).requires_grad_() for k, v in head_maps(2, len(g), attr=True, seed=i).items()}
           for i, g in enumerate(TASK_GROUPS)]
    for head in det:
        head["heatmap"].data.fill_(-2.19)
    optimiser = torch.optim.Adam([t for head in det for t in head.values()], lr=LR)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, lambda step: 1 - step / STEPS)  # L1 needs a decaying lr
    for _ in range(STEPS):
        optimiser.zero_grad()
        DetectionLoss(cfg)(det, targets)["det.total"].backward()
        optimiser.step()
        schedule.step()
    decoded = decode_detections([{k: v.detach() for k, v in h.items()} for h in det], GRID, DecodeConfig())
    for b in range(2):
        got = decoded[b]
        assert sorted(got.labels.tolist()) == sorted(labels[b].tolist())
        for box, label, attr in zip(boxes[b], labels[b], attributes[b]):
            match = (got.labels == label).nonzero().flatten()
            assert len(match) == 1
            torch.testing.assert_close(got.boxes[match[0]], box, atol=0.05, rtol=0.02)
            if attr >= 0:
                assert got.attributes[match[0]].item() == attr


def test_segmentation_positive_weights_scale_the_positive_pixels_only():
    g = torch.Generator().manual_seed(1)
    seg = torch.randn(2, 5, 6, 7, generator=g)
    maps = (torch.rand(2, 5, 6, 7, generator=g) > 0.7).float()
    pos = (1.0, 3.0, 2.0, 1.0, 5.0)
    losses = SegmentationLoss(LossConfig(seg_pos_weights=pos))(seg, maps)
    for c, name in enumerate(MAP_CLASSES):
        p, t = torch.sigmoid(seg[:, c]), maps[:, c]
        expected = -(pos[c] * t * torch.log(p) + (1 - t) * torch.log(1 - p)).mean()  # the BCE, positives x pos[c]
        assert losses[f"seg.{name}"].item() == pytest.approx(expected.item(), rel=1e-5)
    with pytest.raises(ValueError, match=r"train.loss.seg_pos_weights: expected 5 non-negative numbers"):
        LossConfig(seg_pos_weights=(1.0, 2.0))


def test_positive_weight_w_moves_the_half_probability_to_a_positive_rate_of_one_over_one_plus_w():
    """The minimiser of the weighted BCE has odds w x the positive rate's odds, so a pixel whose positive rate
    is p crosses the 0.5 threshold at p = 1 / (1 + w): what the tiny preset's seg_pos_weights rely on."""
    positives = torch.tensor([12, 10, 30, 30, 20])  # of each class's 100 pixels
    rate = positives / 100
    pos = (9.0, 5.7, 3.0, 1.0, 2.3)
    maps = (torch.arange(100)[None, None, :] < positives[None, :, None]).float()[..., None]  # 1 5 100 1
    logit = torch.zeros(5, requires_grad=True)  # one free logit per class, shared by its pixels
    optimiser = torch.optim.LBFGS([logit], lr=1.0, max_iter=200, tolerance_grad=1e-10, tolerance_change=1e-12)
    loss_of = SegmentationLoss(LossConfig(seg_pos_weights=pos))

    def closure():
        optimiser.zero_grad()
        loss = loss_of(logit[None, :, None, None].expand_as(maps), maps)["seg.total"]
        loss.backward()
        return loss

    optimiser.step(closure)
    w = torch.tensor(pos)
    expected = w * rate / (w * rate + 1 - rate)
    torch.testing.assert_close(torch.sigmoid(logit.detach()), expected, atol=1e-4, rtol=0)
    # so the probability is above 0.5 exactly where the positive rate is above 1 / (1 + w)
    assert (torch.sigmoid(logit.detach()) > 0.5).tolist() == (rate > 1 / (1 + w)).tolist()


def test_regression_window_adds_its_cells_by_their_weights_and_counts_objects_only():
    """box = 0.25 * sum over slots of weight * sum_c w_c |pred - code| / #objects, with the window's slots in."""
    boxes, labels, attributes = sample_batch()
    cfg = LossConfig(regression_radius=1)
    targets = build_targets(boxes, labels, GRID, cfg, attributes)
    det = [{k: torch.zeros_like(v) for k, v in head_maps(2, len(g)).items()} for g in TASK_GROUPS]
    losses = DetectionLoss(cfg)(det, targets)
    car = targets[0]
    weights = torch.tensor(cfg.code_weights)
    expected = 0.0
    for b in range(2):
        for s in range(int(car.mask[b].sum())):
            finite = car.code_valid[b, s].float()
            expected += car.weight[b, s].item() * (car.code[b, s].abs() * weights * finite).sum().item()
    assert int(car.mask.sum()) > 2 and int(car.centre.sum()) == 2
    assert losses["det.car.box"].item() == pytest.approx(0.25 * expected / (2 + 1e-4), rel=1e-5)
