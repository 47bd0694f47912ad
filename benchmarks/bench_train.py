"""Training throughput and peak memory of a preset (default: tiny on the CPU).

    .venv/bin/python benchmarks/bench_train.py [--config tiny] [--data DIR | --world tiny] [--steps 8]

Measures, in the same process and on the same data:
  loop       ``ego3rt.train.loop.train`` with an iteration budget (loader, augmentation, targets,
             losses, AdamW, schedule, logging, one checkpoint at the end), samples/s from log.jsonl
             over the steps after ``--skip``;
  reference  forward + backward of the same model on one fixed batch already in memory (no
             loader, no optimiser): the compute floor. ``loop / reference`` is the loop's efficiency.
Each runs in its own fresh process (reference, loop, reference again: the two references bracket
the loop, whose machine load may drift). Peak memory: that process's peak resident set (CPU,
imports included) or torch.cuda.max_memory_allocated (GPU).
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
    model = build_model(cfg).to(device).train()
    batch = next(iter(build_loader(cfg, cfg.data.train_split, True, cfg.train.batch_size, 0)))
    losses = Ego3rtLosses()
    times = []
    for _ in range(skip + steps):
        started = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=device.type == "cuda"):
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


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--data", default=None, help="a nuScenes-format root (default: generate the --world preset)")
    parser.add_argument("--world", default="tiny", help="synthetic-world preset when --data is not given")
    parser.add_argument("--steps", type=int, default=8, help="measured steps")
    parser.add_argument("--skip", type=int, default=2, help="warm-up steps left out of the timing")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", default="runs/bench/train.json")
    args = parser.parse_args()
    torch.manual_seed(0)

    from ego3rt.config import load_run_config
    from ego3rt.train.distributed import pick_device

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
        cfg = load_run_config(args.config, [*base, *args.overrides, f"train.max_steps={args.skip + args.steps}"])
        device = pick_device(cfg.train.device)
        # reference, loop, reference: the machine's load drifts, the two references bracket the loop
        first = _in_child(_reference, cfg, args.steps, args.skip)
        loop = _in_child(_loop, cfg, str(Path(tmp) / "run"), args.skip)
        second = _in_child(_reference, cfg, args.steps, args.skip)
    reference_rate = (first["samples_per_s"] + second["samples_per_s"]) / 2
    loop_rate, peak_loop, wall = loop["samples_per_s"], loop["peak_mib"], loop["wall_s"]
    rss_before = first["peak_mib"]

    threads = torch.get_num_threads()
    result = {
        "config": args.config, "device": str(device), "threads": threads, "batch_size": cfg.train.batch_size,
        "steps": args.steps, "loop_samples_per_s": loop_rate, "reference_samples_per_s": reference_rate,
        "loop_over_reference": loop_rate / reference_rate, "loop_wall_s": wall,
        "reference_samples_per_s_each": [first["samples_per_s"], second["samples_per_s"]],
        "peak_memory_mib": peak_loop, "reference_peak_memory_mib": rss_before,
        "memory_kind": "cuda max_memory_allocated" if device.type == "cuda" else "process peak RSS",
    }
    print(f"{'what':<34}{'value':>12}")
    print(f"{'loop samples/s (median)':<34}{loop_rate:>12.3f}")
    print(f"{'fwd+bwd reference samples/s':<34}{reference_rate:>12.3f}")
    print(f"{'loop / reference':<34}{loop_rate / reference_rate:>12.2f}")
    print(f"{'peak memory MiB (' + result['memory_kind'] + ')':<34}{peak_loop:>12.0f}")
    print(f"{'fwd+bwd reference peak MiB':<34}{rss_before:>12.0f}")
    print(f"{'loop / reference peak memory':<34}{peak_loop / rss_before:>12.2f}")
    print(f"device {device}, {threads} threads, batch {cfg.train.batch_size}, {args.steps} steps after {args.skip}")
    print(f"wrote {write_json(args.out, finite_json(result), indent=1)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
