"""The run report: tables from the metrics, links that resolve, a self-contained HTML with the exact picture bytes."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest
import torch

from ego3rt.errors import UserError
from ego3rt.geometry.grid import BevGrid
from ego3rt.viz.bev import render_bev
from ego3rt.viz.report import metric_tables, run_pictures, write_report

METRICS = {
    "split": "val",
    "checkpoint": "runs/demo/checkpoints/last.pt",
    "detection": {"mAP": 0.3125, "NDS": 0.4, "mATE": 0.5, "mASE": 0.25, "mAOE": None, "mAVE": 1.0, "mAAE": 0.1,
                  "num_samples": 8, "per_class": {"car": {"AP": 0.7, "ATE": 0.3, "ASE": 0.1, "AOE": 0.2, "AVE": 1.0, "AAE": 0.0}},
                  "regions": {"overlap": {"mAP": 0.2, "NDS": 0.3, "num_gt": 5}},
                  "ranges": {"bands": {"0-20m": {"num_gt": 3, "num_pred": 4, "mAP": 0.9, "AP": {"car": 0.9}},
                                       "30-50m": {"num_gt": 0, "num_pred": 1, "mAP": None, "AP": {"car": None}}},
                             "line_of_sight": {"car": {"AP_2m": 0.125, "AP_2m_across": 0.625}}}},
    "segmentation": {"threshold": 0.5, "num_samples": 8, "iou": {"drivable_area": 0.8125, "divider": 0.25}, "mIoU": 0.53125},
    "timing": {"fps": 12.5, "memory": {"peak_gb": 1.5}},
}


def pictures(folder: Path) -> list[Path]:
    grid = BevGrid.square(10.0, 0.5)
    boxes = torch.tensor([[3.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    return [render_bev(folder / "pics" / "bev.png", grid, boxes=boxes, labels=torch.tensor([0]), size_px=(300, 200)),
            render_bev(folder / "pics" / "index3_bev.png", grid, gt_boxes=boxes, size_px=(300, 200))]


def test_tables_carry_every_metric() -> None:
    tables = {title.split(" (")[0]: (header, rows) for title, header, rows in metric_tables(METRICS)}
    assert tables["Run"][1] == [["split", "val"], ["checkpoint", "runs/demo/checkpoints/last.pt"]]
    header, rows = tables["Detection"]
    assert header[1:3] == ["mAP", "NDS"] and rows[0][:3] == ["all", "0.3125", "0.4000"] and rows[0][5] == "-"
    assert rows[1][0] == "overlap (5 gt)"
    assert tables["Detection per class"][1][0][:2] == ["car", "0.7000"]
    header, rows = tables["Detection AP by distance from the ego, and at 2 m across the line of sight"]
    assert header == ["class", "AP 0-20m", "AP 30-50m", "AP@2m", "AP@2m across"]
    assert rows == [["car", "0.9000", "-", "0.1250", "0.6250"], ["mAP (classes present)", "0.9000", "-", "", ""]]
    assert tables["Map segmentation IoU at threshold 0.5"][1][-1] == ["mean", "0.5312"]
    assert ["memory.peak_gb", "1.5000"] in tables["timing"][1]


def test_write_report_markdown_and_self_contained_html(tmp_path) -> None:
    run = tmp_path / "run"
    pics = pictures(run)
    md_path, html_path = write_report(run, METRICS, pics)
    assert (md_path, html_path) == (run / "report.md", run / "report.html")
    md = md_path.read_text()
    assert "| all | 0.3125 | 0.4000 |" in md
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links == ["pics/bev.png", "pics/index3_bev.png"]
    assert all((run / link).is_file() for link in links)
    page = html_path.read_text()
    sources = re.findall(r"src='([^']+)'", page)
    assert len(sources) == 2 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert base64.b64decode(sources[0].split(",", 1)[1]) == pics[0].read_bytes()
    assert "href=" not in page and "<td>0.8125</td>" in page
    assert md.count("*BEV prediction: boxes filled") == 1 and md.count("*Sample 3 of the split. BEV prediction") == 1


def test_write_report_rejects_missing_picture(tmp_path) -> None:
    with pytest.raises(UserError, match="pictures: .*missing.png not found"):
        write_report(tmp_path, METRICS, [tmp_path / "missing.png"])


def test_run_pictures_from_log(tmp_path) -> None:
    records = [{"kind": "train", "step": s, "epoch": 0, "lr": 0.1, "loss": 1.0 / s, "samples_per_s": 2.0} for s in range(1, 6)]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    made = run_pictures(tmp_path, eval_dir=tmp_path / "no-eval")
    assert made == [tmp_path / "pictures" / "curves.png"] and made[0].stat().st_size > 1000
