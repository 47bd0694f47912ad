"""BEV augmentation: features warped with warp_bev and boxes transformed together light the same cells."""

from __future__ import annotations

import math

import pytest
import torch

from ego3rt.geometry.grid import BevGrid, warp_bev
from ego3rt.train.augment import BevAugmentation, aug_from_bev_matrix, augment_boxes, augment_maps, draw_bev_from_aug
from ego3rt.train.loss_config import AugmentConfig

GRID = BevGrid.square(20.0, 0.4)  # 100 x 100
MARGIN = 2 * GRID.resolution  # cells this far inside / outside a footprint must be lit / dark after the warp


def paint(boxes: torch.Tensor, grid: BevGrid, margin: float = 0.0) -> torch.Tensor:
    """(H, W) bool: cells whose centre lies in the FRONT half of a box footprint (shrunk by ``margin``,
    grown if negative), or in the front half of that box moved by its velocity for one second.
    The front half makes a heading error visible, the moved copy a velocity error."""
    centres = grid.cell_centres()  # h w 2
    lit = torch.zeros(grid.shape, dtype=torch.bool)
    for box in boxes:
        heading = torch.stack([torch.cos(box[6]), torch.sin(box[6])])
        across = torch.stack([-heading[1], heading[0]])
        for centre in (box[:2], box[:2] + box[7:9]):
            d = centres - centre
            along, side = d @ heading, d @ across
            lit |= (along >= margin) & (along <= box[3] / 2 - margin) & (side.abs() <= box[4] / 2 - margin)
    return lit


def same_cells(warped: torch.Tensor, boxes_aug: torch.Tensor, grid: BevGrid) -> bool:
    """warped (H, W) features agree with the footprint of the transformed boxes away from its edges."""
    inner, outer = paint(boxes_aug, grid, MARGIN), paint(boxes_aug, grid, -MARGIN)
    assert inner.sum() >= 10  # the check is not vacuous
    return bool((warped[inner] > 0.5).all() and (warped[~outer] < 0.5).all())


def scene(seed: int) -> torch.Tensor:
    """Boxes of 6 m x 4 m within 8 m of the ego, moving up to 3 m/s (all stays inside the grid)."""
    g = torch.Generator().manual_seed(seed)
    n = 4
    angle = torch.rand(n, generator=g) * 2 * math.pi
    radius = 2 + torch.rand(n, generator=g) * 6
    boxes = torch.zeros(n, 9)
    boxes[:, 0], boxes[:, 1] = radius * torch.cos(angle), radius * torch.sin(angle)
    boxes[:, 2], boxes[:, 3:6] = 0.8, torch.tensor([6.0, 4.0, 1.6])
    boxes[:, 6] = (torch.rand(n, generator=g) * 2 - 1) * math.pi
    boxes[:, 7:9] = (torch.rand(n, 2, generator=g) * 2 - 1) * 3
    return boxes


def test_features_and_boxes_stay_on_the_same_cells():
    cfg = AugmentConfig(scheme="independent", rotate_prob=1.0, scale_prob=1.0)  # flips at 0.5 each
    scenes = [scene(s) for s in range(8)]
    features = torch.stack([paint(b, GRID) for b in scenes])[:, None].float()  # b 1 h w
    aug = BevAugmentation.draw(len(scenes), cfg, torch.Generator().manual_seed(7))
    warped = warp_bev(features, aug.bev_from_aug, GRID)[:, 0]
    moved = aug.boxes(scenes)
    flips = torch.linalg.det(aug.bev_from_aug[:, :2, :2]) < 0
    assert flips.any() and (~flips).any()  # both cases are exercised
    for b in range(len(scenes)):
        assert same_cells(warped[b], moved[b], GRID), f"sample {b}"
        # negative controls (a mirror composed with a rotation is its own inverse, hence the split):
        # unmirrored transforms must fail with the inverse, mirrored ones with a heading left unmirrored
        a = aug.aug_from_bev[b]
        theta = torch.atan2(a[1, 0], a[0, 0])
        if flips[b]:
            unmirrored = moved[b].clone()
            unmirrored[:, 6] = scenes[b][:, 6] + theta
            assert not same_cells(warped[b], unmirrored, GRID)
        elif torch.sin(theta).abs() > math.sin(math.radians(5)):  # inverse = rotation by -theta
            assert not same_cells(warped[b], augment_boxes(scenes[b], aug.bev_from_aug[b]), GRID)


