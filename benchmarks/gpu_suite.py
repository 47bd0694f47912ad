"""The GPU numbers in one short run (under 10 minutes on one CUDA device): inference, a training step, MVAA, the loader.

    .venv/bin/python benchmarks/gpu_suite.py [--device cuda] [--out runs/bench/gpu_suite.json]
    .venv/bin/python benchmarks/gpu_suite.py --smoke --device cpu     # tiny shapes: a test that it all runs

Sections (each a row in the JSON, each skipped with its error when it fails, e.g. out of memory):

    inference   main preset, batch 1 x 6 cameras at 1600x900 (1504x928 input), bf16 autocast where the
                device has it, eval mode, decode excluded: frames per second (the paper: 1.7 FPS on its GPU)
    train       one training step of the main preset (forward, detection losses with targets, backward,
                AdamW, BEV augmentation), batch 1 per device, bf16: seconds per step and peak memory
    mvaa        MVAA at the paper's shapes (20,480 eyes, 6 cameras, 3 scales of 1504x928): sparse (visible
                pairs), static (the dense formulation through the fused sampling: the GPU default) and the
                dense reference, forward and forward + backward: seconds and peak memory
    loader      the training loader at 1600x900 (upscaled synthetic images), raw uint8 batches from
                ``train.workers=-1`` workers, finished on the device: samples per second

Timings synchronise the device; each is the median of ``--repeats`` after ``--warmup`` runs.
"""

from __future__ import annotations

import argparse
import math
import shutil
import statistics
import sys
import tempfile
import time
import traceback
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

FULL = {"preset": "main", "image_hw": (900, 1500), "rings": 80, "rays": 256, "loader_wh": (1600, 900), "loader_samples": 48}
SMOKE = {"preset": "tiny", "image_hw": (56, 96), "rings": 6, "rays": 16, "loader_wh": (96, 54), "loader_samples": 3}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def peak_gb(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


def timed(function, device: torch.device, warmup: int, repeats: int) -> float:
    """Median seconds of ``function()`` over ``repeats`` runs after ``warmup``."""
    times = []
    for i in range(warmup + repeats):
        sync(device)
        start = time.perf_counter()
        function()
        sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def rig_inputs(image_hw: tuple[int, int], divisor: int, device: torch.device, batch: int = 1):
    """(images (B, 6, 3, H, W) random normal, CameraRig of the nuScenes n008 rig resized to ``image_hw``), padded."""
    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.rig_file import load_rig

    h, w = image_hw
    ph, pw = math.ceil(h / divisor) * divisor, math.ceil(w / divisor) * divisor
    rig = load_rig().resized(w, h)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None].repeat(batch, 1, 1, 1)
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None].repeat(batch, 1, 1, 1)
    n = k.shape[1]
    cameras = CameraRig(k, e, (ph, pw), torch.ones(batch, n, dtype=torch.bool)).to(device)
    return torch.randn(batch, n, 3, ph, pw, device=device), cameras


def model_and_config(preset: str, device: torch.device, overrides: list[str]):
    from ego3rt.config import load_run_config
    from ego3rt.model import build_model

    cfg = load_run_config(preset, [f"train.device={device.type}", *overrides])
    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    if cfg.train.channels_last:
        model = model.to(memory_format=torch.channels_last)
    return cfg, model


def section_inference(shape: dict, device: torch.device, args) -> dict:
    from ego3rt.precision import autocast, autocast_dtype

    cfg, model = model_and_config(shape["preset"], device, args.overrides)
    dtype = autocast_dtype("auto", device, "eval.precision")
    images, cameras = rig_inputs(shape["image_hw"], cfg.data.pad_divisor, device)
    model.eval()
    reset_peak(device)

    def forward() -> None:
        with torch.no_grad(), autocast(device, dtype):
            model(images, cameras)

    seconds = timed(forward, device, args.warmup, args.repeats)
    return {"preset": shape["preset"], "input_hw": list(images.shape[-2:]), "dtype": str(dtype or torch.float32),
            "seconds_per_frame": seconds, "fps": 1.0 / seconds, "peak_gb": peak_gb(device), "paper_fps": 1.7}


