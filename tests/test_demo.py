"""The main job end to end on the tiny world: world -> training -> official evaluation -> pictures -> report."""

from __future__ import annotations

import json
from pathlib import Path

from ego3rt.cli import main

FAST = ["train.max_steps=2", "train.eval_every=0", "train.workers=0", "train.progress=false",
        "data.resize_hw=[64, 112]", "train.batch_size=1"]


def test_demo_runs_end_to_end_and_reuses_its_work(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--world", "tiny", *sum((["--set", s] for s in FAST), [])]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "generating the synthetic world" in first and "report:" in first
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert {"mAP", "NDS", "per_class"} <= set(metrics["detection"]) and "segmentation" in metrics
    assert json.loads((out / "eval_untrained" / "metrics.json").read_text())["checkpoint"] == "untrained"
    report = (out / "report.md").read_text()
    assert "Detection (nuScenes DetectionEval" in report and "untrained baseline" in report
    for picture in ("bev", "cameras", "representation", "stats", "curves"):
        assert (out / "pictures" / f"{picture}.png").stat().st_size > 10_000
    # A second run reuses the world and the finished training instead of redoing them.
    assert main(args) == 0
    second = capsys.readouterr().out
    assert "reusing the synthetic world" in second and "(resuming)" in second


def test_demo_rejects_a_bad_override(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--out", str(tmp_path / "d"), "--world", "tiny", "--set", "train.epocs=2"]) == 2
    assert "did you mean 'train.epochs'" in capsys.readouterr().err
    assert not (tmp_path / "d" / "world").exists()  # nothing generated before the config is known to be good


def test_demo_says_when_a_cpu_without_bf16_falls_back_to_fp32(monkeypatch) -> None:
    from ego3rt import precision
    from ego3rt.config import load_run_config
    from ego3rt.demo import precision_line

    cfg = load_run_config("tiny", ["train.device=cpu"])
    monkeypatch.setattr(precision, "cpu_bf16_features", lambda: ())
    assert precision_line(cfg).startswith("precision: fp32 on cpu (fast bf16 needs a CPU with AMX-BF16 or AVX512-BF16")
    monkeypatch.setattr(precision, "cpu_bf16_features", lambda: ("AMX-BF16",))
    assert precision_line(cfg) == "precision: bf16 on cpu"
    assert precision_line(load_run_config("tiny", ["train.device=cpu", "train.precision=fp32"])) == "precision: fp32 on cpu"


def test_demo_reuses_the_trainings_own_evaluation_and_it_equals_a_fresh_one(tmp_path: Path, capsys) -> None:
    """With an evaluation at the end of training the demo copies it instead of evaluating again; `ego3rt
    eval` of the same checkpoint writes the same metrics."""
    out = tmp_path / "demo"
    fast = [s for s in FAST if not s.startswith("train.eval_every")] + ["train.eval_every=1"]
    assert main(["demo", "--out", str(out), "--world", "tiny", *sum((["--set", s] for s in fast), [])]) == 0
    said = capsys.readouterr().out
    assert "evaluation of step_00000002 on synth_val is the trained model's: reused" in said
    assert "evaluating the trained model" not in said
    reused = json.loads((out / "eval" / "metrics.json").read_text())
    assert reused["checkpoint"].endswith("step_00000002") and reused["step"] == 2
    assert (out / "eval" / "results.json").is_file()
    fresh = tmp_path / "fresh"
    assert main(["eval", "--checkpoint", str(out / "train"), "--data", str(out / "world"), "--split", "synth_val",
                 "--out", str(fresh)]) == 0
    again = json.loads((fresh / "metrics.json").read_text())
    assert reused["detection"] == again["detection"] and reused["segmentation"] == again["segmentation"]
