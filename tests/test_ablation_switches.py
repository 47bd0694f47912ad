"""Every variant of benchmarks/bench_ablations.py builds the model it names: the one switch is honoured end to end."""

from __future__ import annotations

import sys
from dataclasses import replace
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
    assert set(table) == {"ego3rt", "rect-grid", "no-polar-attn", "fixed-offsets", "offsets-quarter", "one-point",
                          "half-eyes", "lss", "oft", "pillar-sum", "pillar-apart", "column-apart", "quarter-apart",
                          "rings-x2", "rings-x2-apart", "eyes-x4",
                          "finer-cells", "resize-jitter", "lr-x2", "lr-half", "radius-1", "radius-1-car", "reg-window-1"}
    configs = {name: load_run_config("tiny", overrides) for name, overrides in table.items()}
    models = {name: build_model(cfg) for name, cfg in configs.items()}
    base = models["ego3rt"]
    layers = lambda m: list(m.decoder.layers)  # noqa: E731
    assert base.eyes.layout == "polar" and all(l.polar_attention is not None for l in layers(base))
    assert all(l.mvaa.sampling_offsets is not None and l.mvaa.points == base_cfg.model.decoder.mvaa_points for l in layers(base))

    rect = models["rect-grid"]
    assert rect.eyes.layout == "rect" and all(l.polar_attention is None for l in layers(rect))
    assert abs(rect.eyes.shape[0] * rect.eyes.shape[1] - base.eyes.shape[0] * base.eyes.shape[1]) <= 0.05 * base.eyes.shape[0] * base.eyes.shape[1]
    assert models["no-polar-attn"].eyes.layout == "polar" and all(l.polar_attention is None for l in layers(models["no-polar-attn"]))
    assert all(l.mvaa.sampling_offsets is None for l in layers(models["fixed-offsets"]))
    quarter = models["offsets-quarter"]  # the initial offsets b only, a quarter as far out; same shapes, same rest
    for a, b in zip(layers(base), layers(quarter)):
        assert torch.allclose(b.mvaa.sampling_offsets.bias, a.mvaa.sampling_offsets.bias / 4)
        assert a.mvaa.sampling_offsets.bias.abs().max() > 0
    assert configs["offsets-quarter"].model.decoder.offset_scale == base_cfg.model.decoder.offset_scale / 4
    assert {k: v for k, v in vars(configs["offsets-quarter"].model.decoder).items() if k != "offset_scale"} == \
        {k: v for k, v in vars(base_cfg.model.decoder).items() if k != "offset_scale"}
    assert configs["offsets-quarter"].train == base_cfg.train and configs["offsets-quarter"].grid == base_cfg.grid
    both_cars = configs["quarter-apart"].model  # exactly the two variants' changes together
    assert both_cars.decoder == replace(configs["pillar-apart"].model.decoder, offset_scale=base_cfg.model.decoder.offset_scale / 4)
    assert both_cars.eyes == configs["pillar-apart"].model.eyes and configs["quarter-apart"].train == base_cfg.train
    assert all(l.mvaa.points == 1 for l in layers(models["one-point"]))
    assert models["half-eyes"].eyes.shape == (base.eyes.shape[0], base.eyes.shape[1] // 2)
    assert models["rings-x2"].eyes.shape == (2 * base.eyes.shape[0], base.eyes.shape[1])
    assert models["rings-x2"].eyes.polar.ring_spacing == base.eyes.polar.ring_spacing / 2
    assert models["eyes-x4"].eyes.shape == (2 * base.eyes.shape[0], 2 * base.eyes.shape[1])
    finer = configs["finer-cells"]
    assert finer.grid.det_resolution == pytest.approx(base_cfg.grid.det_resolution * 2 / 3)
    assert finer.grid.det.shape == tuple(round(1.5 * n) for n in base_cfg.grid.det.shape) and finer.grid.seg == base_cfg.grid.seg
    assert finer.model == base_cfg.model and finer.train == base_cfg.train and finer.eval == base_cfg.eval
    both = models["rings-x2-apart"]
    assert both.eyes.traced.shape == (2 * base.eyes.positions.shape[0], 4, 3)
    assert all(l.mvaa.points == 4 and l.mvaa.groups == 4 for l in layers(both))
    assert configs["resize-jitter"].data.resize_jitter[0] < 1 < configs["resize-jitter"].data.resize_jitter[1]
    assert configs["resize-jitter"].model == base_cfg.model and base_cfg.data.resize_jitter == (1.0, 1.0)
    for name, factor in (("lr-x2", 2.0), ("lr-half", 0.5)):  # the whole schedule scaled, nothing else
        train = configs[name].train
        assert (train.lr, train.min_lr) == (factor * base_cfg.train.lr, factor * base_cfg.train.min_lr)
        assert configs[name].model == base_cfg.model and configs[name].data == base_cfg.data
        assert {k: v for k, v in vars(train).items() if k not in ("lr", "min_lr")} == \
            {k: v for k, v in vars(base_cfg.train).items() if k not in ("lr", "min_lr")}
    radius = configs["radius-1"].train
    assert radius.loss.min_radius == 1 < base_cfg.train.loss.min_radius and configs["radius-1"].model == base_cfg.model
    assert {k: v for k, v in vars(radius.loss).items() if k != "min_radius"} == \
        {k: v for k, v in vars(base_cfg.train.loss).items() if k != "min_radius"}
    car_only = configs["radius-1-car"].train.loss
    assert car_only.min_radius_of_group() == (1, *base_cfg.train.loss.min_radius_of_group()[1:])
    assert {k: v for k, v in vars(car_only).items() if k != "min_radius"} == \
        {k: v for k, v in vars(base_cfg.train.loss).items() if k != "min_radius"}
    window = configs["reg-window-1"]
    assert window.train.loss.regression_radius == 1 > base_cfg.train.loss.regression_radius == 0
    assert window.model == base_cfg.model and {k: v for k, v in vars(window.train.loss).items() if k != "regression_radius"} == \
        {k: v for k, v in vars(base_cfg.train.loss).items() if k != "regression_radius"}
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
    with pytest.raises(UserError, match=r"run: a finished run with train.epochs=4.0, this table needs 3; remove the folder"):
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


def _row(m_ap: float) -> dict:
    entry = lambda v: {"mean": v, "spread": 0.02, "runs": [v - 0.01, v + 0.01]}  # noqa: E731
    keys = ("mAP", "NDS", "mATE", "mAOE", "iou/drivable_area", "mIoU", "car AP", "car AP@2m", "mAP 30-50m")
    return {**{k: entry(m_ap) for k in keys}, "samples_per_s": entry(0.5), "parameters": 11_680_000}


def test_merge_joins_the_rows_of_several_tables_and_refuses_a_variant_twice(tmp_path: Path, monkeypatch, capsys) -> None:
    import json

    import bench_ablations

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"config": "tiny", "seeds": [0, 1], "epochs": 8, "note": "from the README",
                             "rows": {"ego3rt": _row(0.2), "oft": _row(0.25)}}))
    b.write_text(json.dumps({"config": "tiny", "seeds": [0, 1], "epochs": 8, "rows": {"lss": _row(0.1)}}))
    run = lambda *argv: (monkeypatch.setattr(sys, "argv", ["bench_ablations.py", *argv]), bench_ablations.main())[1]  # noqa: E731

    assert run("--merge", f"{a},{b}", "--out", str(tmp_path / "m")) == 0
    merged = json.loads((tmp_path / "m" / "ablations.json").read_text())
    assert list(merged["rows"]) == ["ego3rt", "lss", "oft"] and merged["epochs"] == 8  # in the variants' order
    assert merged["rows"]["lss"]["source"] == str(b) and "note" not in merged["rows"]["lss"]
    assert merged["rows"]["oft"]["note"] == "from the README"  # where a row's values came from travels with it
    text = (tmp_path / "m" / "ablations.md").read_text()
    assert "| lss | 0.100 ± 0.010 |" in text and "car AP@2m" in text.splitlines()[0]
    assert (tmp_path / "m" / "ablations.png").stat().st_size > 0
    assert not (tmp_path / "m" / "world").exists()  # nothing trained, no world made
    d = tmp_path / "d.json"
    d.write_text(json.dumps({"epochs": 8, "note": "this session", "rows": {"half-eyes": _row(0.15)}}))
    assert run("--merge", f"{tmp_path / 'm' / 'ablations.json'},{d}", "--out", str(tmp_path / "m2")) == 0
    again = json.loads((tmp_path / "m2" / "ablations.json").read_text())["rows"]  # a merged table merged again
    assert again["lss"]["source"] == str(b) and again["oft"]["note"] == "from the README" and "note" not in again["lss"]
    assert again["half-eyes"]["source"] == str(d) and again["half-eyes"]["note"] == "this session"

    c = tmp_path / "c.json"
    c.write_text(json.dumps({"epochs": 4, "rows": {"half-eyes": _row(0.1)}}))
    cases = [(f"{a},{a}", "variant 'ego3rt' is in both"), (f"{a},{c}", "different epochs ([8, 4])"),
             (f"{a},{tmp_path / 'none.json'}", "none.json: expected an ablations.json"),
             (f"{tmp_path / 'm' / 'ablations.png'}", "ablations.png: expected an ablations.json")]
    for spec, message in cases:
        assert run("--merge", spec, "--out", str(tmp_path / "bad")) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --merge: ") and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "bad").exists()
    assert run("--merge", str(a), "--out", str(a)) == 2  # --out is checked before any file is read
    assert capsys.readouterr().err.strip() == f"error: --out {a}: exists and is not a folder"


