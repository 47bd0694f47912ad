"""MVAA at the paper's shapes: sparse (visible pairs only) against the dense reference, same run.

20,480 eyes (80 x 256 polar grid at 0.8 m) traced into the real nuScenes n008 rig at 1500x900
padded to 1504x928; 3 scales at strides 8/16/32; 8 heads, 3 points, 256 channels. Forward and
forward+backward: median wall time and peak extra resident memory (each measurement in its own
process, so the peak belongs to that run alone). The "shared" row is the value projection of every
pixel, which both implementations need; ratios without it are printed too. ``--fraction`` keeps only the first rings' share
of the eyes for machines too small for the full shapes.

    python benchmarks/bench_mvaa.py [--fraction 1.0] [--repeats 3] [--out runs/bench/bench_mvaa.json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch


def rss_kb() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def build_case(fraction: float, seed: int = 0):
    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.grid import PolarGrid
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.model.mvaa import MVAA
    from ego3rt.model.tracing import trace_back

    torch.manual_seed(seed)
    rig = load_rig().resized(1500, 900)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
    cameras = CameraRig(k, e, (928, 1504), torch.ones(1, 6, dtype=torch.bool))
    rings = max(1, round(80 * fraction))
    eyes = PolarGrid(80, 256).eye_positions()[:rings].reshape(-1, 3)
    reference, visible, attend = trace_back(eyes, cameras)
    dim = 256
    mvaa = MVAA(dim, heads=8, views=6, scales=3, points=3)
    with torch.no_grad():  # trained-like offsets and weights, so that the views matter
        mvaa.sampling_offsets.weight.normal_(0, 0.02)
        mvaa.attention_weights.weight.normal_(0, 0.02)
    query = torch.randn(1, eyes.shape[0], dim)
    features = [torch.randn(1, 6, dim, 928 // s, 1504 // s) for s in (8, 16, 32)]
    stats = {"eyes": eyes.shape[0], "visible_pairs": int(visible.sum()), "attended_pairs": int(attend.sum()),
             "dense_pairs": eyes.shape[0] * 6, "seen_nowhere": int((~visible.any(1)).sum())}
    return mvaa, query, reference, attend, features, stats


def measure_one(impl: str, mode: str, fraction: float, repeats: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    mvaa, query, reference, attend, features, stats = build_case(fraction)
    dense = impl == "dense"
    if mode == "forward+backward":
        query.requires_grad_(True)
        for f in features:
            f.requires_grad_(True)
    value_grads = [torch.ones(1, 6 * 256 * (928 // st) * (1504 // st)).view(6 * 8, 32, 928 // st, 1504 // st) for st in (8, 16, 32)]
    base = rss_kb()
    times = []
    for _ in range(repeats + 1):  # the first run warms the allocator up and is not timed
        start = time.perf_counter()
        with torch.set_grad_enabled(mode != "forward"):
            if impl == "shared":  # the value projection of every pixel, which both implementations need
                values = mvaa._values(features)
                out = torch.stack([v.mean() for v in values])
                if mode != "forward":
                    torch.autograd.backward(values, value_grads)
                del values
            else:
                out = mvaa(query, reference, attend, features, dense=dense)
                if mode != "forward":
                    out.square().mean().backward()
        times.append(time.perf_counter() - start)
        checksum = float(out.detach().double().abs().sum())
        del out
        query.grad = None
        for f in features:
            f.grad = None
        mvaa.zero_grad(set_to_none=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"impl": impl, "mode": mode, "seconds": statistics.median(times[1:]), "peak_extra_mb": (peak - base) / 1024,
            "checksum": checksum, **stats}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fraction", type=float, default=1.0, help="share of the 80 rings of eyes to use")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default="runs/bench/bench_mvaa.json")
    parser.add_argument("--one", nargs=2, metavar=("IMPL", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure_one(*args.one, args.fraction, args.repeats, args.threads)))
        return 0
    rows = []
    for mode in ("forward", "forward+backward"):
        for impl in ("dense", "sparse", "shared"):
            cmd = [sys.executable, __file__, "--one", impl, mode, "--fraction", str(args.fraction),
                   "--repeats", str(args.repeats), "--threads", str(args.threads)]
            done = subprocess.run(cmd, check=True, capture_output=True, text=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    first = rows[0]
    print(f"MVAA, {first['eyes']} eyes x 6 cameras x 3 scales (1504x928, strides 8/16/32), 8 heads, 3 points, 256 ch; "
          f"{first['attended_pairs']} attended pairs of {first['dense_pairs']} ({first['seen_nowhere']} eyes seen nowhere); "
          f"{args.threads} threads, median of {args.repeats} after one warm-up run")
    print(f"{'mode':<18} {'impl':<7} {'time s':>8} {'peak MB':>9} {'speed-up':>9} {'memory':>8}  same output")
    result = {"fraction": args.fraction, "threads": args.threads, "rows": rows, "ratios": {}}
    for mode in ("forward", "forward+backward"):
        dense, sparse, shared = [r for r in rows if r["mode"] == mode]
        speedup = dense["seconds"] / sparse["seconds"]
        memory = sparse["peak_extra_mb"] / max(dense["peak_extra_mb"], 1e-9)
        # The same ratios without the value projection both pay (time and memory of that part alone).
        rest = sparse["seconds"] - shared["seconds"], dense["peak_extra_mb"] - shared["peak_extra_mb"]
        speedup_rest = (dense["seconds"] - shared["seconds"]) / rest[0] if rest[0] > 0 else float("nan")
        memory_rest = (sparse["peak_extra_mb"] - shared["peak_extra_mb"]) / rest[1] if rest[1] > 0 else float("nan")
        same = abs(dense["checksum"] - sparse["checksum"]) <= 1e-4 * abs(dense["checksum"])
        result["ratios"][mode] = {"dense_over_sparse_time": speedup, "sparse_over_dense_memory": memory, "same_output": same,
                                  "dense_over_sparse_time_without_shared": speedup_rest,
                                  "sparse_over_dense_memory_without_shared": memory_rest}
        for r in (dense, sparse, shared):
            ratio = {"dense": f"{'1.00x':>9} {'1.00x':>8}", "sparse": f"{speedup:8.2f}x {memory:7.2f}x  {same}",
                     "shared": f"{speedup_rest:8.2f}x {memory_rest:7.2f}x  (sparse vs dense without the shared part)"}[r["impl"]]
            print(f"{mode:<18} {r['impl']:<7} {r['seconds']:8.3f} {r['peak_extra_mb']:9.1f} {ratio}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
