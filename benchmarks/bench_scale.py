"""Scale simulation: index a ~2,000-sample synthetic root and project to nuScenes trainval (34,149 samples).

    .venv/bin/python benchmarks/bench_scale.py [--root DIR] [--scenes 50] [--samples-per-scene 40]
        [--workers 2] [--out runs/bench/scale.json]

What it builds (or reuses with --root): a synthetic nuScenes-format root of ``scenes`` x
``samples_per_scene`` key frames, 6 cameras and a 10 x 10-block town (a map of a few thousand
polygons), with small images (indexing reads image headers, not pixels). Its tables are then
inflated to trainval's proportions: every sample gets as many sample_data and ego_pose records as
trainval has per sample (77: the camera, lidar and radar sweeps, non-key-frames the index never
reads), so that the devkit's database weighs per sample what the real one does.

What it measures, each in a fresh process (memory: the proportional set size of the process and
its children, sampled every 0.1 s, so forked workers sharing pages count once):

    devkit      NuScenes(version, root): load time and memory, and the memory after release
                (what a training process holds between evaluations: nothing)
    index       ego3rt.data.index.build_index of the training split: serial (index_workers=1) and
                with ``workers`` processes: time and peak memory per sample, disk per sample

and projects them to trainval: time and memory scale with the samples (the devkit's with its
tables' records: 2,631,083 sample_data and ego_pose, 1,166,187 sample_annotation, 64,386
instances); time with W workers is the measured serial part plus the parallel part over W.
Caveats: a synthetic town is simpler than a real city (fewer, simpler polygons per patch), and
this machine is shared and slow; read the projections as orders of magnitude, not promises.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TRAINVAL = {"sample": 34_149, "sample_data": 2_631_083, "ego_pose": 2_631_083, "sample_annotation": 1_166_187,
            "instance": 64_386, "calibrated_sensor": 10_200, "scene": 850}
TRAIN_SAMPLES, VAL_SAMPLES = 28_130, 6_019
SWEEPS_PER_SAMPLE = TRAINVAL["sample_data"] / TRAINVAL["sample"]  # 77.0


def pss_kb(pid: int) -> int:
    """Proportional set size of ``pid`` and all its descendants (kB), from /proc."""
    total, stack = 0, [pid]
    while stack:
        p = stack.pop()
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
                    break
            for task in Path(f"/proc/{p}/task").iterdir():
                stack.extend(int(c) for c in (task / "children").read_text().split())
        except (OSError, ValueError):
            continue
    return total


class PeakMemory:
    """Samples the PSS of this process tree every ``every`` seconds in a thread; ``peak_mb`` after ``stop``."""

    def __init__(self, every: float = 0.1) -> None:
        self.peak, self.every, self._stop = 0, every, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, pss_kb(os.getpid()))
            time.sleep(self.every)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, pss_kb(os.getpid()))
        return self.peak / 1024


def generate_root(folder: Path, scenes: int, per_scene: int, workers: int) -> dict:
    from ego3rt.synth import generate, load_synth_config

    cfg = load_synth_config(None, [f"scenes={scenes}", f"samples_per_scene={per_scene}", f"val_scenes={max(1, scenes // 6)}",
                                   "image_size=[160, 90]", "blocks=[10, 10]", "lidar_beams=4", "lidar_azimuth_steps=64",
                                   f"workers={workers}", "image_noise=0"])
    start = time.perf_counter()
    world = generate(folder, cfg)
    return {"seconds": time.perf_counter() - start, "version": world.version, "train_split": cfg.train_split,
            "val_split": cfg.val_split}


def inflate_sweeps(root: Path, version: str) -> dict:
    """Add non-key-frame sample_data (and their ego_pose) records up to trainval's 77 per sample, once."""
    folder = root / version
    marker = folder / ".sweeps"
    if marker.exists():
        return json.loads(marker.read_text())
    sample_data = json.loads((folder / "sample_data.json").read_text())
    ego_pose = json.loads((folder / "ego_pose.json").read_text())
    poses = {p["token"]: p for p in ego_pose}
    keyframes = [sd for sd in sample_data if sd["is_key_frame"]]
    samples = len({sd["sample_token"] for sd in sample_data})
    per_sample = len(sample_data) / samples
    copies = max(0, round((SWEEPS_PER_SAMPLE - per_sample) / (len(keyframes) / samples)))  # per key frame
    added = 0
    for sd in keyframes:
        for k in range(copies):
            pose = dict(poses[sd["ego_pose_token"]], token=f"{sd['ego_pose_token']}s{k:03d}")
            pose["timestamp"] -= 50_000 * (k + 1)
            ego_pose.append(pose)
            sample_data.append(dict(sd, token=f"{sd['token']}s{k:03d}", ego_pose_token=pose["token"], is_key_frame=False,
                                    prev="", next="", timestamp=pose["timestamp"]))
            added += 1
    (folder / "sample_data.json").write_text(json.dumps(sample_data))
    (folder / "ego_pose.json").write_text(json.dumps(ego_pose))
    info = {"sample_data_per_sample_before": per_sample, "added_sweeps": added,
            "sample_data_per_sample_after": len(sample_data) / samples}
    marker.write_text(json.dumps(info))
    return info


