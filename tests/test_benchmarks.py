"""The benchmark scripts run end to end at small settings and write what they print (numbers are not asserted; slow: each
measurement is its own process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def run(script: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.slow
def test_bench_mvaa_compares_three_implementations_with_the_same_output(tmp_path: Path) -> None:
    out = tmp_path / "mvaa.json"
    printed = run("bench_mvaa.py", "--fraction", "0.02", "--repeats", "1", "--threads", "1", "--out", str(out))
    result = json.loads(out.read_text())
    assert sorted((r["mode"], r["impl"]) for r in result["rows"]) == sorted(
        (m, i) for m in ("forward", "forward+backward") for i in ("dense", "dense-fused", "sparse"))
    for mode in ("forward", "forward+backward"):
        assert result["ratios"][mode]["sparse"]["same_output"] and result["ratios"][mode]["dense-fused"]["same_output"]
    assert "sparse vs dense-fused" in printed


@pytest.mark.slow
def test_bench_train_runs_the_loop_with_workers(tmp_path: Path) -> None:
    from ego3rt.precision import cpu_bf16_features

    out = tmp_path / "train.json"
    # a CPU without bf16 units skips bf16-cl (said and listed) and compares the fp32 variants it can run
    second, asked = ("bf16-cl+depth", "fp32,bf16-cl+depth") if cpu_bf16_features() else ("fp32-cl+depth", "fp32,fp32-cl+depth,bf16-cl")
    printed = run("bench_train.py", "--world", "tiny", "--steps", "2", "--skip", "1", "--variants", asked,
                  "--curve-steps", "6", "--out", str(out))
    result = json.loads(out.read_text())
    assert [row["variant"] for row in result["rows"]] == ["fp32", second]
    assert [row["variant"] for row in result["skipped"]] == ([] if cpu_bf16_features() else ["bf16-cl"])
    assert cpu_bf16_features() or "skipped bf16-cl: bf16 needs a CPU with AMX-BF16 or AVX512-BF16" in printed
    assert all(row["loop_samples_per_s"] > 0 and row["reference_samples_per_s"] > 0 for row in result["rows"])
    assert len(result["curves"][second]["loss"]) == 6 and "standard errors apart" in printed
    bad = subprocess.run([sys.executable, str(BENCHMARKS / "bench_train.py"), "--variants", "fp32+nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: --variants:")


@pytest.mark.slow
def test_bench_deploy_compares_the_inference_routes(tmp_path: Path) -> None:
    out = tmp_path / "deploy.json"
    printed = run("bench_deploy.py", "--repeats", "1", "--warmup", "0", "--threads", "1", "--image-size", "96", "64", "--out", str(out))
    rows = {row["route"]: row for row in json.loads(out.read_text())["rows"]}
    assert {"eager fp32", "eager fp32 static", "compiled fp32"} <= set(rows) and rows["eager fp32"]["speedup"] == 1.0
    assert all(row["max_abs_diff"] < 0.1 for name, row in rows.items() if "bf16" not in name)
    assert "speed-up" in printed


@pytest.mark.slow
def test_bench_stages_reports_every_stage(tmp_path: Path) -> None:
    out = tmp_path / "stages.json"
    run("bench_stages.py", "--preset", "tiny", "--precisions", "fp32", "--threads", "1", "--peak-size", "512", "--out", str(out))
    rows = json.loads(out.read_text())["precisions"]["fp32"]["rows"]
    assert [r["stage"] for r in rows] == ["backbone", "image encoder", "decoder", "polar->BEV", "BEV encoder", "heads", "total"]
    assert rows[0]["gflop"] > 0 and rows[-1]["seconds"] >= rows[0]["seconds"]


@pytest.mark.slow
def test_bench_data_trains_on_growing_worlds_and_scores_them_on_an_unseen_one(tmp_path: Path) -> None:
    out = tmp_path / "data"
    common = ["--world", "tiny", "--seeds", "0", "--steps", "2", "--score-set", "blocks=[3, 3]", "--set", "train.workers=0",
              "--out", str(out)]
    printed = run("bench_data.py", "--train-scenes", "1,2", *common)
    table = json.loads((out / "data.json").read_text())
    assert [row["train_samples"] for row in table["rows"]] == [4, 8] and table["steps"] == 2
    assert table["score_splits"] == ["synth_val", "synth_train"] and (out / "data.png").is_file()
    for row in table["rows"]:
        for split in table["score_splits"]:
            assert 0.0 <= row["scores"][split]["mAP"]["mean"] <= 1.0 and len(row["scores"][split]["NDS"]["runs"]) == 1
    # the larger world holds the smaller one's drive: the same first scene, sample for sample
    scenes = [json.loads((out / f"world-{n}" / "world" / "v1.0-synth" / "scene.json").read_text()) for n in (1, 2)]
    assert scenes[0][0] == scenes[1][0] and len(scenes[1]) == 3
    assert "| 2 | 8 |" in printed
    # a finished table is reused as it is; other steps are refused rather than mixed in
    again = run("bench_data.py", "--train-scenes", "1,2", *common)
    assert again.splitlines()[-1] == printed.splitlines()[-1]
    assert json.loads((out / "data.json").read_text())["rows"] == table["rows"]
    other = [*common[:5], "3", *common[6:]]
    refused = subprocess.run([sys.executable, str(BENCHMARKS / "bench_data.py"), "--train-scenes", "1", *other],
                             capture_output=True, text=True)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1 and "train.max_steps=2" in refused.stderr
    # a training that fails ends the benchmark in its one error line, not a traceback
    failing = [*common[:-1], str(tmp_path / "failing"), "--set", "train.workers=2", "--set", "train.batch_size=64"]
    failed = subprocess.run([sys.executable, str(BENCHMARKS / "bench_data.py"), "--train-scenes", "1", *failing],
                            capture_output=True, text=True)
    assert failed.returncode == 2 and failed.stderr.count("\n") == 1 and "Traceback" not in failed.stderr
    assert failed.stderr.startswith("error: scenes1 seed 0: training in ") and "no training batches of 64" in failed.stderr
    bad = subprocess.run([sys.executable, str(BENCHMARKS / "bench_data.py"), "--train-scenes", "0", "--out", str(tmp_path / "no")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: --train-scenes:") and not (tmp_path / "no").exists()


@pytest.mark.slow
def test_bench_learning_scores_every_budget_on_its_own_split_and_each_score_split(tiny_world, tmp_path: Path) -> None:
    out, root = tmp_path / "learning", str(tiny_world.dataroot)
    args = ["--data", root, "--multiples", "1", "--set", "train.max_steps=2", "--set", "train.workers=0", "--out", str(out)]
    run("bench_learning.py", *args, "--score", f"{root}:synth_val", "--score", f"{root}:synth_train")
    (row,) = json.loads((out / "learning.json").read_text())["rows"]
    assert row["samples_seen"] == 4 and list(row["elsewhere"]) == [f"{root}:synth_val", f"{root}:synth_train"]
    # the run's own validation split scored again through --score: the metrics its training's evaluation wrote
    again = row["elsewhere"][f"{root}:synth_val"]
    for key in ("mAP", "NDS", "mATE", "mIoU", "iou/drivable_area"):
        assert again[key] == row[key], key
    assert "own validation split" in (out / "learning.md").read_text() and (out / "learning.png").is_file()
    # a bad --score is one line and exit 2, before any training
    for bad, said in ((f"{root}", "expected DATA:SPLIT"), (f"{root}:nope", "nope"), (f"{tmp_path}/none:synth_val", "not a directory")):
        done = subprocess.run([sys.executable, str(BENCHMARKS / "bench_learning.py"), *args[:-1], str(tmp_path / "bad"), "--score", bad],
                              capture_output=True, text=True)
        assert done.returncode == 2 and done.stderr.count("\n") == 1 and said in done.stderr and not (tmp_path / "bad").exists()