def test_the_authors_inconsistent_scale_would_be_caught():
    """Features resampled by bev_from_aug = 1.05 I shrink objects by 1/1.05; boxes must shrink too."""
    boxes = torch.tensor([[17.0, 0.0, 0.8, 6.0, 4.0, 1.6, math.pi / 2, 0.0, 0.0]])
    bev_from_aug = torch.diag(torch.tensor([1.05, 1.05, 1.0]))
    warped = warp_bev(paint(boxes, GRID)[None, None].float(), bev_from_aug[None], GRID)[0, 0]
    assert same_cells(warped, augment_boxes(boxes, torch.linalg.inv(bev_from_aug)), GRID)
    grown = boxes.clone()
    grown[:, [0, 1, 3, 4]] *= 1.05  # what the released code does to the boxes
    assert not same_cells(warped, grown, GRID)


def test_map_targets_follow_the_features():
    grid = BevGrid.square(20.0, 0.4)
    boxes = scene(3)
    maps = paint(boxes, grid)[None, None].expand(2, 5, -1, -1).float()
    aug = BevAugmentation.draw(2, AugmentConfig(scheme="independent", rotate_prob=1.0, scale_prob=1.0), torch.Generator().manual_seed(1))
    out, valid = aug.maps(maps, grid)
    assert set(out.unique().tolist()) <= {0.0, 1.0} and valid.shape == (2, 1) + grid.shape
    for b, moved in enumerate(aug.boxes([boxes, boxes])):
        for c in range(5):
            assert same_cells(out[b, c], moved, grid)
    rotated = torch.linalg.inv(aug_from_bev_matrix(torch.tensor([0.35]), torch.ones(1), torch.zeros(1), torch.zeros(1)))
    _, valid = augment_maps(maps[:1], rotated, grid)
    assert valid[0, 0, 0, 0] == 0 and valid[0, 0, 50, 50] == 1  # the corner came from outside the map


def test_box_transform_hand_values():
    box = torch.tensor([[2.0, 1.0, 0.8, 4.0, 2.0, 1.5, 0.3, 1.0, float("nan")]])
    flip_y = aug_from_bev_matrix(torch.zeros(1), torch.ones(1), torch.zeros(1), torch.ones(1))[0]
    out = augment_boxes(box, flip_y)[0]
    assert out[:7].tolist() == pytest.approx([2.0, -1.0, 0.8, 4.0, 2.0, 1.5, -0.3])
    assert math.isnan(out[7].item()) and math.isnan(out[8].item())  # an unknown velocity stays unknown
    flip_x = aug_from_bev_matrix(torch.zeros(1), torch.ones(1), torch.ones(1), torch.zeros(1))[0]
    box[0, 8] = 0.5
    out = augment_boxes(box, flip_x)[0]
    assert out[[0, 1, 6, 7, 8]].tolist() == pytest.approx([-2.0, 1.0, math.pi - 0.3, -1.0, 0.5])
    turn = aug_from_bev_matrix(torch.tensor([math.pi / 2]), torch.tensor([1.05]), torch.zeros(1), torch.zeros(1))[0]
    out = augment_boxes(box, turn)[0]
    assert out.tolist() == pytest.approx([-1.05, 2.1, 0.8, 4.2, 2.1, 1.5, 0.3 + math.pi / 2, -0.525, 1.05], abs=1e-6)
    assert augment_boxes(box, turn, scale_height=True)[0, [2, 5]].tolist() == pytest.approx([0.84, 1.575])


