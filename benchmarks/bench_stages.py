"""Per-stage time and achieved GFLOP/s of a preset's forward, against this machine's measured matmul peak.

For fp32 and bf16 autocast in the same run: the peak is the best of several ``torch.mm`` of
``--peak-size`` square matrices in that dtype on ``--threads`` threads; the stages are the model's
modules (backbone; image encoder = projections + deformable encoder layers; decoder = tracing + back
tracing decoder; polar -> BEV; BEV encoder; heads), timed by module hooks on one forward (batch 1, the
n008 rig's 6 cameras at the preset's input size, no grad). FLOPs come from a second, untimed forward
under ``torch.utils.flop_counter`` (convolutions, matmuls; DCNv2 counted as its convolution) with the
profiler on, which also says where each stage's time goes: its share in convolution / matmul kernels
("dense share"), their GFLOP/s alone, and the largest other ops. ``grid_sample`` and the other
gather-bound ops do no counted FLOPs: their stages show a low GFLOP/s by nature.

    python benchmarks/bench_stages.py [--preset main] [--precisions fp32,bf16] [--threads 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import defaultdict

import torch

STAGES = ("backbone", "image encoder", "decoder", "polar->BEV", "BEV encoder", "heads")
DENSE_OPS = ("convolution", "conv2d", "addmm", "matmul", "bmm", "baddbmm", "aten::mm", "linear", "deform_conv2d", "einsum")
PAPER_INPUT = {"main": (900, 1500), "effb0_seg": (900, 1500), "r101_1280": (768, 1280), "light": (768, 1280), "tiny": (64, 96)}


def matmul_peak(dtype: torch.dtype, size: int, repeats: int = 5) -> float:
    """Best GFLOP/s of a square matmul in ``dtype``."""
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    torch.mm(a, b)
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def build(preset: str):
    from ego3rt.config import load_run_config
    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.model import build_model

    torch.manual_seed(0)
    cfg = load_run_config(preset)
    h, w = cfg.data.resize_hw or PAPER_INPUT.get(preset, (900, 1500))
    d = cfg.data.pad_divisor
    ph, pw = math.ceil(h / d) * d, math.ceil(w / d) * d
    rig = load_rig().resized(w, h)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
    cameras = CameraRig(k, e, (ph, pw), torch.ones(1, k.shape[1], dtype=torch.bool))
    model = build_model(cfg).eval().requires_grad_(False)
    return model, torch.randn(1, k.shape[1], 3, ph, pw), cameras, (pw, ph)


class StageClock:
    """Module hooks that record when each stage starts and ends (perf_counter), and profiler ranges per stage."""

    def __init__(self, model, profile: bool = False) -> None:
        self.marks: dict[str, float] = {}
        self.handles, self.ranges = [], {}
        self.profile = profile
        modules = {"image_features": model.image_features, "backbone": model.image_features.backbone,
                   "decoder": model.decoder, "bev_encoder": model.bev_encoder}
        modules.update({k: m for k, m in (("det_head", model.det_head), ("seg_head", model.seg_head)) if m is not None})
        for name, module in modules.items():
            if module is None:
                continue
            self.handles.append(module.register_forward_pre_hook(lambda m, a, name=name: self._mark(f"{name}:start")))
            self.handles.append(module.register_forward_hook(lambda m, a, o, name=name: self._mark(f"{name}:end")))

    def _mark(self, key: str) -> None:
        self.marks[key] = time.perf_counter()
        if self.profile:
            if key.endswith(":start"):
                self.ranges[key[:-6]] = torch.autograd.profiler.record_function(f"stage:{key[:-6]}")
                self.ranges[key[:-6]].__enter__()
            else:
                self.ranges.pop(key[:-4]).__exit__(None, None, None)

    def stages(self, start: float, end: float) -> dict[str, float]:
        m = self.marks
        heads_start = min(m.get("det_head:start", math.inf), m.get("seg_head:start", math.inf))
        heads_end = max(m.get("det_head:end", -math.inf), m.get("seg_head:end", -math.inf))
        return {
            "backbone": m["backbone:end"] - m["backbone:start"],
            "image encoder": (m["image_features:end"] - m["image_features:start"]) - (m["backbone:end"] - m["backbone:start"]),
            "decoder": m["decoder:end"] - m["image_features:end"],  # tracing + decoder
            "polar->BEV": m["bev_encoder:start"] - m["decoder:end"],
            "BEV encoder": m["bev_encoder:end"] - m["bev_encoder:start"],
            "heads": heads_end - heads_start,
            "total": end - start,
        }

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def stage_of_module(name: str) -> str | None:
    """FlopCounterMode module path -> stage (None for the parents, counted through their children)."""
    parts = name.split(".")
    if len(parts) < 2:
        return None
    if parts[1] == "image_features":
        if len(parts) == 2:
            return None
        return "backbone" if parts[2] == "backbone" else "image encoder"
    return {"decoder": "decoder", "eyes": "polar->BEV", "bev_encoder": "BEV encoder", "det_head": "heads", "seg_head": "heads"}.get(parts[1])


def count_flops(model, images, cameras, dtype, timed: bool = False):
    """(FLOPs per stage, per stage {op: self CPU seconds}, stage times when ``timed`` else None) from one forward
    under the flop counter and the profiler."""
    from torch.utils.flop_counter import FlopCounterMode

    from ego3rt.model.dcn import ModulatedDeformConv2d

    dcn = defaultdict(float)

    def dcn_hook(module, args, out):  # torchvision's deform_conv2d is not in the flop counter's table
        cin, k = module.weight.shape[1], module.weight.shape[2] * module.weight.shape[3]
        dcn["backbone"] += 2.0 * out.numel() * cin * k

    handles = [m.register_forward_hook(dcn_hook) for m in model.modules() if isinstance(m, ModulatedDeformConv2d)]
    clock = StageClock(model, profile=True)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof, counter:
            start = time.perf_counter()
            model(images, cameras, check=False)
            end = time.perf_counter()
    stage_times = clock.stages(start, end) if timed else None
    clock.remove()
    for h in handles:
        h.remove()
    flops = defaultdict(float, dcn)
    for name, ops in counter.get_flop_counts().items():
        stage = stage_of_module(name)
        # count each op once: at the stage's top-level modules only (the counter credits every parent too)
        top = ".".join(name.split(".")[:3 if name.split(".")[1:2] == ["image_features"] else 2])
        if stage is not None and name == top:
            flops[stage] += sum(ops.values())
    ops_by_stage: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for event in prof.events():
        if event.name.startswith("stage:") or "PythonDispatchMode" in event.name:  # the flop counter's own overhead
            continue
        parent, stage = event.cpu_parent, None
        while parent is not None:
            if parent.name.startswith("stage:"):
                stage = parent.name[6:]
                break
            parent = parent.cpu_parent
        stage = {"image_features": "image encoder", "backbone": "backbone", "decoder": "decoder", "bev_encoder": "BEV encoder",
                 "det_head": "heads", "seg_head": "heads"}.get(stage, "polar->BEV" if stage is None else stage)
        if stage == "image encoder" and _under(event, "stage:backbone"):
            stage = "backbone"
        ops_by_stage[stage][event.name] += event.self_cpu_time_total / 1e6
    return dict(flops), {k: dict(v) for k, v in ops_by_stage.items()}, stage_times


def _under(event, name: str) -> bool:
    parent = event.cpu_parent
    while parent is not None:
        if parent.name == name:
            return True
        parent = parent.cpu_parent
    return False


def measure(model, images, cameras, dtype) -> dict[str, float]:
    clock = StageClock(model)
    with torch.no_grad(), torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
        start = time.perf_counter()
        model(images, cameras, check=False)
        end = time.perf_counter()
    clock.remove()
    return clock.stages(start, end)


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json
    from ego3rt.precision import cpu_bf16_features

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="main")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1, help="timed forwards per precision (the best is kept)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed forwards first (0 is fine for the main preset)")
    parser.add_argument("--peak-size", type=int, default=2048)
    parser.add_argument("--one-pass", action="store_true", help="time the counting forward itself (half the time for large presets)")
    parser.add_argument("--out", default="runs/bench/bench_stages.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    precisions = [p for p in args.precisions.split(",") if p == "fp32" or cpu_bf16_features()]
    model, images, cameras, size = build(args.preset)
    print(f"{args.preset} forward, batch 1 x {images.shape[1]} cameras at {size[0]}x{size[1]}, {args.threads} threads", flush=True)
    result = {"preset": args.preset, "input_wh": list(size), "threads": args.threads, "precisions": {}}
    for precision in precisions:
        dtype = torch.bfloat16 if precision == "bf16" else None
        peak = matmul_peak(dtype or torch.float32, args.peak_size)
        print(f"[{precision}] matmul peak {peak:.0f} GFLOP/s ({args.peak_size}^3)", flush=True)
        for _ in range(args.warmup):  # first calls create the oneDNN primitives of every shape
            measure(model, images, cameras, dtype)
        if args.one_pass:  # the counting forward is the timed one (its overhead is small next to large kernels)
            flops, ops, best = count_flops(model, images, cameras, dtype, timed=True)
        else:
            times = [measure(model, images, cameras, dtype) for _ in range(args.repeats)]
            best = {k: min(t[k] for t in times) for k in times[0]}
            flops, ops, _ = count_flops(model, images, cameras, dtype)
        after = matmul_peak(dtype or torch.float32, args.peak_size)  # the machine's load may drift: measure again
        print(f"[{precision}] matmul peak after the forward {after:.0f} GFLOP/s; using the larger", flush=True)
        peak = max(peak, after)
        rows = []
        for stage in (*STAGES, "total"):
            seconds = best[stage]
            stage_flops = sum(flops.values()) if stage == "total" else flops.get(stage, 0.0)
            stage_ops = ({o: s for v in ops.values() for o, s in v.items()} if stage == "total" else ops.get(stage, {}))
            merged = defaultdict(float)
            for name, s in stage_ops.items():
                merged[name] += s
            profiled = sum(merged.values()) or math.nan
            dense = sum(s for name, s in merged.items() if any(d in name for d in DENSE_OPS))
            others = sorted(((s, n) for n, s in merged.items() if not any(d in n for d in DENSE_OPS)), reverse=True)[:3]
            gflops = stage_flops / seconds / 1e9 if seconds > 0 else math.nan
            dense_gflops = stage_flops / (dense / profiled * seconds) / 1e9 if dense > 0 else math.nan
            rows.append({"stage": stage, "seconds": seconds, "gflop": stage_flops / 1e9, "gflops": gflops,
                         "peak_fraction": gflops / peak, "dense_share": dense / profiled,
                         "dense_gflops": dense_gflops, "dense_peak_fraction": dense_gflops / peak,
                         "largest_other_ops": [[n, s / profiled] for s, n in others]})
        print(f"{'stage':<14} {'time s':>8} {'GFLOP':>8} {'GFLOP/s':>8} {'% peak':>7} {'dense share':>11} {'dense % peak':>12}  largest other ops (share of stage time)")
        for r in rows:
            other = ", ".join(f"{n.replace('aten::', '')} {f * 100:.0f}%" for n, f in r["largest_other_ops"])
            print(f"{r['stage']:<14} {r['seconds']:8.2f} {r['gflop']:8.1f} {r['gflops']:8.1f} {r['peak_fraction'] * 100:6.1f}% "
                  f"{r['dense_share'] * 100:10.0f}% {r['dense_peak_fraction'] * 100:11.1f}%  {other}", flush=True)
        result["precisions"][precision] = {"matmul_peak_gflops": peak, "rows": rows}
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
