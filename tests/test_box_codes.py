"""``python -m ego3rt.eval.box_codes``: the heads' box codes at the objects' centre cells against the boxes'."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from ego3rt.classes import TASK_GROUPS
from ego3rt.config import load_run_config
from ego3rt.postprocess import box_coder
from ego3rt.train.loss_config import group_name


def _codes(yaw: list[float], velocity: list[tuple[float, float]]) -> torch.Tensor:
    code = torch.zeros(len(yaw), 10)
    code[:, 6], code[:, 7] = torch.tensor(yaw).sin(), torch.tensor(yaw).cos()
    code[:, 8:] = torch.tensor(velocity)
    return code


def test_group_errors_of_exact_reversed_and_constant_headings():
    from ego3rt.eval.box_codes import group_errors

    yaw = [0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi]
    target = _codes(yaw, [(3.0, 4.0), (0.0, 0.0), (1.0, 0.0), (0.0, 0.0)])
    valid = torch.ones(4, 10, dtype=torch.bool)
    valid[3, 8:] = False  # a box without a velocity
    peak = torch.tensor([True, False, True, True])
    exact = group_errors(target, target, valid, peak)
    assert exact["yaw"] == pytest.approx(0.0, abs=1e-6) and exact["axis"] == pytest.approx(0.0, abs=1e-6)
    assert exact["velocity"] == pytest.approx(0.0, abs=1e-6) and exact["velocity_zero"] == pytest.approx(2.0)
    assert exact["offset"] == 0.0 and exact["peak"] == 0.75 and exact["boxes"] == 4
    # four headings 90 degrees apart: every single heading is off by pi/2 on average
    assert exact["yaw_constant"] == pytest.approx(math.pi / 2, abs=1e-5)
    reversed_ = group_errors(_codes([y + math.pi for y in yaw], [(0.0, 0.0)] * 4), target, valid, peak)
    assert reversed_["yaw"] == pytest.approx(math.pi, abs=1e-5) and reversed_["axis"] == pytest.approx(0.0, abs=1e-5)
    assert reversed_["velocity"] == pytest.approx(reversed_["velocity_zero"])


class _PerfectHeads(torch.nn.Module):
    """Stands in for a model: returns, batch after batch, heads that hold every box's code at its centre
    cell and the target heatmaps (so each centre is its own 3x3 peak)."""

    def __init__(self, outputs: list[list[dict[str, torch.Tensor]]]) -> None:
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(()))
        self.outputs = iter(outputs)

    def forward(self, images, cameras):
        return SimpleNamespace(det=next(self.outputs))


def test_perfect_heads_read_no_error(tiny_world):
    from ego3rt.data.batch import collate
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.eval.box_codes import box_code_errors
    from ego3rt.train.targets import build_targets

    cfg = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}",
                                   "data.resize_hw=[64, 112]", "eval.precision=fp32"])
    dataset = NuScenesDataset(cfg, "synth_train", train=False)
    outputs = []
    for start in range(0, len(dataset), 2):
        batch = collate([dataset[i] for i in range(start, min(start + 2, len(dataset)))])
        heads = []
        for target in build_targets(batch.boxes, batch.labels, cfg.grid.det, cfg.train.loss):
            painted = []
            for b in range(len(batch.boxes)):
                slots = target.mask[b]
                index, code = target.index[b, slots], target.code[b, slots]
                cells = torch.stack([index % cfg.grid.det.shape[1], index // cfg.grid.det.shape[1]], -1)
                painted.append(box_coder.paint_code(cells, code, cfg.grid.det))
            heads.append({name: torch.cat([p[name] for p in painted]) for name in painted[0]}
                         | {"heatmap": torch.logit(target.heatmap.clamp(1e-6, 1 - 1e-6))})
        outputs.append(heads)
    rows = box_code_errors(_PerfectHeads(outputs), cfg, "synth_train")
    assert set(rows) <= {group_name(g) for g in TASK_GROUPS} and sum(r["boxes"] for r in rows.values()) > 20
    for name, row in rows.items():
        assert row["yaw"] < 1e-5 and row["axis"] < 1e-5 and row["offset"] < 1e-5 and row["peak"] == 1.0, (name, row)
        assert row["velocity"] is None or row["velocity"] < 1e-5, (name, row)
    near = box_code_errors(_PerfectHeads(outputs), cfg, "synth_train", within=10.0)
    assert 0 < sum(r["boxes"] for r in near.values()) < sum(r["boxes"] for r in rows.values())


def test_box_codes_report_and_bad_input(tiny_world, tmp_path: Path, capsys):
    from ego3rt.eval.box_codes import main as codes_main
    from ego3rt.train.loop import train

    sets = [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}", "data.resize_hw=[64, 112]",
            "train.workers=0", "train.progress=false", "train.max_steps=1", "train.eval_every=0"]
    run = train(load_run_config("tiny", sets), tmp_path / "run")
    out = tmp_path / "codes.json"
    assert codes_main(["--checkpoint", str(run), "--data", str(tiny_world.dataroot), "--split", "synth_val",
                       "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "yaw" in printed and "car" in printed
    groups = json.loads(out.read_text())["groups"]
    assert all(0 <= g["yaw"] <= math.pi and 0 <= g["peak"] <= 1 for g in groups.values())
    for args, message in ((["--within", "0"], "error: --within: expected a positive distance"),
                          (["--out", str(tmp_path)], f"error: --out {tmp_path}: is a folder"),
                          (["--within", "0.01"], "error: --split synth_val: no box of its samples")):
        assert codes_main(["--checkpoint", str(run), "--data", str(tiny_world.dataroot), *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith(message) and err.count("\n") == 1, err
    plain = train(load_run_config("tiny", [*sets, "model.det_head=false", "train.mode=seg"]), tmp_path / "seg")
    assert codes_main(["--checkpoint", str(plain), "--data", str(tiny_world.dataroot)]) == 2
    assert "has no detection head" in capsys.readouterr().err
