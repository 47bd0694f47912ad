"""Loader throughput (samples/s) at the demo size and at the paper's 1600x900 input, 1 and 2 workers.

    .venv/bin/python benchmarks/bench_loader.py [--paper-root DIR] [--samples 24] [--out runs/bench/loader.json]

Worlds: a small synthetic root at the demo image size (352x198); for 1600x900 either an
existing nuScenes-format root (--paper-root) or a copy of the small root with every image
upscaled to 1600x900 JPEG and its intrinsics scaled. Training pipeline (defaults): resize by
(0.9375, 1) (1600x900 -> 1500x900), pad to /32, caffe normalisation, photometric, batch 1.

Loaders, each timed in the same run, in turn (the machine's load changes):

    before    the loader before issue 13 (benchmarks/loader_legacy.py): PIL, float HSV in the worker,
              float32 samples through shared memory: the reference of the ratios
    gpu path  what training on a GPU uses: workers send uint8 (raw_images=True), the device finishes
    cpu path  what training on the CPU uses: workers finish the images (OpenCV float HSV)

Decoding alone in one process (PIL and OpenCV) is the cost no loader avoids.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def small_world(folder: Path):
    from ego3rt.synth import generate
    from ego3rt.synth.config import load_synth_config

    cfg = load_synth_config("demo", ["scenes=2", "samples_per_scene=4", "val_scenes=1", "blocks=[3, 3]"])
    return generate(folder / "demo", cfg)


def upscaled_copy(world, folder: Path, size_wh: tuple[int, int] = (1600, 900)) -> Path:
    """A copy of the world's root with every camera image resized to size_wh (tables updated to match)."""
    src, dst = Path(world.dataroot), folder / "paper"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".ego3rt_cache"))
    table = dst / world.version
    sample_data = json.loads((table / "sample_data.json").read_text())
    for sd in sample_data:
        if sd["fileformat"] == "jpg" and sd["width"]:
            sx, sy = size_wh[0] / sd["width"], size_wh[1] / sd["height"]
            with Image.open(dst / sd["filename"]) as im:
                im.convert("RGB").resize(size_wh, Image.BILINEAR).save(dst / sd["filename"], quality=92)
            sd["width"], sd["height"] = size_wh
    (table / "sample_data.json").write_text(json.dumps(sample_data))
    calibs = json.loads((table / "calibrated_sensor.json").read_text())
    for c in calibs:
        if c["camera_intrinsic"]:
            k = np.array(c["camera_intrinsic"])
            k[0] *= sx
            k[1] *= sy
            c["camera_intrinsic"] = k.tolist()
    (table / "calibrated_sensor.json").write_text(json.dumps(calibs))
    return dst


def run_config(root: Path, version: str, split: str):
    """The tiny preset's data pipeline (default: resize_scale (0.9375, 1), pad /32, caffe, photometric)."""
    from ego3rt.config import load_run_config

    return load_run_config("tiny", [f"data.dataroot={root}", f"data.version={version}", f"data.train_split={split}"])


def decode_only(dataset, samples: int) -> float:
    """samples/s of decoding the sample's images in this process (PIL), the unavoidable cost."""
    files = [[dataset.root / c["filename"] for c in r["images"]] for r in dataset.records]
    start, done = time.perf_counter(), 0
    while done < samples:
        for paths in files:
            for p in paths:
                with Image.open(p) as im:
                    np.asarray(im.convert("RGB"))
            done += 1
            if done == samples:
                break
    return done / (time.perf_counter() - start)


def decode_only_opencv(dataset, samples: int) -> float:
    """samples/s of decoding the sample's images with OpenCV (ego3rt.data.images.read_image, BGR)."""
    from ego3rt.data.images import read_image

    files = [[(dataset.root / c["filename"], c["hw"]) for c in r["images"]] for r in dataset.records]
    start, done = time.perf_counter(), 0
    while done < samples:
        for paths in files:
            for p, hw in paths:
                read_image(p, hw, order="bgr")
            done += 1
            if done == samples:
                break
    return done / (time.perf_counter() - start)


def make_dataset(cfg, split: str, kind: str):
    from ego3rt.data import NuScenesDataset
    from loader_legacy import LegacyDataset

    if kind == "before":
        return LegacyDataset(cfg, split, train=True)
    return NuScenesDataset(cfg, split, train=True, raw_images=kind == "gpu path")


def loader_rate(cfg, split: str, workers: int, samples: int, kind: str = "gpu path") -> float:
    """samples/s of build_loader(train=True, batch 1) after the first batch (worker start-up excluded)."""
    from ego3rt.data import build_loader

    loader = build_loader(cfg, split, train=True, batch_size=1, workers=workers, dataset=make_dataset(cfg, split, kind))
    done, start, epoch = -1, None, 0
    while done < samples:
        loader.sampler.set_epoch(epoch)  # a new order (and new draws) each pass
        epoch += 1
        for _ in loader:
            done += 1
            if done == 0:
                start = time.perf_counter()
            if done == samples:
                break
    return samples / (time.perf_counter() - start)


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    import torch

    from ego3rt.data import NuScenesDataset

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paper-root", default=None, help="an existing 1600x900 nuScenes-format root (with --paper-version/--paper-split)")
    parser.add_argument("--paper-version", default="v1.0-synth")
    parser.add_argument("--paper-split", default="synth_train")
    parser.add_argument("--samples", type=int, default=24, help="samples timed per setting")
    parser.add_argument("--out", default=str(ROOT / "runs" / "bench" / "loader.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_loader_"))
    try:
        world = small_world(tmp)
        split = sorted(world.splits)[0]
        paper_root = Path(args.paper_root) if args.paper_root else upscaled_copy(world, tmp)
        paper_split, paper_version = (args.paper_split, args.paper_version) if args.paper_root else (split, world.version)
        settings = {
            "demo 352x198 -> 330x198": run_config(world.dataroot, world.version, split),
            "paper 1600x900 -> 1500x900": run_config(paper_root, paper_version, paper_split),
        }
        rows = []
        for name, cfg in settings.items():
            dataset = NuScenesDataset(cfg, cfg.data.train_split, train=True)  # builds the index, untimed
            reference, reference_cv = decode_only(dataset, args.samples), decode_only_opencv(dataset, args.samples)
            for workers in (1, 2):
                rates = {kind: loader_rate(cfg, cfg.data.train_split, workers, args.samples, kind) for kind in KINDS}
                for kind in KINDS:
                    rows.append({"setting": name, "loader": kind, "workers": workers, "cameras": len(cfg.data.cameras),
                                 "samples_per_s": rates[kind], "ratio_to_before": rates[kind] / rates["before"],
                                 "decode_only_pil_samples_per_s": reference, "decode_only_opencv_samples_per_s": reference_cv})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{'setting':<28} {'loader':<9} {'workers':>7} {'samples/s':>10} {'x before':>9} {'decode PIL/s':>13} {'decode cv2/s':>13}")
    for r in rows:
        print(f"{r['setting']:<28} {r['loader']:<9} {r['workers']:>7} {r['samples_per_s']:>10.2f} {r['ratio_to_before']:>9.2f} "
              f"{r['decode_only_pil_samples_per_s']:>13.2f} {r['decode_only_opencv_samples_per_s']:>13.2f}")
    from ego3rt.data.loader import default_workers

    print(f"default workers per rank here (train.workers=-1): {default_workers()}")
    print(f"wrote {write_json(args.out, finite_json({'benchmark': 'loader', 'rows': rows}), indent=2)}")
    return 0


KINDS = ("before", "gpu path", "cpu path")


if __name__ == "__main__":
    sys.exit(main())
