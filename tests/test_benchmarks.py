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
    out = tmp_path / "train.json"
    run("bench_train.py", "--steps", "2", "--skip", "1", "--out", str(out))
    result = json.loads(out.read_text())
    assert result["loop_samples_per_s"] > 0 and result["reference_samples_per_s"] > 0