def _child(mode: str, root: str, version: str, split: str, cache: str, workers: int) -> dict:
    """One measurement in this (fresh) process; printed as JSON by ``--child``."""
    import nuscenes.nuscenes  # noqa: F401 - the devkit's import (seconds, ~100 MB of modules) is not what is measured
    import torch

    from ego3rt.config import load_run_config
    from ego3rt.data.index import build_index
    from ego3rt.eval import devkit

    torch.set_num_threads(1)
    base = pss_kb(os.getpid()) / 1024
    if mode == "devkit":
        start = time.perf_counter()
        nusc = devkit.open_nuscenes(root, version)
        seconds = time.perf_counter() - start
        loaded = pss_kb(os.getpid()) / 1024
        counts = {name: len(getattr(nusc, name)) for name in ("sample", "sample_data", "ego_pose", "sample_annotation", "instance")}
        del nusc
        devkit.release()
        released = pss_kb(os.getpid()) / 1024
        return {"seconds": seconds, "mb": loaded - base, "mb_after_release": released - base, "records": counts}
    cfg = load_run_config("main", [f"data.dataroot={root}", f"data.version={version}", f"data.train_split={split}",
                                   f"data.cache_dir={cache}", f"data.index_workers={workers}"])
    memory = PeakMemory()
    start = time.perf_counter()
    index = build_index(cfg, split, replace=True)
    seconds = time.perf_counter() - start
    peak = memory.stop() - base
    files = {p.name: p.stat().st_size for p in index.path.iterdir()}
    return {"seconds": seconds, "samples": len(index.records), "peak_mb": peak, "base_mb": base, "files": files}


