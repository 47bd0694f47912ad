"""Training throughput, peak memory and loss curves of a preset, fp32 against bf16 (default: tiny on the demo world).

    .venv/bin/python benchmarks/bench_train.py [--config tiny] [--data DIR | --world demo] [--steps 8]
        [--variants fp32,fp32-cl,bf16-cl] [--curve-steps 300]

Per variant (precision and memory layout: ``fp32`` = fp32 NCHW, ``fp32-cl`` = fp32 channels_last,
``bf16-cl`` = bf16 autocast with channels_last, the default where the CPU has AMX / AVX512-BF16;
a bf16 variant on a device without bf16 units is skipped with a line saying why, and listed as such),
in the same run and on the same data (``<variant>+depth``: with the auxiliary depth head and its
lidar targets, ``model.depth_head.enabled=true``; its loss curve includes the depth term):
  loop       ``ego3rt.train.loop.train`` with an iteration budget (loader, augmentation, targets,
             losses, AdamW, schedule, logging, one checkpoint at the end), samples/s from log.jsonl
             over the steps after ``--skip``;
  reference  forward + backward of the same model on one fixed batch already in memory (no
             loader, no optimiser): the compute floor. ``loop / reference`` is the loop's efficiency.
Each runs in its own fresh process; the references of each variant bracket its loop (the machine's
load drifts). Peak memory: that process's peak resident set (CPU, imports included) or
torch.cuda.max_memory_allocated (GPU). Ratios are against the first variant.

``--curve-steps N``: each variant also trains N steps from the same seed and data (log every
step); the table compares their loss curves (means over windows of the run) - bf16 should follow
fp32 within the step-to-step noise, which it prints beside them.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _peak_mib(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _reference(cfg, steps: int, skip: int) -> dict[str, float]:
    """Samples/s of forward + backward alone on one batch, and this process's peak memory."""
    from ego3rt.data import build_loader
    from ego3rt.model import build_model
    from ego3rt.train.distributed import pick_device
    from ego3rt.train.parts import Ego3rtLosses

    device = pick_device(cfg.train.device)
    from ego3rt.precision import autocast, autocast_dtype

    model = build_model(cfg).to(device).train()
    if cfg.train.channels_last:
        model = model.to(memory_format=torch.channels_last)
    dtype = autocast_dtype(cfg.train.precision, device)
    batch = next(iter(build_loader(cfg, cfg.data.train_split, True, cfg.train.batch_size, 0)))
    losses = Ego3rtLosses()
    times = []
    for _ in range(skip + steps):
        started = time.perf_counter()
        with autocast(device, dtype):
            total = sum(losses(model, batch, device, cfg).values())
        total.backward()
        model.zero_grad(set_to_none=True)
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - started)
    return {"samples_per_s": len(batch) / statistics.median(times[skip:]), "peak_mib": _peak_mib(device)}


def _loop(cfg, run_dir: str, skip: int) -> dict[str, float]:
    """Samples/s of the training loop (median over the steps after ``skip``) and this process's peak memory."""
    from ego3rt.train.distributed import pick_device
    from ego3rt.train.logging import read_log
    from ego3rt.train.loop import train

    started = time.perf_counter()
    train(cfg, Path(run_dir))
    wall = time.perf_counter() - started
    rates = [r["samples_per_s"] for r in read_log(Path(run_dir) / "log.jsonl") if r["kind"] == "train"][skip:]
    return {"samples_per_s": statistics.median(rates), "peak_mib": _peak_mib(pick_device(cfg.train.device)), "wall_s": wall}


def _child(connection, function, args) -> None:
    try:
        connection.send((True, function(*args)))
    except BaseException as error:  # report it to the parent, which raises it
        import traceback

        connection.send((False, f"{error!r}\n{traceback.format_exc()}"))


