"""Inference routes side by side at the demo's input: eager fp32 (reference), eager bf16, compiled, onnxruntime.

The tiny preset (or a checkpoint's model) on one frame of 6 cameras at the synthetic demo world's size
(352x198 images, resized to the tiny preset's 352x192), batch 1, forward only, the same inputs for
every route. Rows:

    eager fp32          the model as ``Predictor`` runs it on the CPU (sparse MVAA, valid cameras only)
    eager fp32 static   the static formulation (``ego3rt.model.graph``: dense MVAA, every slot) in eager mode
    eager bf16          autocast bf16 (where the CPU has AMX / AVX512-BF16)
    compiled fp32/bf16  ``torch.compile`` (inductor, fullgraph) of the static formulation
    onnxruntime fp32    the ``ego3rt export`` ONNX file (opset 18) on onnxruntime's CPU provider

Each route: median of ``--repeats`` timed runs after ``--warmup`` untimed ones (compile time reported
apart); the max |difference| of all head outputs to eager fp32 says they compute the same thing. With
``--train``: a training step (forward + backward) eager vs compiled as well.

    python benchmarks/bench_deploy.py [--checkpoint RUN] [--repeats 10] [--threads 2] [--train]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch._dynamo

DEMO_INPUT = (352, 192)  # W, H of the network input for the demo world's 352x198 images under the tiny preset (data.resize_hw)


def build(checkpoint: str | None):
    from ego3rt.config import load_run_config
    from ego3rt.model import build_model

    if checkpoint:
        from ego3rt.eval.model_io import load_trained_model

        model, cfg, _ = load_trained_model(checkpoint, None, torch.device("cpu"))
        return model.to(memory_format=torch.contiguous_format).eval(), cfg
    torch.manual_seed(0)
    cfg = load_run_config("tiny")
    model = build_model(cfg).eval()
    with torch.no_grad():  # trained-like weights: offsets and attention weights away from their zero init
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return model, cfg


def timed(fn, warmup: int, repeats: int) -> tuple[float, object]:
    """(median seconds of ``repeats`` calls after ``warmup`` untimed ones, the last output)."""
    out = None
    for _ in range(warmup):
        out = fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def max_diff(a, b) -> float:
    return max(float((torch.as_tensor(x).float() - y.float()).abs().max()) for x, y in zip(a, b))


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json
    from ego3rt.inference.export import ExportableEgo3RT, example_inputs
    from ego3rt.model.graph import force_static
    from ego3rt.precision import cpu_bf16_features

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="a run of `ego3rt train` (default: the tiny preset, random weights)")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--image-size", type=int, nargs=2, default=DEMO_INPUT, metavar=("W", "H"))
    parser.add_argument("--no-onnx", action="store_true")
    parser.add_argument("--train", action="store_true", help="also a training step, eager vs compiled")
    parser.add_argument("--out", default="runs/bench/bench_deploy.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    model, cfg = build(args.checkpoint)
    size = tuple(args.image_size)
    wrapper = ExportableEgo3RT(model, (size[1], size[0])).eval()
    inputs = example_inputs(len(cfg.data.cameras), size)
    bf16 = bool(cpu_bf16_features())
    routes: dict[str, tuple] = {}  # name -> (fn, compile or export seconds)

    def add(route: str, fn, compile_s: float | None = None) -> None:
        routes[route] = (fn, compile_s)

    print(f"tiny-preset forward, 1 x {inputs[0].shape[1]} cameras at {size[0]}x{size[1]}, {args.threads} threads", flush=True)
    add("eager fp32", lambda: wrapper(*inputs))

    def static():
        with force_static():
            return wrapper(*inputs)

    add("eager fp32 static", static)
    if bf16:
        def eager_bf16():
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return wrapper(*inputs)
        add("eager bf16", eager_bf16)
    for dtype in (None, torch.bfloat16) if bf16 else (None,):
        torch._dynamo.reset()
        compiled = torch.compile(wrapper, fullgraph=True)

        def run(compiled=compiled, dtype=dtype):
            with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
                return compiled(*inputs)

        start = time.perf_counter()
        with torch.no_grad():
            run()
        label = f"compiled {'bf16' if dtype else 'fp32'}"
        add(label, run, time.perf_counter() - start)
        print(f"  {label}: compiled in {routes[label][1]:.0f} s", flush=True)
    if not args.no_onnx:
        try:
            import onnxruntime
        except ImportError:
            print("  onnxruntime: not installed (pip install -e '.[export]'), skipped")
        else:
            from ego3rt.inference.export import INPUT_NAMES, export_onnx, export_program

            start = time.perf_counter()
            program, _, _ = export_program(model, cfg, inputs[0].shape[1], size)
            path = export_onnx(program, wrapper, Path(tempfile.mkdtemp()) / "model.onnx")
            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = args.threads
            session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            feeds = {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs)}
            add("onnxruntime fp32", lambda: session.run(None, feeds), time.perf_counter() - start)
    # Timed in interleaved rounds (each route once per round), so that a shared machine's load drifts
    # over all routes alike; the median over rounds is kept.
    times: dict[str, list[float]] = {name: [] for name in routes}
    outputs = {}
    with torch.no_grad():
        for name, (fn, _) in routes.items():
            for _ in range(args.warmup):
                outputs[name] = fn()
        for _ in range(args.repeats):
            for name, (fn, _) in routes.items():
                start = time.perf_counter()
                outputs[name] = fn()
                times[name].append(time.perf_counter() - start)
    rows = [{"route": name, "seconds": statistics.median(times[name]), "compile_s": routes[name][1], "outputs": outputs[name]}
            for name in routes]
    reference = rows[0]
    print(f"\n{'route':<20} {'ms':>8} {'speed-up':>9} {'max |diff|':>11} {'export/compile s':>17}")
    for r in rows:
        r["speedup"] = reference["seconds"] / r["seconds"]
        r["max_abs_diff"] = max_diff(r.pop("outputs"), reference["outputs"]) if r is not reference else 0.0
        compile_s = f"{r['compile_s']:.0f}" if r["compile_s"] is not None else "-"
        print(f"{r['route']:<20} {r['seconds'] * 1000:8.1f} {r['speedup']:8.2f}x {r['max_abs_diff']:11.2e} {compile_s:>17}")
    reference.pop("outputs", None)
    result = {"threads": args.threads, "input_wh": list(size), "cameras": int(inputs[0].shape[1]), "bf16_units": list(cpu_bf16_features()),
              "checkpoint": args.checkpoint, "rows": rows}
    if args.train:
        result["train"] = train_step(wrapper, inputs, args)
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


def train_step(wrapper, inputs, args) -> list[dict]:
    """Forward + backward of a training step (a sum of squares of the head outputs), eager vs compiled."""

    wrapper.train()

    def step(fn):
        out = fn(*inputs)
        sum(o.float().square().mean() for o in out).backward()
        wrapper.zero_grad(set_to_none=True)

    torch._dynamo.reset()
    compiled = torch.compile(wrapper, fullgraph=True)
    start = time.perf_counter()
    step(compiled)
    compile_s = time.perf_counter() - start
    step(wrapper)
    eager, fast = [], []
    for _ in range(args.repeats):  # interleaved, as the inference routes
        eager.append(timed(lambda: step(wrapper), 0, 1)[0])
        fast.append(timed(lambda: step(compiled), 0, 1)[0])
    rows = [{"route": "train step eager fp32", "seconds": statistics.median(eager), "compile_s": None},
            {"route": "train step compiled fp32", "seconds": statistics.median(fast), "compile_s": compile_s}]
    for r in rows:
        r["speedup"] = rows[0]["seconds"] / r["seconds"]
        print(f"{r['route']:<26} {r['seconds'] * 1000:8.1f} ms {r['speedup']:6.2f}x")
    return rows


if __name__ == "__main__":
    sys.exit(main())