def synthetic_batch(images, cameras, grid, device: torch.device):
    """A Batch of random images, the rig, 20 random boxes of every class group per sample and a
    lidar-like cloud (30,000 ground and wall points around the ego) for a depth head's targets."""
    from ego3rt.data.batch import Batch

    b = images.shape[0]
    generator = torch.Generator().manual_seed(0)
    boxes, labels, attributes, points = [], [], [], []
    for _ in range(b):
        xy = (torch.rand(30_000, 2, generator=generator) * 2 - 1) * grid.x_max
        z = torch.where(torch.rand(30_000, generator=generator) < 0.7, 0.0, torch.rand(30_000, generator=generator) * 4)
        points.append(torch.cat([xy, z[:, None]], 1).to(device))
        count = 20
        xy = (torch.rand(count, 2, generator=generator) * 2 - 1) * 0.9 * grid.x_max
        size = torch.tensor([4.5, 1.9, 1.6]).repeat(count, 1)
        yaw = torch.rand(count, 1, generator=generator) * 6.28
        box = torch.cat([xy, torch.full((count, 1), 0.8), size, yaw, torch.zeros(count, 2)], 1)
        boxes.append(box.to(device))
        labels.append(torch.randint(0, 10, (count,), generator=generator).to(device))
        attributes.append(torch.full((count,), -1, dtype=torch.long, device=device))
    return Batch(images=images, cameras=cameras, boxes=boxes, labels=labels, attributes=attributes, maps=None,
                 sample_tokens=[f"s{i}" for i in range(b)], global_from_bev=torch.eye(4, dtype=torch.float64).repeat(b, 1, 1),
                 camera_names=[[f"CAM{i}" for i in range(images.shape[1])]] * b, points=points,
                 content_hw=torch.tensor(cameras.image_size, device=device).repeat(b, images.shape[1], 1))


def section_train(shape: dict, device: torch.device, args) -> dict:
    from ego3rt.precision import autocast, autocast_dtype
    from ego3rt.train.optim import build_optimizer
    from ego3rt.train.parts import Ego3rtLosses, freeze, train_mode

    cfg, model = model_and_config(shape["preset"], device, [*args.overrides, "train.mode=det"])
    freeze(model, "det")
    train_mode(model, "det")
    optimizer = build_optimizer(model, model.backbone_parameters(), cfg.train)
    dtype = autocast_dtype(cfg.train.precision, device, "train.precision")
    images, cameras = rig_inputs(shape["image_hw"], cfg.data.pad_divisor, device)
    batch = synthetic_batch(images, cameras, cfg.grid.det, device)
    losses = Ego3rtLosses()
    reset_peak(device)

    def step() -> None:
        with autocast(device, dtype):
            total = sum(losses(model, batch, device, cfg).values())
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    seconds = timed(step, device, args.warmup, args.repeats)
    return {"preset": shape["preset"], "input_hw": list(images.shape[-2:]), "batch_per_device": 1,
            "dtype": str(dtype or torch.float32), "seconds_per_step": seconds, "peak_gb": peak_gb(device),
            "trainable_params_m": sum(p.numel() for p in model.parameters() if p.requires_grad) / 1e6}


