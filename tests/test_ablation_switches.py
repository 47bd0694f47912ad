"""Every variant of benchmarks/bench_ablations.py builds the model it names: the one switch is honoured end to end."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from ego3rt.config import load_run_config
from ego3rt.model import build_model
from ego3rt.model.lift_splat import LiftSplat
from ego3rt.model.oft import OrthographicFeatures

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_ablations import _check_reusable, variants  # noqa: E402


def test_each_variant_changes_what_it_names_and_nothing_else() -> None:
    base_cfg = load_run_config("tiny")
    table = variants(base_cfg)
    assert set(table) == {"ego3rt", "rect-grid", "no-polar-attn", "fixed-offsets", "one-point", "half-eyes", "lss", "oft",
                          "pillar-sum", "pillar-apart", "column-apart"}
    models = {name: build_model(load_run_config("tiny", overrides)) for name, overrides in table.items()}
    base = models["ego3rt"]
    layers = lambda m: list(m.decoder.layers)  # noqa: E731
    assert base.eyes.layout == "polar" and all(l.polar_attention is not None for l in layers(base))
    assert all(l.mvaa.sampling_offsets is not None and l.mvaa.points == base_cfg.model.decoder.mvaa_points for l in layers(base))

    rect = models["rect-grid"]
    assert rect.eyes.layout == "rect" and all(l.polar_attention is None for l in layers(rect))
    assert abs(rect.eyes.shape[0] * rect.eyes.shape[1] - base.eyes.shape[0] * base.eyes.shape[1]) <= 0.05 * base.eyes.shape[0] * base.eyes.shape[1]
    assert models["no-polar-attn"].eyes.layout == "polar" and all(l.polar_attention is None for l in layers(models["no-polar-attn"]))
    assert all(l.mvaa.sampling_offsets is None for l in layers(models["fixed-offsets"]))
    assert all(l.mvaa.points == 1 for l in layers(models["one-point"]))
    assert models["half-eyes"].eyes.shape == (base.eyes.shape[0], base.eyes.shape[1] // 2)
    assert isinstance(models["lss"].lift, LiftSplat) and models["lss"].decoder is None and models["lss"].eyes is None
    assert isinstance(models["oft"].lift, OrthographicFeatures) and models["oft"].decoder is None
    for name, groups in (("pillar-sum", 1), ("pillar-apart", 4)):
        assert models[name].eyes.traced.shape == (base.eyes.positions.shape[0], 4, 3)
        assert all(l.mvaa.points == 4 and l.mvaa.groups == groups for l in layers(models[name]))
    column = base_cfg.model.oft.heights
    assert torch.equal(models["column-apart"].eyes.traced[0, :, 2], torch.tensor(column))
    assert all(l.mvaa.points == len(column) and l.mvaa.groups == len(column) for l in layers(models["column-apart"]))
    # everything outside the view transform is shared: same backbone, BEV encoder and heads
    shared = ("image_features.backbone", "bev_encoder", "det_head", "seg_head")
    for name, model in models.items():
        for prefix in shared:
            a = {k: v.shape for k, v in base.state_dict().items() if k.startswith(prefix)}
            b = {k: v.shape for k, v in model.state_dict().items() if k.startswith(prefix)}
            assert a == b, (name, prefix)


def test_a_finished_run_is_reused_only_with_the_settings_of_the_table(tmp_path: Path) -> None:
    from ego3rt.errors import UserError
    from ego3rt.train.checkpoint import save_checkpoint

    sets = ["model.view_transform=lss", "train.seed=1", "train.epochs=4", "train.progress=false"]
    cfg = load_run_config("tiny", sets)
    save_checkpoint(tmp_path / "run", build_model(cfg).state_dict(), {}, cfg, step=0, epoch=3, best=True)
    _check_reusable(tmp_path / "run", sets)
    with pytest.raises(UserError, match=r"run: a finished run with train.epochs=4, this table needs 3; remove the folder"):
        _check_reusable(tmp_path / "run", [*sets[:2], "train.epochs=3"])
    with pytest.raises(UserError, match=r"model.view_transform='lss', this table needs 'oft'"):
        _check_reusable(tmp_path / "run", ["model.view_transform=oft"])


def test_speed_only_times_the_variants_against_ego3rt_without_training(tmp_path: Path, monkeypatch) -> None:
    import argparse
    import json

    import bench_ablations

    calls = []

    def fake_speed(preset: str, overrides: list[str]) -> dict[str, float]:
        calls.append((preset, tuple(overrides)))
        cost = 2.0 if "model.decoder.mvaa_points=1" in overrides else 4.0  # a fake: the one-point model runs twice as fast
        return {"forward_s": cost * (10 if preset == "main" else 1), "peak_mib": 1024.0}

    monkeypatch.setattr(bench_ablations, "_speed", fake_speed)
    table = variants(load_run_config("tiny"))
    assert "model.decoder.mvaa_points=1" in table["one-point"], "the fake above keys on the one-point switch"
    args = argparse.Namespace(config="tiny", overrides=[], variants="one-point", out=tmp_path / "speed")
    assert bench_ablations._speed_table(args) == 0
    assert [p for p, _ in calls] == ["tiny", "main", "tiny", "main"]  # Ego3RT added first, as the reference
    rows = json.loads((tmp_path / "speed" / "speed.json").read_text())["rows"]
    assert list(rows) == ["ego3rt", "one-point"]
    text = (tmp_path / "speed" / "speed.md").read_text()
    assert "| ego3rt | 4.000 | 1.00 | 40.0 | 1.00 | 1.0 |" in text and "| one-point | 2.000 | 0.50 | 20.0 | 0.50 | 1.0 |" in text
    assert not (tmp_path / "speed" / "ablations.json").exists() and not (tmp_path / "speed" / "world").exists()

    bad = argparse.Namespace(config="tiny", overrides=[], variants="nope", out=tmp_path / "bad")
    assert bench_ablations._speed_table(bad) == 2 and not (tmp_path / "bad").exists()


@pytest.mark.parametrize("argv", [["--variants", "nope"], ["--epochs", "0"]])
def test_bad_arguments_fail_before_the_world_is_generated(tmp_path: Path, monkeypatch, capsys, argv: list[str]) -> None:
    import bench_ablations

    monkeypatch.setattr(sys, "argv", ["bench_ablations.py", *argv, "--out", str(tmp_path / "out")])
    assert bench_ablations.main() == 2
    assert capsys.readouterr().err.startswith("error: --")
    assert not (tmp_path / "out").exists()
