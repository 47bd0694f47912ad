"""Config values that cannot work are refused when the config loads, naming the key: "config key 'k': expected ..., got ..."."""

from __future__ import annotations

import pytest

from ego3rt.config import load_run_config
from ego3rt.errors import UserError

RADII = ("a number of cells >= 0, or one per task group (car, truck+construction_vehicle, bus+trailer, pedestrian, "
         "motorcycle+bicycle, barrier+traffic_cone)")
BAD = [
    ("model.image_encoder.heads=3", "model.image_encoder.heads", "a divisor of model.embed_dim = 64, got 3"),
    ("model.decoder.self_heads=5", "model.decoder.self_heads", "a divisor of model.embed_dim = 64, got 5"),
    ("model.decoder.mvaa_heads=6", "model.decoder.mvaa_heads", "a divisor of model.embed_dim = 64, got 6"),
    ("model.decoder.num_layers=0", "model.decoder.num_layers", "a positive integer, got 0"),
    ("model.image_encoder.dropout=1.5", "model.image_encoder.dropout", "a number in [0, 1), got 1.5"),
    ("model.decoder.dropout=1", "model.decoder.dropout", "a number in [0, 1), got 1.0"),
    ("model.decoder.offset_scale=0", "model.decoder.offset_scale", "a number in (0, inf), got 0.0"),
    ("model.decoder.offset_scale=.inf", "model.decoder.offset_scale", "a finite number, got inf"),
    ("model.embed_dim=48", "model.embed_dim", "a positive multiple of 32, got 48"),
    ("model.heads.seg_channels=0", "model.heads.seg_channels", "a positive integer, got 0"),
    ("model.backbone.frozen_stages=5", "model.backbone.frozen_stages", "-1 (none) .. 4, got 5"),
    ("model.backbone.out_indices=[4, 2]", "model.backbone.out_indices", "increasing stage numbers, got [4, 2]"),
    ("model.decoder.max_views=3", "model.decoder.max_views", "at least the 6 cameras of data.cameras, got 3"),
    ("model.eyes.height=.nan", "model.eyes.height", "a finite number, got nan"),
    ("model.eyes.heights=[0, 0.8, 1.6]", "model.eyes.heights", "at most model.decoder.mvaa_points = 2 heights (one per sampling point), got 3"),
    ("model.eyes.heights=[0, .inf]", "model.eyes.heights[1]", "a finite number, got inf"),
    ("model.eyes.pillar=apart", "model.eyes.pillar", "'sum' without model.eyes.heights ('apart' keeps the heights apart), got 'apart'"),
    ("model.eyes.pillar=side", "model.eyes.pillar", "one of 'sum', 'apart', got 'side'"),
    ("train.weight_decay=-1", "train.weight_decay", "a number >= 0, got -1.0"),
    ("train.grad_clip=-3", "train.grad_clip", "a number >= 0, got -3.0"),
    ("train.lr=inf", "train.lr", "a finite number, got inf"),
    ("train.lr=0", "train.lr", "a number > 0, got 0.0"),
    ("train.min_lr=1", "train.min_lr", "a number in [0, 0.001], got 1.0"),
    ("train.backbone_lr_mult=-0.1", "train.backbone_lr_mult", "a number >= 0, got -0.1"),
    ("train.seed=-1", "train.seed", "an integer >= 0, got -1"),
    ("train.epochs=-0.5", "train.epochs", "a finite number >= 0, got -0.5"),
    ("train.epochs=nan", "train.epochs", "a finite number, got nan"),
    ("train.workers=-2", "train.workers", "an integer >= -1, got -2"),
    ("train.loss.seg_weights=[1, 1, -1, 1, 1]", "train.loss.seg_weights", ""),  # LossConfig words its own range
    ("train.loss.min_radius=-1", "train.loss.min_radius", f"{RADII}, got -1"),
    ("train.loss.min_radius=[1, 2]", "train.loss.min_radius", f"{RADII}, got [1, 2]"),
    ("train.loss.min_radius=[1, 2, 2, 2, 2, -1]", "train.loss.min_radius", f"{RADII}, got [1, 2, 2, 2, 2, -1]"),
    ("train.loss.min_radius=1.5", "train.loss.min_radius", "int or tuple, got 1.5"),
    ("train.loss.regression_radius=-1", "train.loss.regression_radius", "a number of cells 0..3, got -1"),
    ("train.loss.regression_radius=4", "train.loss.regression_radius", "a number of cells 0..3, got 4"),
    ("train.loss.regression_radius=1.5", "train.loss.regression_radius", "an integer, got 1.5"),
    ("eval.batch_size=0", "eval.batch_size", "a positive integer, got 0"),
    ("eval.max_boxes_per_sample=501", "eval.max_boxes_per_sample", "at most 500"),
    ("eval.seg_threshold=0", "eval.seg_threshold", "a number in (0, 1), got 0.0"),
    ("eval.decode.score_threshold=-0.5", "eval.decode.score_threshold", "a number in [0, 1), got -0.5"),
    ("data.cameras=[CAM_FRONT, CAM_FRONT]", "data.cameras", "distinct camera channels"),
    ("data.contrast=1.5", "data.contrast", "a number in [0, 1], got 1.5"),
    ("data.index_workers=-2", "data.index_workers", "an integer >= 0, got -2"),
    ("data.min_train_visibility=5", "data.min_train_visibility", "a number in [0, 4], got 5"),
    ("data.resize_jitter=[1.2, 0.9]", "data.resize_jitter", "(low, high) with 0 < low <= high, got [1.2, 0.9]"),
    ("data.resize_jitter=[0, 1.1]", "data.resize_jitter", "(low, high) with 0 < low <= high, got [0.0, 1.1]"),
]


def test_heights_apart_need_points_in_multiples_of_the_heights() -> None:
    with pytest.raises(UserError) as info:
        load_run_config("tiny", ["model.eyes.heights=[0, 0.5, 1.0]", "model.decoder.mvaa_points=4", "model.eyes.pillar=apart"])
    assert str(info.value) == ("config key 'model.decoder.mvaa_points': expected a multiple of the 3 heights kept apart "
                               "(model.eyes.pillar 'apart'), got 4")
    load_run_config("tiny", ["model.eyes.heights=[0, 0.5, 1.0]", "model.decoder.mvaa_points=4"])  # summed: any count


@pytest.mark.parametrize("override, key, expected", BAD, ids=[b[0] for b in BAD])
def test_value_that_cannot_work_names_its_key(override: str, key: str, expected: str) -> None:
    with pytest.raises(UserError) as info:
        load_run_config("tiny", [override])
    assert str(info.value) == f"config key '{key}': expected {expected}" or str(info.value).startswith(
        f"config key '{key}': expected {expected}")
    assert "\n" not in str(info.value)


def test_every_preset_loads() -> None:
    from ego3rt.config import preset_names

    for name in preset_names():
        load_run_config(name)
