"""benchmarks/gpu_suite.py runs every section on the CPU with tiny shapes (the GPU run is the same code at full size)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_section_runs_with_tiny_shapes(tmp_path: Path, capsys) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import gpu_suite

    out = tmp_path / "suite.json"
    assert gpu_suite.main(["--smoke", "--device", "cpu", "--warmup", "0", "--repeats", "1", "--loader-workers", "0",
                           "--set", "train.precision=fp32", "--out", str(out)]) == 0
    sections = json.loads(out.read_text())["sections"]
    assert set(sections) == {"inference", "train", "mvaa", "loader"}
    assert all("error" not in row for row in sections.values()), {k: v.get("error") for k, v in sections.items()}
    assert sections["inference"]["fps"] > 0 and sections["train"]["seconds_per_step"] > 0
    assert set(sections["mvaa"]["rows"]) == {f"{i} {m}" for i in ("sparse", "static", "dense") for m in ("forward", "forward+backward")}
    assert sections["loader"]["samples_per_s"] > 0


def test_without_a_gpu_it_says_so_in_one_line(capsys) -> None:
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import gpu_suite

    if torch.cuda.is_available():
        return
    assert gpu_suite.main(["--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --device cuda: no CUDA device here") and "\n" not in err