def test_draws_are_seeded_bounded_and_switchable():
    cfg = AugmentConfig()
    a = draw_bev_from_aug(2000, cfg, torch.Generator().manual_seed(0))
    assert torch.equal(a, draw_bev_from_aug(2000, cfg, torch.Generator().manual_seed(0)))
    linear = torch.linalg.inv(a.double())[:, :2, :2]  # aug_from_bev
    scale = torch.linalg.det(linear).abs().sqrt()
    assert scale.min() >= 0.95 - 1e-6 and scale.max() <= 1.05 + 1e-6
    assert 0.4 < (scale - 1).abs().gt(1e-6).float().mean() < 0.6  # p = 0.5 (float32 round-off below 1e-6)
    mirrored = torch.linalg.det(linear) < 0
    heading = linear[:, :, 0] * torch.where(mirrored, -1.0, 1.0).double()[:, None]  # undo one mirror
    angle = torch.atan2(heading[:, 1], heading[:, 0]).abs()
    angle = torch.minimum(angle, math.pi - angle)  # a mirror of x turns theta into pi - theta
    assert angle.max() <= math.radians(22.5) + 1e-6
    identity = torch.eye(3).expand(5, 3, 3)
    assert torch.equal(draw_bev_from_aug(5, AugmentConfig(enabled=False)), identity)
    zero = AugmentConfig(scheme="independent", rotate_prob=0.0, scale_prob=0.0, flip_x_prob=0.0, flip_y_prob=0.0)
    assert torch.equal(draw_bev_from_aug(5, zero), identity)


def test_draws_follow_the_authors_scheme_and_the_independent_one():
    """Over many draws: authors - rotation and scale together half the time, one mirror (x or y,
    never both) half the time; independent - each of the four by its own probability."""
    from ego3rt.train.augment import draw_decisions

    n = 40_000
    rotate, scale, fx, fy, _ = draw_decisions(n, AugmentConfig(), torch.Generator().manual_seed(0))
    assert torch.equal(rotate, scale)
    fractions = {"neither": (~fx & ~fy).float().mean(), "x only": (fx & ~fy).float().mean(),
                 "y only": (~fx & fy).float().mean(), "both": (fx & fy).float().mean(), "rotate+scale": rotate.float().mean()}
    expected = {"neither": 0.5, "x only": 0.25, "y only": 0.25, "both": 0.0, "rotate+scale": 0.5}
    for key, value in expected.items():
        assert abs(float(fractions[key]) - value) < 0.01, (key, fractions)
    # the matrices agree: exactly the mirrored samples have det < 0, and scales are 1 without rotation
    bev_from_aug = draw_bev_from_aug(n, AugmentConfig(), torch.Generator().manual_seed(0)).double()
    det = torch.linalg.det(bev_from_aug[:, :2, :2])
    assert torch.equal(det < 0, fx | fy)
    assert torch.allclose(det.abs()[~rotate], torch.ones(int((~rotate).sum()), dtype=torch.float64))

    rotate, scale, fx, fy, _ = draw_decisions(n, AugmentConfig(scheme="independent", flip_x_prob=0.5, flip_y_prob=0.5),
                                              torch.Generator().manual_seed(1))
    assert abs(float((fx & fy).float().mean()) - 0.25) < 0.01  # a quarter turned by 180 degrees
    assert abs(float((rotate & scale).float().mean()) - 0.25) < 0.01
    never = draw_decisions(8, AugmentConfig(enabled=False))
    assert not any(t.any() for t in never[:4])


@pytest.mark.parametrize("key, value, message", [
    ("flip_prob", 1.5, r"train.augment.flip_prob: expected a probability in \[0, 1\], got 1.5"),
    ("scale_range", (1.1, 0.9), r"train.augment.scale_range: expected 0 < low <= high, got \[1.1, 0.9\]"),
    ("max_rotation_deg", -5.0, "train.augment.max_rotation_deg: expected 0..180, got -5.0"),
])
def test_inconsistent_settings_name_the_key(key, value, message):
    with pytest.raises(ValueError, match=message):
        AugmentConfig(**{key: value})