def measure(mode: str, root: Path, version: str, split: str, cache: Path, workers: int = 1) -> dict:
    command = [sys.executable, __file__, "--child", mode, str(root), version, split, str(cache), str(workers)]
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if done.returncode != 0:
        raise SystemExit(f"{mode} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def project(devkit: dict, serial: dict, parallel: dict, workers: int) -> dict:
    """Trainval projections from the measurements (see the module docstring)."""
    n = serial["samples"]
    per_sample_serial = (serial["seconds"] - devkit["seconds"]) / n
    per_sample_parallel = (parallel["seconds"] - devkit["seconds"]) / n
    # serial = a + b, parallel = a + b / W  ->  b = (serial - parallel) W / (W - 1), a = serial - b
    b = max(0.0, (per_sample_serial - per_sample_parallel) * workers / (workers - 1))
    a = max(0.0, per_sample_serial - b)
    records = devkit["records"]
    mb_per = {"sample_data+ego_pose": devkit["mb"] / (records["sample_data"] + records["ego_pose"] + records["sample_annotation"])}
    devkit_mb = mb_per["sample_data+ego_pose"] * (TRAINVAL["sample_data"] + TRAINVAL["ego_pose"] + TRAINVAL["sample_annotation"])
    devkit_s = devkit["seconds"] / (records["sample_data"] + records["ego_pose"] + records["sample_annotation"]) * \
        (TRAINVAL["sample_data"] + TRAINVAL["ego_pose"] + TRAINVAL["sample_annotation"])
    disk = sum(serial["files"].values()) / n
    total = TRAINVAL["sample"]

    def minutes(w: int) -> float:
        return (devkit_s * 2 + total * (a + b / w)) / 60  # train and val indices: the devkit opened twice

    index_mb = (serial["peak_mb"] - devkit["mb"]) / n
    return {
        "per_sample_ms": {"serial": per_sample_serial * 1e3, f"{workers}_workers": per_sample_parallel * 1e3,
                          "serial_part": a * 1e3, "parallel_part": b * 1e3},
        "trainval_minutes": {"1_worker": minutes(1), f"{workers}_workers": minutes(workers), "8_workers": minutes(8),
                             "16_workers": minutes(16)},
        "trainval_devkit": {"load_s": devkit_s, "memory_gb": devkit_mb / 1024},
        "trainval_index_peak_memory_gb": {"serial": (devkit_mb + index_mb * total) / 1024,
                                          f"{workers}_workers": (devkit_mb + (parallel["peak_mb"] - devkit["mb"]) / n * total) / 1024},
        "trainval_disk_gb": {"per_sample_kb": disk / 1024, "train": disk * TRAIN_SAMPLES / 2**30, "val": disk * VAL_SAMPLES / 2**30},
    }


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        mode, root, version, split, cache, workers = sys.argv[2:8]
        print(json.dumps(_child(mode, root, version, split, cache, int(workers))))
        return 0
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=None, help="a root generated by an earlier run (kept); default: a temporary one")
    parser.add_argument("--scenes", type=int, default=50)
    parser.add_argument("--samples-per-scene", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2, help="index_workers of the parallel measurement (and of synth)")
    parser.add_argument("--out", default=str(ROOT / "runs" / "bench" / "scale.json"))
    args = parser.parse_args()
    root = Path(args.root) if args.root else Path(tempfile.mkdtemp(prefix="bench_scale_")) / "world"
    info_file = root / "bench_scale.json"
    if info_file.exists():
        generated = json.loads(info_file.read_text())
    else:
        generated = generate_root(root, args.scenes, args.samples_per_scene, args.workers)
        info_file.write_text(json.dumps(generated))
    sweeps = inflate_sweeps(root, generated["version"])
    cache = root.parent / f"{root.name}_cache"
    devkit = measure("devkit", root, generated["version"], generated["train_split"], cache)
    serial = measure("index", root, generated["version"], generated["train_split"], cache, workers=1)
    parallel = measure("index", root, generated["version"], generated["train_split"], cache, workers=args.workers)
    projection = project(devkit, serial, parallel, args.workers)
    result = {"benchmark": "scale", "root": str(root), "generated": generated, "sweeps": sweeps, "devkit": devkit,
              "index_serial": serial, f"index_{args.workers}_workers": parallel, "projection": projection}
    n = serial["samples"]
    print(f"root: {n} training samples ({sum(devkit['records'].values())} devkit records), generated in {generated['seconds'] / 60:.1f} min")
    print(f"devkit: {devkit['seconds']:.1f} s, {devkit['mb']:.0f} MB loaded, {devkit['mb_after_release']:.0f} MB after release")
    print(f"index serial: {serial['seconds']:.1f} s ({projection['per_sample_ms']['serial']:.1f} ms/sample), peak {serial['peak_mb']:.0f} MB")
    print(f"index {args.workers} workers: {parallel['seconds']:.1f} s ({projection['per_sample_ms'][f'{args.workers}_workers']:.1f} ms/sample), "
          f"peak {parallel['peak_mb']:.0f} MB")
    print("trainval projection: " + ", ".join(f"{k} {v:.1f} min" for k, v in projection["trainval_minutes"].items()))
    print(f"trainval devkit: {projection['trainval_devkit']['load_s']:.0f} s, {projection['trainval_devkit']['memory_gb']:.1f} GB; "
          f"index peak memory (serial) {projection['trainval_index_peak_memory_gb']['serial']:.1f} GB; disk "
          f"{projection['trainval_disk_gb']['train']:.1f} GB (train) + {projection['trainval_disk_gb']['val']:.1f} GB (val)")
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
