"""Whole-model forward time per preset on this machine (inference, batch 1, 6 cameras), main = reference.

With ``--backward``: a training step's forward + backward instead (train mode, the loss a sum of
squares of the head outputs), which is where activation memory shows; ``--set`` applies config
overrides to every preset, e.g. ``--set model.backbone.frozen_stages=4`` to leave the backbone's
activations out (on this 24 GB machine the full main preset does not fit with backward).

Input size: the preset's ``data.resize_hw`` padded to ``data.pad_divisor`` when set, else the
paper's (1500x900 -> 1504x928 for main and effb0_seg, 1280x768 for r101_1280 and light). Cameras:
the real nuScenes n008 rig scaled to that size. Each preset runs in its own process (peak memory).

    python benchmarks/bench_model.py [--presets main,r101_1280,light,effb0_seg,tiny] [--repeats 1]
                                     [--backward] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

import torch

PAPER_INPUT = {"main": (900, 1500), "effb0_seg": (900, 1500), "r101_1280": (768, 1280), "light": (768, 1280), "tiny": (64, 96)}


def measure_one(preset: str, repeats: int, threads: int, backward: bool = False, overrides: list[str] = ()) -> dict:
    from ego3rt.config import load_run_config
    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.model import build_model

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = load_run_config(preset, list(overrides))
    h, w = getattr(cfg.data, "resize_hw", None) or PAPER_INPUT.get(preset, (900, 1500))
    divisor = getattr(cfg.data, "pad_divisor", 32) or 1
    ph, pw = math.ceil(h / divisor) * divisor, math.ceil(w / divisor) * divisor
    rig = load_rig().resized(w, h)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
    n = k.shape[1]
    cameras = CameraRig(k, e, (ph, pw), torch.ones(1, n, dtype=torch.bool))
    images = torch.randn(1, n, 3, ph, pw)
    model = build_model(cfg).train(backward)
    params = sum(p.numel() for p in model.parameters())
    times = []
    with torch.set_grad_enabled(backward):
        for _ in range(repeats):
            start = time.perf_counter()
            out = model(images, cameras)
            if backward:
                heads = [x for task in out.det for x in task.values()] + ([out.seg] if out.seg is not None else [])
                sum(x.float().square().mean() for x in heads).backward()
                model.zero_grad(set_to_none=True)
            del out
            times.append(time.perf_counter() - start)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"preset": preset, "input_hw": [ph, pw], "eyes": list(model.eyes.shape), "bev_hw": list(cfg.grid.det.shape),
            "params_m": params / 1e6, "seconds": min(times), "peak_rss_mb": peak_mb}


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="main,r101_1280,light,effb0_seg,tiny")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default="runs/bench/bench_model.json")
    parser.add_argument("--backward", action="store_true", help="forward + backward of a training step instead of inference")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for every preset (repeatable)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure_one(args.one, args.repeats, args.threads, args.backward, args.overrides)))
        return 0
    rows = []
    for preset in args.presets.split(","):
        cmd = [sys.executable, __file__, "--one", preset, "--repeats", str(args.repeats), "--threads", str(args.threads),
               *(["--backward"] if args.backward else []), *[f"--set={o}" for o in args.overrides]]
        done = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
        if done.returncode != 0:  # e.g. killed for memory (-9): say so and go on with the other presets
            print(f"{preset}: failed with exit code {done.returncode} {done.stderr.strip().splitlines()[-1:]}")
            continue
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    if not rows:
        return 1
    reference = next((r for r in rows if r["preset"] == "main"), rows[0])
    what = "forward + backward (train mode)" if args.backward else "forward, no grad"
    print(f"Ego3RT {what}, batch 1 x 6 cameras, {args.threads} threads, best of {args.repeats} "
          f"(ratio = time / {reference['preset']}'s){'; overrides ' + ' '.join(args.overrides) if args.overrides else ''}")
    print(f"{'preset':<10} {'input':>10} {'eyes':>8} {'BEV':>8} {'params M':>9} {'time s':>8} {'ratio':>6} {'peak MB':>8}")
    for r in rows:
        r["ratio_to_reference"] = r["seconds"] / reference["seconds"]
        print(f"{r['preset']:<10} {'x'.join(map(str, r['input_hw'][::-1])):>10} {'x'.join(map(str, r['eyes'])):>8} "
              f"{'x'.join(map(str, r['bev_hw'])):>8} {r['params_m']:9.2f} {r['seconds']:8.2f} {r['ratio_to_reference']:6.2f} {r['peak_rss_mb']:8.0f}")
    result = {"threads": args.threads, "backward": args.backward, "overrides": args.overrides, "rows": rows}
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
