"""The index cache: built once, rebuilt when its inputs change, the same from forked workers, and
no temporaries left by builds that were killed."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from ego3rt.data import NuScenesDataset
from test_data_world import VERSION, handmade_config, make_world


def test_index_is_cached_and_rebuilt_when_the_grid_or_a_table_changes(tmp_path: Path) -> None:
    root = make_world(tmp_path)
    first = NuScenesDataset(handmade_config(root), "hm_train", train=False)
    assert first.index.built
    second = NuScenesDataset(handmade_config(root), "hm_train", train=False)
    assert not second.index.built and second.index.path == first.index.path
    assert [r["token"] for r in second.records] == [r["token"] for r in first.records]
    coarse = NuScenesDataset(handmade_config(root, "grid.seg_resolution=0.8"), "hm_train", train=False)
    assert coarse.index.built and coarse.index.path != first.index.path and coarse[0].maps.shape == (5, 40, 40)
    table = root / VERSION / "sample_annotation.json"
    stat = table.stat()
    os.utime(table, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    assert NuScenesDataset(handmade_config(root), "hm_train", train=False).index.built
    # a damaged cache file is rebuilt, never trusted
    path = NuScenesDataset(handmade_config(root), "hm_train", train=False).index.path
    (path / "index.pt").write_bytes(b"garbage")
    again = NuScenesDataset(handmade_config(root), "hm_train", train=False)
    assert again.index.built and len(again) == 2
    # --rebuild replaces a valid index (e.g. after images were replaced, which the fingerprint does not see)
    from ego3rt.data.index import load_index

    (path / "stale").write_text("from the old build")
    rebuilt = load_index(handmade_config(root), "hm_train", rebuild=True)
    assert rebuilt.built and rebuilt.path == path and not (path / "stale").exists()
    assert not list(path.parent.glob("*.tmp-*"))  # no temporary folders left behind


def test_index_workers_give_the_serial_records_and_map_targets(tiny_world) -> None:
    from ego3rt.config import load_run_config
    from ego3rt.data.index import _index_samples
    from ego3rt.data.tables import open_map, open_nuscenes

    cfg = load_run_config("tiny", [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}"])
    nusc = open_nuscenes(tiny_world.dataroot, tiny_world.version)
    tokens = [s["token"] for s in nusc.sample] * 8  # 64 jobs: enough to fork
    maps = {"boston-seaport": open_map(tiny_world.dataroot, "boston-seaport", "log")}
    state = dict(nusc=nusc, maps=maps, cameras=cfg.data.cameras, det_grid=cfg.grid.det, seg_grid=cfg.grid.seg, allow_missing=False)
    serial = list(_index_samples(tokens, 1, "serial", **state))
    parallel = list(_index_samples(tokens, 2, "parallel", **state))
    assert len(parallel) == 64 and all(status == "ok" for status, _, _ in parallel)
    for (_, a, map_a), (_, b, map_b) in zip(serial, parallel):
        assert np.array_equal(map_a, map_b) and a["token"] == b["token"]
        assert torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["images"][3]["bev_from_cam"], b["images"][3]["bev_from_cam"])
    assert len({m.tobytes() for _, _, m in serial}) == len(nusc.sample)  # the poses really differ


def test_index_build_removes_the_temporaries_of_dead_builds(tmp_path: Path) -> None:
    """A build killed mid-write (SIGTERM, SIGKILL) leaves its <index>.tmp-<host>-<pid>; the next build on
    that host removes it, and keeps the one of a build that still runs and any of another host (a cache
    on a shared filesystem: a pid means nothing elsewhere)."""
    import socket
    import subprocess
    import sys

    from ego3rt.data.index import cache_root, fingerprint

    root = make_world(tmp_path / "root")
    cfg = handmade_config(root)
    final = cache_root(cfg) / f"{cfg.data.version}_hm_val_{fingerprint(cfg, 'hm_val', False)[:16]}"
    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    host, dead_pid = socket.gethostname(), int(finished.stdout)
    dead = final.with_name(f"{final.name}.tmp-{host}-{dead_pid}")
    running = final.with_name(f"{final.name}.tmp-{host}-{os.getppid()}")
    elsewhere = final.with_name(f"{final.name}.tmp-{host}x-{dead_pid}")
    for folder in (dead, running, elsewhere):
        (folder / "half").mkdir(parents=True)
    dataset = NuScenesDataset(cfg, "hm_val", train=False)
    assert dataset.index.built and dataset.index.path == final
    assert not dead.exists() and running.is_dir() and elsewhere.is_dir()


def test_cache_folder_from_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ego3rt.data.index import cache_root

    root = make_world(tmp_path / "root")
    monkeypatch.setenv("EGO3RT_CACHE", str(tmp_path / "elsewhere"))
    cfg = handmade_config(root, "data.cache_dir=")
    assert cache_root(cfg) == tmp_path / "elsewhere"
    dataset = NuScenesDataset(cfg, "hm_val", train=False)
    assert dataset.index.path.parent == tmp_path / "elsewhere" and dataset.index.built
    monkeypatch.delenv("EGO3RT_CACHE")
    assert cache_root(cfg) == root / ".ego3rt_cache"