def mvaa_case(shape: dict, device: torch.device):
    from ego3rt.geometry.grid import PolarGrid
    from ego3rt.model.mvaa import MVAA
    from ego3rt.model.tracing import trace_back

    torch.manual_seed(0)
    _, cameras = rig_inputs(shape["image_hw"], 32, device)
    ph, pw = cameras.image_size
    eyes = PolarGrid(shape["rings"], shape["rays"]).eye_positions().reshape(-1, 3).to(device)
    reference, visible, attend, _ = trace_back(eyes, cameras)
    mvaa = MVAA(256, heads=8, views=6, scales=3, points=3).to(device)
    with torch.no_grad():  # trained-like offsets and weights, so that the views matter
        mvaa.sampling_offsets.weight.normal_(0, 0.02)
        mvaa.attention_weights.weight.normal_(0, 0.02)
    query = torch.randn(1, eyes.shape[0], 256, device=device)
    features = [torch.randn(1, 6, 256, ph // s, pw // s, device=device) for s in (8, 16, 32)]
    return mvaa, query, reference, attend, features, {"eyes": eyes.shape[0], "visible_pairs": int(visible.sum())}


def section_mvaa(shape: dict, device: torch.device, args) -> dict:
    mvaa, query, reference, attend, features, stats = mvaa_case(shape, device)
    implementations = {
        "sparse": lambda: mvaa.output_proj(mvaa._sparse(query, reference, attend, features)),
        "static": lambda: mvaa.output_proj(mvaa._static(query, reference, attend, features)),
        "dense": lambda: mvaa(query, reference, attend, features, dense=True),
    }
    rows = {}
    for mode in ("forward", "forward+backward"):
        for inputs in (query, *features):
            inputs.requires_grad_(mode != "forward")
        for name, run in implementations.items():
            def once() -> None:
                with torch.set_grad_enabled(mode != "forward"):
                    out = run()
                    if mode != "forward":
                        out.square().mean().backward()
                for inputs in (query, *features):
                    inputs.grad = None
                mvaa.zero_grad(set_to_none=True)

            reset_peak(device)
            try:
                rows[f"{name} {mode}"] = {"seconds": timed(once, device, args.warmup, args.repeats), "peak_gb": peak_gb(device)}
            except torch.cuda.OutOfMemoryError as error:
                rows[f"{name} {mode}"] = {"error": f"out of memory: {str(error).splitlines()[0]}"}
    return {**stats, "rows": rows}


def section_loader(shape: dict, device: torch.device, args) -> dict:
    from bench_loader import run_config, small_world, upscaled_copy

    from ego3rt.data import NuScenesDataset, build_loader
    from ego3rt.data.loader import default_workers

    tmp = Path(tempfile.mkdtemp(prefix="gpu_suite_loader_"))
    try:
        if args.smoke:  # two tiny samples at their own size
            from ego3rt.synth import generate, load_synth_config

            world = generate(tmp / "tiny", load_synth_config("tiny", ["samples_per_scene=2", "image_size=[96, 54]"]))
            root = Path(world.dataroot)
        else:
            world = small_world(tmp)
            root = upscaled_copy(world, tmp, shape["loader_wh"])
        split = sorted(world.splits)[0]
        cfg = run_config(root, world.version, split)
        workers = args.loader_workers if args.loader_workers is not None else default_workers()
        dataset = NuScenesDataset(cfg, split, train=True, raw_images=True)
        loader = build_loader(cfg, split, train=True, batch_size=1, workers=workers, dataset=dataset)
        done, start, epoch = -1, None, 0
        while done < shape["loader_samples"]:
            loader.sampler.set_epoch(epoch)
            epoch += 1
            for batch in loader:
                batch.to(device)  # finished on the device, as in training
                done += 1
                if done == 0:
                    sync(device)
                    start = time.perf_counter()
                if done == shape["loader_samples"]:
                    break
        sync(device)
        rate = shape["loader_samples"] / (time.perf_counter() - start)
        return {"source_wh": list(shape["loader_wh"]), "workers": workers, "samples_per_s": rate,
                "samples_per_s_per_worker": rate / max(workers, 1)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


SECTIONS = {"inference": section_inference, "train": section_train, "mvaa": section_mvaa, "loader": section_loader}


def main(argv: list[str] | None = None) -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda (the point of it) or cpu (with --smoke)")
    parser.add_argument("--smoke", action="store_true", help="tiny shapes: check that every section runs")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma-separated, of {', '.join(SECTIONS)}")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--loader-workers", type=int, default=None, help="default: train.workers=-1's choice")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for the inference and training sections (repeatable)")
    parser.add_argument("--out", default=str(ROOT / "runs" / "bench" / "gpu_suite.json"))
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("error: --device cuda: no CUDA device here (use --smoke --device cpu to check that the suite runs)", file=sys.stderr)
        return 2
    if device.type == "cpu":
        torch.set_num_threads(max(1, torch.get_num_threads()))
    shape = SMOKE if args.smoke else FULL
    result = {"benchmark": "gpu_suite", "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
              "torch": torch.__version__, "smoke": args.smoke, "sections": {}}
    began = time.perf_counter()
    for name in args.sections.split(","):
        started = time.perf_counter()
        try:
            row = SECTIONS[name](shape, device, args)
        except Exception as error:  # noqa: BLE001 - one failing section (memory) must not lose the others
            row = {"error": f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}",
                   "where": traceback.format_exc().splitlines()[-3:]}
        row["section_seconds"] = time.perf_counter() - started
        result["sections"][name] = row
        print(f"{name}: {row}", flush=True)
    result["total_seconds"] = time.perf_counter() - began
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)} ({result['total_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