def test_merge_joins_one_variant_trained_one_seed_per_file(tmp_path: Path, monkeypatch, capsys) -> None:
    import json

    import bench_ablations

    one = lambda v: {"mean": v, "spread": 0.0, "runs": [v]}  # noqa: E731
    row = lambda v: {**{k: one(v) for k in ("mAP", "NDS", "car AP")}, "parameters": 7}  # noqa: E731
    paths = []
    for seed, m_ap in ((1, 0.3), (0, 0.2), (2, 0.25)):  # written in another order than the seeds'
        paths.append(tmp_path / f"s{seed}.json")
        paths[-1].write_text(json.dumps({"config": "tiny", "seeds": [seed], "epochs": 8, "rows": {"lss": row(m_ap)}}))
    run = lambda *argv: (monkeypatch.setattr(sys, "argv", ["bench_ablations.py", *argv]), bench_ablations.main())[1]  # noqa: E731
    assert run("--merge", ",".join(map(str, paths[:2])), "--out", str(tmp_path / "m")) == 0
    joined = json.loads((tmp_path / "m" / "ablations.json").read_text())["rows"]["lss"]
    assert joined["seeds"] == [0, 1] and joined["mAP"]["runs"] == [0.2, 0.3]  # in seed order
    assert joined["mAP"]["mean"] == pytest.approx(0.25) and joined["mAP"]["spread"] == pytest.approx(0.1)
    assert joined["parameters"] == 7 and joined["source"] == f"{paths[0]} + {paths[1]}"
    # a joined table joined again with a third seed
    assert run("--merge", f"{tmp_path / 'm' / 'ablations.json'},{paths[2]}", "--out", str(tmp_path / "m3")) == 0
    three = json.loads((tmp_path / "m3" / "ablations.json").read_text())["rows"]["lss"]
    assert three["seeds"] == [0, 1, 2] and three["mAP"]["runs"] == [0.2, 0.3, 0.25]
    # the same seed twice, or another model under the same name, is refused
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"config": "tiny", "seeds": [3], "epochs": 8, "rows": {"lss": {**row(0.1), "parameters": 8}}}))
    for spec, message in ((f"{paths[0]},{paths[0]}", "with seed(s) [1] in both"), (f"{paths[0]},{other}", "not one variant")):
        assert run("--merge", spec, "--out", str(tmp_path / "bad")) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --merge: variant 'lss'") and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "bad").exists()


def test_distance_scalars_read_the_car_and_range_breakdown() -> None:
    from bench_ablations import _distance

    metrics = {"detection": {"per_class": {"car": {"AP": 0.05}},
                             "ranges": {"bands": {"30-50m": {"mAP": 0.03}}, "line_of_sight": {"car": {"AP_2m": 0.06}}}}}
    assert _distance(metrics) == {"car AP": 0.05, "car AP@2m": 0.06, "mAP 30-50m": 0.03}
    missing = _distance({"detection": {"ranges": {"bands": {"30-50m": {"mAP": None}}}}})
    assert all(v != v for v in missing.values())  # NaN where the evaluation has none
