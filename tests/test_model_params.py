"""Parameter count of the main preset: golden numbers, two of them checked by hand."""

from __future__ import annotations

from ego3rt.classes import TASK_GROUPS
from ego3rt.config import load_run_config
from ego3rt.model import build_model
from ego3rt.model.summary import format_counts, parameter_counts

MAIN_GOLDEN = {
    "backbone": 44_304_894,          # torchvision ResNet-101 without fc (42.50 M) + DCNv2 offset convs
    "scale projections": 919_808,
    "image encoder": 4_282_128,
    "level embedding": 768,
    "depth head (training only unless gated)": 0,
    "perspective head (training only)": 0,
    "eye embeddings": 10_485_760,    # 80 * 256 eyes * (256 content + 256 position)
    "back tracing decoder": 8_138_240,
    "lss / oft view transform": 0,
    "BEV encoder": 563_200,          # 8 bottlenecks of 256 -> 64 -> 64 -> 256
    "detection head": 1_519_686,
    "segmentation head": 0,
    "total": 70_214_484,
}


def test_main_preset_parameter_count_is_stable() -> None:
    counts = parameter_counts(build_model(load_run_config("main")))
    print("\n" + format_counts(counts))
    assert counts == MAIN_GOLDEN
    assert MAIN_GOLDEN["eye embeddings"] == 80 * 256 * 512
    bottleneck = 256 * 64 + 64 * 64 * 9 + 64 * 256 + 2 * (64 + 64 + 256)  # convs + BN affine
    assert MAIN_GOLDEN["BEV encoder"] == 8 * bottleneck


def test_every_part_of_the_tiny_preset_and_its_variants_is_counted() -> None:
    for overrides in ([], ["model.view_transform=lss"], ["model.view_transform=oft"], ["model.depth_head.enabled=false"],
                      ["model.depth_head.gate=visible"], ["model.perspective_head.enabled=false"]):
        counts = parameter_counts(build_model(load_run_config("tiny", overrides)))
        assert counts["total"] == sum(v for k, v in counts.items() if k != "total")
    tiny = parameter_counts(build_model(load_run_config("tiny")))
    assert tiny["depth head (training only unless gated)"] == 64 * 64 * 9 + 2 * 64 + 64 * 60 + 60  # 3x3 conv, GroupNorm, 1x1 conv to 60 bins
    # the same layers to one heatmap per detection class and the log depth
    assert tiny["perspective head (training only)"] == 64 * 64 * 9 + 2 * 64 + 64 * 11 + 11
    assert parameter_counts(build_model(load_run_config("tiny", ["model.view_transform=lss"])))["lss / oft view transform"] > 0
    # one first conv (3x3 without bias + BatchNorm) per task group instead of one for all: five more
    cfg = load_run_config("tiny")
    dim, channels = cfg.model.embed_dim, cfg.model.heads.det_channels
    shared, apart = (parameter_counts(build_model(load_run_config("tiny", [f"model.heads.det_shared={v}"])))["detection head"]
                     for v in ("true", "false"))
    assert apart - shared == (len(TASK_GROUPS) - 1) * (dim * channels * 9 + 2 * channels)