def _in_child(function, *args) -> dict[str, float]:
    """Run ``function(*args)`` in a fresh process, so that its peak memory is its own. Not a pool's
    daemonic worker: the training loop starts its own data-loading workers."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(send, function, args))
    process.start()
    ok, result = receive.recv()
    process.join()
    if not ok:
        raise RuntimeError(f"{function.__name__} failed in its process: {result}")
    return result


VARIANTS = {"fp32": ("fp32", False), "fp32-cl": ("fp32", True), "bf16-cl": ("bf16", True), "bf16": ("bf16", False)}
# "<variant>+<suffix>": the variant with these settings too, e.g. "bf16-cl+depth"
SUFFIXES = {
    "depth": ["model.depth_head.enabled=true"],
    "stride4": ["model.backbone.out_indices=[1, 2, 3, 4]"],  # a stride-4 level (C2) for the encoder, MVAA and depth head
    "flip": ["data.flip_prob=0.5"],  # the image mirror in the loader
    "det32": ["model.heads.det_channels=32"],  # the detection head's convs 32 channels wide
    "det64": ["model.heads.det_channels=64"],  # 64 (CenterPoint's)
    "detgroup": ["model.heads.det_shared=false"],  # each task group its own first conv of the detection head
    "in192": ["data.resize_hw=[192, 352]"],  # every image resized to 352x192 (198 rows squeezed), nothing padded
    "crop": ["data.resize_scale=[1.0, 1.0]", "data.to_divisor=crop"],  # unsqueezed and cut to a multiple of 32: 352x192
    "squeeze": ["data.resize_hw=null"],  # the authors' x 0.9375 squeeze and padding (352x198 -> 330x198 in 352x224)
    "batch1": ["train.batch_size=1"],  # one sample a step (samples/s stays per sample)
    "w0": ["train.workers=0"],  # samples loaded in the training process, between the steps
    "w1": ["train.workers=1"],  # one loader process beside the training
}


def _variant(name: str) -> tuple[str, bool, list[str]] | None:
    """precision, channels_last and the extra overrides of a variant name, or None if unknown."""
    base, *suffixes = name.split("+")
    if base not in VARIANTS or any(s not in SUFFIXES for s in suffixes):
        return None
    return (*VARIANTS[base], [item for s in suffixes for item in SUFFIXES[s]])


def _curve(cfg, run_dir: str) -> dict[str, list[float]]:
    """Per-step training losses of ``cfg`` (its own process)."""
    from ego3rt.train.logging import read_log
    from ego3rt.train.loop import train

    train(cfg, Path(run_dir))
    return {"loss": [r["loss"] for r in read_log(Path(run_dir) / "log.jsonl") if r["kind"] == "train"]}


def _windows(losses: list[float], count: int) -> list[tuple[float, float]]:
    """(mean, standard error) of ``count`` consecutive windows of the curve."""
    size = max(len(losses) // count, 2)  # a standard error needs two steps: a short curve has fewer windows
    out = []
    for i in range(count):
        part = losses[i * size:(i + 1) * size]
        if len(part) > 1:
            out.append((statistics.fmean(part), statistics.stdev(part) / len(part) ** 0.5))
    return out


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--data", default=None, help="a nuScenes-format root (default: generate the --world preset)")
    parser.add_argument("--world", default="demo", help="synthetic-world preset when --data is not given")
    parser.add_argument("--steps", type=int, default=8, help="measured steps")
    parser.add_argument("--skip", type=int, default=2, help="warm-up steps left out of the timing")
    parser.add_argument("--variants", default="fp32,fp32-cl,bf16-cl",
                        help=f"comma-separated, of {', '.join(VARIANTS)}, each optionally +{' +'.join(SUFFIXES)}")
    parser.add_argument("--curve-steps", type=int, default=0, help="also train this many steps per variant and compare losses")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", default="runs/bench/train.json")
    args = parser.parse_args()
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if _variant(v) is None]
    if unknown or not variants:
        print(f"error: --variants: expected names among {', '.join(VARIANTS)} (each optionally +{' +'.join(SUFFIXES)}), "
              f"got {args.variants!r}", file=sys.stderr)
        return 2
    repeated = sorted({v for v in variants if variants.count(v) > 1})
    if repeated:
        print(f"error: --variants: each name at most once (each runs in its own folder), got {', '.join(repeated)} twice or more",
              file=sys.stderr)
        return 2
    torch.manual_seed(0)

    from ego3rt.config import load_run_config
    from ego3rt.precision import bf16_supported, cpu_bf16_features
    from ego3rt.train.distributed import pick_device

    rows, curves, skipped = [], {}, []
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        version = []
        if data is None:
            from ego3rt.synth import generate, load_synth_config

            synth = load_synth_config(args.world)
            world = generate(Path(tmp) / "world", synth)
            data = str(world.dataroot)
            version = [f"data.version={world.version}", f"data.train_split={synth.train_split}", f"data.val_split={synth.val_split}"]
        base = [f"data.dataroot={data}", *version, "train.eval_every=0", "train.progress=false", "train.log_every=1"]
        for name in variants:
            precision, channels_last, extra = _variant(name)
            variant = [*base, *args.overrides, *extra, f"train.precision={precision}", f"train.channels_last={str(channels_last).lower()}"]
            cfg = load_run_config(args.config, [*variant, f"train.max_steps={args.skip + args.steps}"])
            supported, missing = bf16_supported(pick_device(cfg.train.device)) if precision == "bf16" else (True, "")
            if not supported:  # measured where it can be, said where it cannot
                skipped.append({"variant": name, "why": f"bf16 needs {missing}"})
                print(f"skipped {name}: bf16 needs {missing}", flush=True)
                continue
            first = _in_child(_reference, cfg, args.steps, args.skip)
            loop = _in_child(_loop, cfg, str(Path(tmp) / f"run-{name}"), args.skip)
            second = _in_child(_reference, cfg, args.steps, args.skip)
            reference = (first["samples_per_s"] + second["samples_per_s"]) / 2
            rows.append({"variant": name, "precision": precision, "channels_last": channels_last,
                         "loop_samples_per_s": loop["samples_per_s"], "reference_samples_per_s": reference,
                         "reference_samples_per_s_each": [first["samples_per_s"], second["samples_per_s"]],
                         "loop_over_reference": loop["samples_per_s"] / reference, "loop_wall_s": loop["wall_s"],
                         "peak_memory_mib": loop["peak_mib"], "reference_peak_memory_mib": first["peak_mib"]})
            if args.curve_steps:
                curve_cfg = load_run_config(args.config, [*variant, f"train.max_steps={args.curve_steps}"])
                curves[name] = _in_child(_curve, curve_cfg, str(Path(tmp) / f"curve-{name}"))["loss"]
        device = pick_device(cfg.train.device)
    if not rows:
        print(f"error: --variants: none of {', '.join(variants)} can run here ({skipped[0]['why']})", file=sys.stderr)
        return 2
    threads = torch.get_num_threads()
    baseline = rows[0]
    for row in rows:
        row["loop_speedup"] = row["loop_samples_per_s"] / baseline["loop_samples_per_s"]
        row["reference_speedup"] = row["reference_samples_per_s"] / baseline["reference_samples_per_s"]
        row["memory_ratio"] = row["peak_memory_mib"] / baseline["peak_memory_mib"]
    result = {"config": args.config, "device": str(device), "threads": threads, "batch_size": cfg.train.batch_size,
              "cpu_bf16_features": list(cpu_bf16_features()), "steps": args.steps, "rows": rows, "skipped": skipped,
              "memory_kind": "cuda max_memory_allocated" if device.type == "cuda" else "process peak RSS"}
    name_w = max(16, *(len(row["variant"]) + 2 for row in rows))
    print(f"{'variant':<{name_w}}{'loop samples/s':>16}{'x ' + baseline['variant']:>10}{'fwd+bwd samples/s':>19}"
          f"{'x ' + baseline['variant']:>10}{'loop/ref':>10}{'peak MiB':>10}{'x mem':>8}")
    for row in rows:
        print(f"{row['variant']:<{name_w}}{row['loop_samples_per_s']:>16.3f}{row['loop_speedup']:>10.2f}{row['reference_samples_per_s']:>19.3f}"
              f"{row['reference_speedup']:>10.2f}{row['loop_over_reference']:>10.2f}{row['peak_memory_mib']:>10.0f}{row['memory_ratio']:>8.2f}")
    print(f"device {device}, {threads} threads, CPU bf16 units: {', '.join(cpu_bf16_features()) or 'none'}, "
          f"batch {cfg.train.batch_size}, {args.steps} steps after {args.skip}; memory: {result['memory_kind']}")
    if curves:
        count = 5
        result["curves"] = {name: {"loss": losses, "windows": _windows(losses, count)} for name, losses in curves.items()}
        shown = max(len(curve["windows"]) for curve in result["curves"].values())  # 5, fewer for a short curve
        print(f"\nloss over {args.curve_steps} steps, mean +- standard error per window of the run")
        print(f"{'variant':<10}" + "".join(f"{f'window {i + 1}/{shown}':>20}" for i in range(shown)))
        for name in curves:
            print(f"{name:<10}" + "".join(f"{f'{m:.3f} +- {e:.3f}':>20}" for m, e in result["curves"][name]["windows"]))
        first, *others = [row["variant"] for row in rows]
        for name in others:
            (m0, e0), (m1, e1) = result["curves"][first]["windows"][-1], result["curves"][name]["windows"][-1]
            gap = abs(m1 - m0) / max((e0**2 + e1**2) ** 0.5, 1e-12)
            result["curves"][name]["last_window_gap_in_standard_errors"] = gap
            print(f"{name} vs {first}, last window: {m1:.3f} vs {m0:.3f} ({gap:.1f} standard errors apart)")
    print(f"wrote {write_json(args.out, finite_json(result), indent=1)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
