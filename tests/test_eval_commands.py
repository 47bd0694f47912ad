"""``ego3rt eval`` / ``ego3rt predict`` end to end on the tiny world, with an untrained tiny checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego3rt.cli import main
from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
from ego3rt.eval.validate import load_results, validate_results

SPLIT = "synth_val"


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory) -> Path:
    """A run directory holding an untrained tiny model with both heads (weights are seeded)."""
    import torch

    from ego3rt.config import load_run_config
    from ego3rt.model import build_model
    from ego3rt.train.checkpoint import save_checkpoint

    run = tmp_path_factory.mktemp("run")
    cfg = load_run_config("tiny", [
        f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}",
        "data.train_split=synth_train", f"data.val_split={SPLIT}", "data.resize_hw=[56, 100]",
        "data.cameras=[CAM_FRONT]",
        f"data.cache_dir={run / 'cache'}", "model.seg_head=true", "train.workers=0",
    ])
    torch.manual_seed(0)
    model = build_model(cfg)
    save_checkpoint(run, model.state_dict(), {}, cfg, step=0, epoch=0, best=True)
    return run


def test_eval_and_predict_commands(tiny_world, checkpoint, tmp_path, capsys) -> None:
    data = str(tiny_world.dataroot)
    out = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(checkpoint), "--data", data, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Detection (nuScenes DetectionEval" in printed and "Map segmentation IoU at threshold 0.5" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["split"] == SPLIT and metrics["step"] == 0
    assert 0.0 <= metrics["detection"]["mAP"] <= 1.0 and set(metrics["detection"]["regions"]) == {"non_overlap", "overlap"}
    seg = metrics["segmentation"]
    assert seg["threshold"] == 0.5 and set(seg["iou"]) == {"drivable_area", "ped_crossing", "walkway", "carpark_area", "divider"}
    nusc = open_nuscenes(data, tiny_world.version)
    tokens = split_sample_tokens(nusc, SPLIT)
    assert seg["num_samples"] == len(tokens)
    validate_results(load_results(out / "results.json"), tokens)

    predicted = tmp_path / "predicted.json"
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", data, "--split", SPLIT, "--out", str(predicted)]) == 0
    assert f"results: {predicted}" in capsys.readouterr().out
    assert validate_results(load_results(predicted), tokens) > 0
    # The same checkpoint gives the same predictions through either command.
    assert load_results(predicted)["results"] == load_results(out / "results.json")["results"]

    # --set eval.*: the checkpoint re-decoded with other settings; the boxes are those above the new threshold.
    strict = tmp_path / "strict.json"
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", data, "--split", SPLIT, "--out", str(strict),
                 "--set", "eval.decode.score_threshold=0.3"]) == 0
    loose = load_results(predicted)["results"]
    kept = load_results(strict)["results"]
    assert sum(map(len, kept.values())) < sum(map(len, loose.values()))
    assert all(box["detection_score"] > 0.3 for boxes in kept.values() for box in boxes)
    assert {json.dumps(b, sort_keys=True) for boxes in kept.values() for b in boxes} <= \
        {json.dumps(b, sort_keys=True) for boxes in loose.values() for b in boxes}  # fewer of the same boxes

    rescored = tmp_path / "rescored"
    assert main(["eval", "--results", str(predicted), "--data", data, "--split", SPLIT, "--out", str(rescored)]) == 0
    assert json.loads((rescored / "metrics.json").read_text())["detection"]["NDS"] == pytest.approx(metrics["detection"]["NDS"])


def test_eval_overrides_change_the_eval_section_only() -> None:
    from ego3rt.config import load_run_config
    from ego3rt.eval.model_io import with_eval_overrides

    cfg = load_run_config("tiny")
    changed = with_eval_overrides(cfg, ["eval.decode.local_maximum=[pedestrian, bus+trailer]", "eval.seg_threshold=0.4"])
    assert changed.eval.decode.local_maximum == ("pedestrian", "bus+trailer") and changed.eval.seg_threshold == 0.4
    assert (changed.model, changed.train, changed.data, changed.grid) == (cfg.model, cfg.train, cfg.data, cfg.grid)
    assert with_eval_overrides(cfg, []) is cfg


def test_eval_command_bad_input_is_one_line(tiny_world, checkpoint, tmp_path, capsys) -> None:
    data = str(tiny_world.dataroot)
    results = tmp_path / "results.json"
    results.write_text(json.dumps({"meta": {"use_camera": True}, "results": {}}))
    assert main(["eval", "--results", str(results), "--data", data, "--split", SPLIT]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "results miss" in err and err.count("\n") == 1
    assert main(["eval", "--checkpoint", str(checkpoint), "--data", data, "--split", "v1.0-nope"]) == 2
    err = capsys.readouterr().err
    assert "--split v1.0-nope: not a split of" in err and err.count("\n") == 1
    assert main(["eval", "--checkpoint", str(tmp_path), "--data", data]) == 2
    assert "not an ego3rt checkpoint" in capsys.readouterr().err
    assert main(["eval", "--data", data, "--split", SPLIT]) == 2
    assert "exactly one of --checkpoint" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", str(tmp_path), "--out", str(tmp_path / "p.json")]) == 2
    assert "no table folder" in capsys.readouterr().err


def test_bench_mirrors_scores_each_pass_and_its_none_pass_is_the_model(tiny_world, checkpoint, tmp_path, capsys) -> None:
    """benchmarks/bench_mirrors.py: one devkit score per mirror; the "none" pass writes the results `ego3rt eval` writes."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_mirrors.py"
    spec = importlib.util.spec_from_file_location("bench_mirrors", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    data, out = str(tiny_world.dataroot), tmp_path / "mirrors"
    assert bench.main(["--checkpoint", str(checkpoint), "--data", data, "--split", SPLIT, "--mirrors", "none,x",
                       "--out", str(out)]) == 0
    table = json.loads((out / "mirrors.json").read_text())
    assert [r["mirror"] for r in table["rows"]] == ["none", "x"]
    assert set(table["rows"][1]["AOE"]) == set(bench.ORIENTED)
    assert main(["eval", "--checkpoint", str(checkpoint), "--data", data, "--split", SPLIT, "--out", str(tmp_path / "ev")]) == 0
    assert load_results(out / "none" / "results.json") == load_results(tmp_path / "ev" / "results.json")
    assert load_results(out / "x" / "results.json") != load_results(out / "none" / "results.json")
    capsys.readouterr()
    assert bench.main(["--checkpoint", str(checkpoint), "--data", data, "--mirrors", "x,flip", "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --mirrors: expected some of none, x, y separated by commas, got 'x,flip'", err
    assert not (tmp_path / "no").exists()
