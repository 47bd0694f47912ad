"""Shared by the inference tests: seeded tiny checkpoints, a root with one camera dropped, a sample's images."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import torch

VAL = "synth_val"


def make_checkpoint(run: Path, world, *overrides: str, seed: int = 0) -> Path:
    """A run folder holding an untrained tiny model (weights seeded) configured for ``world``."""
    from ego3rt.config import load_run_config
    from ego3rt.model import build_model
    from ego3rt.train.checkpoint import save_checkpoint

    cfg = load_run_config("tiny", [
        f"data.dataroot={world.dataroot}", f"data.version={world.version}", "data.train_split=synth_train",
        f"data.val_split={VAL}", "data.resize_hw=[56, 100]", f"data.cache_dir={run / 'cache'}", "train.workers=0",
        "eval.precision=fp32", *overrides,
    ])
    torch.manual_seed(seed)
    save_checkpoint(run, build_model(cfg).state_dict(), {}, cfg, step=0, epoch=0, best=True)
    return run


def drop_camera(root: Path, version: str, channel: str, out: Path) -> Path:
    """A copy of ``root``'s tables without ``channel``'s sample_data (images and maps linked): a rig without it."""
    tables = out / version
    shutil.copytree(Path(root) / version, tables)
    for name in ("samples", "sweeps", "maps"):
        if (Path(root) / name).exists():
            (out / name).symlink_to(Path(root) / name)
    sensors = {s["token"] for s in json.loads((tables / "sensor.json").read_text()) if s["channel"] == channel}
    calibrations = {c["token"] for c in json.loads((tables / "calibrated_sensor.json").read_text()) if c["sensor_token"] in sensors}
    rows = json.loads((tables / "sample_data.json").read_text())
    (tables / "sample_data.json").write_text(json.dumps([r for r in rows if r["calibrated_sensor_token"] not in calibrations]))
    return out


def sample_images(root: Path, record: dict) -> dict[str, np.ndarray]:
    """{channel: (H, W, 3) uint8} of an index record's cameras, read as the dataset reads them."""
    from ego3rt.data.images import read_image

    return {cam["channel"]: read_image(Path(root) / cam["filename"], cam["hw"]) for cam in record["images"]}


def sample_record_of(root: Path, version: str, token: str, predictor) -> dict:
    """The index record of sample ``token`` for the predictor's cameras (missing ones left out)."""
    from ego3rt.data.records import sample_record
    from ego3rt.eval.devkit import open_nuscenes

    nusc = open_nuscenes(root, version)
    return sample_record(nusc, token, predictor.cameras, predictor.cfg.grid.det, allow_missing=True)


def assert_same_results(ours: list[dict], theirs: list[dict], atol: float = 1e-5) -> None:
    """Two lists of devkit result boxes agree box by box (same class, values within ``atol``)."""
    assert len(ours) == len(theirs) > 0
    for a, b in zip(ours, theirs):
        assert a["detection_name"] == b["detection_name"] and a["attribute_name"] == b["attribute_name"]
        assert abs(a["detection_score"] - b["detection_score"]) <= atol
        for key in ("translation", "size", "rotation", "velocity"):
            np.testing.assert_allclose(a[key], b[key], atol=atol, rtol=0, err_msg=key)
