"""Synthetic world generation speed: samples per second (all cameras + LIDAR_TOP), per image size.

Reference in the same run: the demo image size (352x198); other sizes are reported as time
ratios to it, beside the ratio of their pixel counts (ray casting is linear in pixels plus a
fixed per-box cost). Times are CPU process time and wall time of rendering + sweeping +
encoding (JPEG, .pcd.bin) of a few key frames of one scene, excluding the town setup.

    .venv/bin/python benchmarks/bench_synth.py                      # 352x198 and 1600x900
    .venv/bin/python benchmarks/bench_synth.py --sizes 352x198 704x396 1600x900 --samples 3 --out runs/bench/synth.json
    .venv/bin/python benchmarks/bench_synth.py --demo      # also the whole demo preset, written to a temp dir
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _sample_cost(world, scene: int, samples: int) -> tuple[float, float]:
    """Mean (cpu seconds, wall seconds) per key frame: 6 images rendered + JPEG-encoded, one sweep."""
    from PIL import Image

    from ego3rt.synth.generate import _render
    from ego3rt.synth.lidar import scan
    from ego3rt.synth.world import STREAM_LIDAR, calibration_matrix, rng_for

    cfg, rig = world.cfg, world.rig
    cpu, wall = time.process_time(), time.perf_counter()
    for k in range(samples):
        for ci in range(len(rig.cameras)):
            rgb, _, _ = _render(world, scene, k, ci)
            Image.fromarray(rgb).save(io.BytesIO(), format="JPEG", quality=cfg.jpeg_quality)
        pose = world.ego_pose(scene, world.sensor_time(k, 0)) @ calibration_matrix(rig.lidar)
        points, _ = scan(world.solids(scene, k), pose, cfg.lidar_beams, cfg.lidar_azimuth_steps, cfg.lidar_max_range,
                         rng_for(cfg, STREAM_LIDAR, scene, k))
        points.tobytes()
    return (time.process_time() - cpu) / samples, (time.perf_counter() - wall) / samples


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["352x198", "1600x900"], help="WxH image sizes; the first is the reference")
    parser.add_argument("--samples", type=int, default=3, help="key frames timed per size")
    parser.add_argument("--out", default="runs/bench/synth.json")
    parser.add_argument("--demo", action="store_true", help="also time generating the whole demo preset")
    args = parser.parse_args()

    import torch

    from ego3rt.synth import SynthWorld, load_synth_config

    torch.set_num_threads(1)
    rows = []
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        cfg = load_synth_config("demo", [f"image_size=[{w}, {h}]", f"samples_per_scene={args.samples}", "scenes=2", "val_scenes=1"])
        world = SynthWorld(cfg)
        _ = world.scene(0), world.ground  # town setup, not timed
        cpu, wall = _sample_cost(world, 0, args.samples)
        rows.append({"size": size, "pixels": w * h, "cpu_s_per_sample": cpu, "wall_s_per_sample": wall,
                     "samples_per_s_cpu": 1.0 / cpu, "samples_per_s_wall": 1.0 / wall})
    ref = rows[0]
    for row in rows:
        row["time_ratio_to_ref"] = row["cpu_s_per_sample"] / ref["cpu_s_per_sample"]
        row["pixel_ratio_to_ref"] = row["pixels"] / ref["pixels"]
    print(f"{'size':>10} {'cpu s/sample':>13} {'wall s/sample':>14} {'samples/s (cpu)':>16} {'time x ref':>11} {'pixels x ref':>13}")
    for row in rows:
        print(f"{row['size']:>10} {row['cpu_s_per_sample']:>13.3f} {row['wall_s_per_sample']:>14.3f} {row['samples_per_s_cpu']:>16.2f} "
              f"{row['time_ratio_to_ref']:>11.2f} {row['pixel_ratio_to_ref']:>13.2f}")
    demo = None
    if args.demo:
        import tempfile

        from ego3rt.synth import generate

        cfg = load_synth_config("demo")
        with tempfile.TemporaryDirectory() as tmp:
            wall = time.perf_counter()
            generate(Path(tmp) / "demo", cfg)
            wall = time.perf_counter() - wall
        demo = {"scenes": cfg.scenes, "samples": cfg.scenes * cfg.samples_per_scene, "workers": cfg.workers, "wall_s": wall}
        print(f"demo preset: {demo['samples']} samples in {wall:.1f} s wall ({cfg.workers} workers)")
    result = {"benchmark": "synth", "cameras": 6, "lidar_rays": 32 * 1084, "rows": rows, "demo": demo, "numpy": np.__version__}
    print(f"wrote {write_json(args.out, finite_json(result), indent=1)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
