"""MVAA at the paper's shapes: sparse (visible pairs only) against the dense reference, same run.

20,480 eyes (80 x 256 polar grid at 0.8 m) traced into the real nuScenes n008 rig at 1500x900
padded to 1504x928; 3 scales at strides 8/16/32; 8 heads, 3 points, 256 channels. Forward and
forward+backward: median wall time and peak extra resident memory (each measurement in its own
process, so the peak belongs to that run alone). Three implementations:

* dense: the reference (every eye in every view, masked softmax, plain autograd sampling);
* dense-fused: the same dense formulation through the fused projection + sampling of
  :func:`ego3rt.model.fused_sampling.sample_sum`, to show what the sparsity alone buys;
* sparse: what the model runs (visible pairs only, fused sampling).

``--fraction`` keeps only the first rings' share of the eyes for machines too small for the full shapes.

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
    reference, visible, attend, _ = trace_back(eyes, cameras)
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


def dense_fused(mvaa, query, reference, attend, features):
    """The dense formulation (all eyes in all views, masked softmax) through sample_sum, one segment per camera."""
    from ego3rt.model.fused_sampling import sample_sum

    b, q, c = query.shape
    n = attend.shape[1]
    h, l, k = mvaa.heads, mvaa.scales, mvaa.points
    locations = mvaa.dense_locations(query, reference, attend, features)  # b q n h l k 2
    weights = mvaa.dense_weights(query, attend)  # b q n h l k
    grids = (2 * locations - 1).permute(3, 0, 2, 1, 4, 5, 6).reshape(h, b * n * q, l, k, 2)
    weights = weights.permute(3, 0, 2, 1, 4, 5).reshape(h, b * n * q, l, k)
    segments = [(i * q, (i + 1) * q, i) for i in range(b * n)]  # camera i of the (b n) maps
    maps = [f.reshape(b * n, c, *f.shape[-2:]) for f in features]
    out = sample_sum(maps, grids, weights, segments, (mvaa.value_proj.weight, mvaa.value_proj.bias))  # h c' (b n q)
    return mvaa.output_proj(out.reshape(c, b, n, q).sum(2).permute(1, 2, 0))


def measure_one(impl: str, mode: str, fraction: float, repeats: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    mvaa, query, reference, attend, features, stats = build_case(fraction)
    if mode == "forward+backward":
        query.requires_grad_(True)
        for f in features:
            f.requires_grad_(True)
    base = rss_kb()
    times = []
    for _ in range(repeats + 1):  # the first run warms the allocator up and is not timed
        start = time.perf_counter()
        with torch.set_grad_enabled(mode != "forward"):
            if impl == "dense-fused":
                out = dense_fused(mvaa, query, reference, attend, features)
            else:
                out = mvaa(query, reference, attend, features, dense=impl == "dense")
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
    from ego3rt.eval.results import finite_json, write_json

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
    impls = ("dense", "dense-fused", "sparse")
    rows = []
    for mode in ("forward", "forward+backward"):
        for impl in impls:
            cmd = [sys.executable, __file__, "--one", impl, mode, "--fraction", str(args.fraction),
                   "--repeats", str(args.repeats), "--threads", str(args.threads)]
            done = subprocess.run(cmd, check=True, capture_output=True, text=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    first = rows[0]
    print(f"MVAA, {first['eyes']} eyes x 6 cameras x 3 scales (1504x928, strides 8/16/32), 8 heads, 3 points, 256 ch; "
          f"{first['attended_pairs']} attended pairs of {first['dense_pairs']} ({first['seen_nowhere']} eyes seen nowhere); "
          f"{args.threads} threads, median of {args.repeats} after one warm-up run")
    print(f"{'mode':<18} {'impl':<12} {'time s':>8} {'peak MB':>9} {'speed-up':>9} {'memory':>8}  same output as dense")
    result = {"fraction": args.fraction, "threads": args.threads, "rows": rows, "ratios": {}}
    for mode in ("forward", "forward+backward"):
        by_impl = {r["impl"]: r for r in rows if r["mode"] == mode}
        dense = by_impl["dense"]
        ratios = {}
        for r in by_impl.values():
            speedup = dense["seconds"] / r["seconds"]
            memory = r["peak_extra_mb"] / max(dense["peak_extra_mb"], 1e-9)
            same = abs(dense["checksum"] - r["checksum"]) <= 1e-4 * abs(dense["checksum"])
            ratios[r["impl"]] = {"dense_over_time": speedup, "over_dense_memory": memory, "same_output": same}
            print(f"{mode:<18} {r['impl']:<12} {r['seconds']:8.3f} {r['peak_extra_mb']:9.1f} {speedup:8.2f}x {memory:7.2f}x  {same}")
        fused = by_impl["dense-fused"]
        ratios["sparse_vs_dense_fused"] = {"time": fused["seconds"] / by_impl["sparse"]["seconds"],
                                           "memory": by_impl["sparse"]["peak_extra_mb"] / max(fused["peak_extra_mb"], 1e-9)}
        print(f"{'':<18} sparse vs dense-fused (the sparsity alone): {ratios['sparse_vs_dense_fused']['time']:.2f}x faster, "
              f"{ratios['sparse_vs_dense_fused']['memory']:.2f}x the memory")
        result["ratios"][mode] = ratios
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
