"""Do the paper's claims hold? Its ablations and two classic view transforms, trained on equal terms.

    .venv/bin/python benchmarks/bench_ablations.py [--config tiny] [--world demo] [--seeds 0,1]
        [--variants all] [--budget 1.0 | --epochs N] [--speed | --speed-only] [--out runs/bench/ablations]

Every variant is the ``--config`` preset with one change, trained with the same budget (``--budget``
x the preset's epochs), data (the ``--world`` synthetic world, generated once) and seeds, then scored
on the world's validation split by the devkit (mAP, NDS, mATE, mAOE) and the map IoU (drivable,
mIoU). Reported per variant: the mean over seeds and the spread (max - min), the parameter count
and the training samples/s; ``--speed`` adds the forward time and peak memory of every variant at
the tiny shapes and at the main preset's shapes, side by side in the same run. Writes
``ablations.json``, ``ablations.md`` and ``ablations.png``; a finished run is reused, so the
benchmark resumes where it stopped (one trained with other values of the keys set here is refused).
``--speed-only`` times the variants without training any (Ego3RT always among them, as the reference
of the ratios) and writes ``speed.json`` and ``speed.md``. ``--merge A.json,B.json`` trains nothing:
it joins the rows of earlier ``ablations.json`` files into one table and plot in ``--out``, for a
table measured over several invocations or machines; a variant trained in several of them, one seed
each (one run per lane), becomes one row of all its seeds (no seed may be in two files).

Besides the devkit's summary (mAP, NDS, mATE, mAOE) and the map IoU, every row has the car AP, the
car AP at the devkit's 2 m threshold and the mAP of the objects 30-50 m from the ego (README "Why
cars fail": the model finds directions, not distances; ``ego3rt.eval.ranges``).

The paper's setting: no depth supervision (``model.depth_head.enabled=false`` comes before the
``--set`` overrides, which may turn it back on; the tiny preset trains one, README "Depth supervision").

Variants (one change each against the preset):
    ego3rt            the preset itself (polar eyes, polar attention, adaptive offsets)
    rect-grid         a rectangular grid of as many eyes, no polar attention (which needs rays)
    no-polar-attn     polar grid without the polar attention
    fixed-offsets     MVAA offsets b only, not conditioned on the eye (paper: "adaptive?")
    offsets-quarter   ours: MVAA's initial offsets b a quarter of the authors' (0.25 and 0.5 cells of each
                      level instead of 1 and 2: at stride 32 a cell is 32 px, and the ground from 26 to 52 m
                      lies in 8 px of the front camera, so the authors' b can read far objects from near eyes)
    one-point         N_point = 1 per view and scale
    half-eyes         half the rays of eyes
    lss               Lift-Splat instead of the eyes (lifting image features forward)
    oft               an orthographic feature transform instead of the eyes (voxels projected)

Two of ours, not the paper's (README "Heights apart"), each eye at PILLAR heights, one MVAA point per
height per (view, scale, head):
    pillar-sum        the readings at all heights summed (BEVFormer's pillar)
    pillar-apart      each height's readings weighted and summed on their own, then the heights'
                      features concatenated and collapsed by a learned linear layer (as OFT's column)
    column-apart      pillar-apart at the heights of OFT's column (model.oft.heights), one point each
    quarter-apart     pillar-apart and offsets-quarter together (the two that placed cars better)

One of ours on the density of the eyes along the rays (README "Why cars fail": distance, not direction):
    rings-x2          twice the rings, as many rays (the tiny preset: 1.8 m between rings instead of 3.6 m,
                      about the 1.5 m of the BEV cells, where OFT reads one column per cell)
    rings-x2-apart    rings-x2 and pillar-apart together (the two that placed cars better)
    eyes-x4           twice the rings and twice the rays (the tiny preset: 40 x 128 eyes, 1.8 m between rings,
                      1.5 m between rays at 30 m)

One on the BEV cells (README "Car peaks one cell off": a peak one cell off decodes a cell off):
    finer-cells       detection cells 2/3 the preset's (the tiny preset: 1.0 m, 102 x 102, instead of 1.5 m)

And one on how the model generalises (README "Why cars fail": on its own training samples it places
far objects, on new scenes not):
    resize-jitter     every training image resized by a further U(JITTER) (intrinsics following), cut or
                      padded back to evaluation's size (BEVDet's image-view scale augmentation)

Two on the one setting of the loop no earlier table varied, the learning rate (the whole schedule scaled,
warm-up, cosine and its floor, every group alike):
    lr-x2             twice the preset's train.lr and train.min_lr
    lr-half           half of them

And one on the heatmap targets (the issue's suspect "the heatmap radius"):
    radius-1          the Gaussians' minimum radius 1 cell instead of the authors' 2 (at the tiny preset's
                      1.5 m cells: 1.5 m and sigma 0.75 m, nearer the authors' 1.2 m and 0.5 m at their 0.6 m
                      cells than 2 cells, 3 m and sigma 1.25 m; a car is 1.9 m wide, parked ones 2.7 m apart)
    radius-1-car      the same for the car group only, every other group keeping the preset's radius
    reg-window-1      the box code regressed also at the 8 cells around each centre cell (Gaussian-weighted,
                      the offset measured from each), so a learned peak one cell off decodes to the centre
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from ablation_table import DISTANCE, METRICS, merge, summary, write_table  # noqa: E402

PAPER = ["model.depth_head.enabled=false"]  # the paper's setting, whatever the preset says
PILLAR = (0.0, 0.5, 1.0, 1.5)  # m: the ground, a bonnet, a car's roof line, a van's
JITTER = (0.85, 1.2)  # about +-17 % in log scale; BEVDet's nuScenes range is 0.94-1.11 of its base size


def variants(cfg) -> dict[str, list[str]]:
    """Overrides of every variant, derived from the preset ``cfg`` (so any preset can be ablated)."""
    eyes = cfg.model.eyes
    side = round(math.sqrt(eyes.rings * eyes.rays))
    pillar = [f"model.eyes.heights={list(PILLAR)}", f"model.decoder.mvaa_points={len(PILLAR)}"]
    apart = [*pillar, "model.eyes.pillar=apart"]
    quarter = [f"model.decoder.offset_scale={cfg.model.decoder.offset_scale / 4}"]
    rings_x2 = [f"model.eyes.rings={2 * eyes.rings}"]
    return {
        "ego3rt": [],
        "rect-grid": ["model.eyes.layout=rect", f"model.eyes.rings={side}", f"model.eyes.rays={side}",
                      "model.decoder.polar_attention=false"],
        "no-polar-attn": ["model.decoder.polar_attention=false"],
        "fixed-offsets": ["model.decoder.adaptive_offsets=false"],
        "offsets-quarter": quarter,
        "one-point": ["model.decoder.mvaa_points=1"],
        "half-eyes": [f"model.eyes.rays={max(eyes.rays // 2, 2)}"],
        "lss": ["model.view_transform=lss"],
        "oft": ["model.view_transform=oft"],
        "pillar-sum": pillar,
        "pillar-apart": apart,
        "column-apart": [f"model.eyes.heights={list(cfg.model.oft.heights)}",
                         f"model.decoder.mvaa_points={len(cfg.model.oft.heights)}", "model.eyes.pillar=apart"],
        "quarter-apart": quarter + apart,
        "rings-x2": rings_x2,
        "rings-x2-apart": rings_x2 + apart,
        "eyes-x4": rings_x2 + [f"model.eyes.rays={2 * eyes.rays}"],
        "finer-cells": [f"grid.det_resolution={round(cfg.grid.det_resolution * 2 / 3, 6)}"],
        "resize-jitter": [f"data.resize_jitter={list(JITTER)}"],
        "lr-x2": [f"train.lr={2 * cfg.train.lr}", f"train.min_lr={2 * cfg.train.min_lr}"],
        "lr-half": [f"train.lr={cfg.train.lr / 2}", f"train.min_lr={cfg.train.min_lr / 2}"],
        "radius-1": ["train.loss.min_radius=1"],
        "radius-1-car": [f"train.loss.min_radius={[1, *cfg.train.loss.min_radius_of_group()[1:]]}"],
        "reg-window-1": ["train.loss.regression_radius=1"],
    }


def _check_reusable(out: Path, sets: list[str]) -> None:
    """UserError when the finished run in ``out`` was trained with other values of the keys this benchmark sets."""
    import yaml

    from ego3rt.config.loader import parse_override
    from ego3rt.errors import UserError
    from ego3rt.train.pointers import last_checkpoint

    checkpoint = last_checkpoint(out)
    saved = yaml.safe_load((checkpoint / "config.yaml").read_text()) if checkpoint else None
    for item in sets:
        keys, value = parse_override(item)
        found = saved
        for key in keys:
            found = found.get(key) if isinstance(found, dict) else None
        if found != value:
            raise UserError(f"{out}: a finished run with {'.'.join(keys)}={found!r}, this table needs {value!r}; "
                            f"remove the folder or choose another --out")


def _train(name: str, seed: int, overrides: list[str], args, data: list[str], epochs: int) -> dict:
    """Train one (variant, seed) in its own process (reused when finished); its metrics and speed."""
    out = args.out / f"{name}-seed{seed}"
    metrics_files = sorted((out / "eval").glob("step_*/metrics.json"))
    done = out / "done.json"
    sets = [*data, *overrides, f"train.seed={seed}", f"train.epochs={epochs}", f"train.eval_every={math.ceil(epochs)}", "train.progress=false"]
    if done.is_file():
        _check_reusable(out, sets)
    else:
        root = next(s.split("=", 1)[1] for s in data if s.startswith("data.dataroot="))
        command = [sys.executable, "-m", "ego3rt", "train", "--config", args.config, "--data", root, "--out", str(out),
                   *(["--resume"] if (out / "checkpoints").is_dir() else []), *sum((["--set", s] for s in sets), [])]
        started = time.perf_counter()
        finished = subprocess.run(command, capture_output=True, text=True)
        if finished.returncode != 0:
            last = (finished.stderr.strip().splitlines() or [f"exit {finished.returncode}"])[-1].removeprefix("error: ")
            from ego3rt.errors import UserError

            raise UserError(f"{name} seed {seed}: training in {out} failed: {last}")
        done.write_text(json.dumps({"train_minutes": (time.perf_counter() - started) / 60}))
        metrics_files = sorted((out / "eval").glob("step_*/metrics.json"))
    from ego3rt.eval.pipeline import headline

    full = json.loads(metrics_files[-1].read_text())
    metrics = {**headline(full), **_distance(full)}
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    rates = [r["samples_per_s"] for r in log if r["kind"] == "train"][1:]
    return {**metrics, "samples_per_s": statistics.median(rates) if rates else float("nan"),
            "train_minutes": json.loads(done.read_text())["train_minutes"]}


def _distance(metrics: dict) -> dict[str, float]:
    """The :data:`DISTANCE` scalars of one ``metrics.json`` (NaN where the evaluation has none)."""
    det = metrics.get("detection") or {}
    ranges = det.get("ranges") or {}
    found = {"car AP": (det.get("per_class") or {}).get("car", {}).get("AP"),
             "car AP@2m": (ranges.get("line_of_sight") or {}).get("car", {}).get("AP_2m"),
             "mAP 30-50m": (ranges.get("bands") or {}).get("30-50m", {}).get("mAP")}
    return {k: float(v) if isinstance(v, (int, float)) else float("nan") for k, v in found.items()}


def _speed(preset: str, overrides: list[str]) -> dict[str, float]:
    """Forward seconds (median of 3 after a warm-up) and peak RSS of one batch of 1 sample at ``preset``'s shapes."""
    code = r"""
import json, resource, statistics, sys, time, torch
from ego3rt.config import load_run_config
from ego3rt.model import build_model
from ego3rt.precision import autocast, autocast_dtype
cfg = load_run_config(sys.argv[1], sys.argv[2:])
model = build_model(cfg).eval()
if cfg.train.channels_last:
    model = model.to(memory_format=torch.channels_last)
h, w = cfg.data.resize_hw or (224, 352)
h, w = -(-h // 32) * 32, -(-w // 32) * 32
from ego3rt.geometry.rig_file import load_rig
rig = load_rig().resized(w, h)
from ego3rt.geometry.camera_rig import CameraRig
k = torch.tensor([c.intrinsic for c in rig.cameras]).float()[None]
e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
cameras = CameraRig(k, e, (h, w), torch.ones(1, 6, dtype=torch.bool))
images = torch.randn(1, 6, 3, h, w)
dtype = autocast_dtype(cfg.eval.precision, "cpu")
times = []
with torch.no_grad(), autocast("cpu", dtype):
    for _ in range(4):
        start = time.perf_counter(); model(images, cameras); times.append(time.perf_counter() - start)
print(json.dumps({"forward_s": statistics.median(times[1:]), "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "parameters": sum(p.numel() for p in model.parameters())}))
"""
    done = subprocess.run([sys.executable, "-c", code, preset, *overrides], capture_output=True, text=True)
    if done.returncode != 0:
        return {"forward_s": float("nan"), "peak_mib": float("nan"), "error": done.stderr.strip().splitlines()[-1:]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _chosen(table: dict[str, list[str]], spec: str) -> list[str]:
    """The variants named by ``--variants`` ("all" or comma-separated names); UserError for an unknown name."""
    from ego3rt.errors import UserError

    chosen = list(table) if spec == "all" else spec.split(",")
    unknown = [n for n in chosen if n not in table]
    if unknown:
        raise UserError(f"--variants: unknown {', '.join(unknown)} (expected some of {', '.join(table)})")
    return chosen


def _speed_table(args: argparse.Namespace) -> int:
    """``--speed-only``: forward time and peak memory of the variants at tiny and main shapes, in one run."""
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError
    from ego3rt.eval.results import finite_json, write_json

    try:
        table = variants(load_run_config(args.config, args.overrides))
        chosen = ["ego3rt", *(n for n in _chosen(table, args.variants) if n != "ego3rt")]
        main_table = variants(load_run_config("main"))
        args.out.mkdir(parents=True, exist_ok=True)
        rows = {}
        for name in chosen:
            print(f"[bench_ablations] timing {name}", flush=True)
            rows[name] = {"speed_tiny": _speed(args.config, [*args.overrides, *table[name]]),
                          "speed_main": _speed("main", main_table[name])}
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    ref = rows["ego3rt"]
    lines = ["| variant | forward s, tiny | x Ego3RT | forward s, main | x Ego3RT | peak GB, main |", "|---|---|---|---|---|---|"]
    for name, row in rows.items():
        tiny, main_ = row["speed_tiny"]["forward_s"], row["speed_main"]["forward_s"]
        lines.append(f"| {name} | {tiny:.3f} | {tiny / ref['speed_tiny']['forward_s']:.2f} | {main_:.1f} | "
                     f"{main_ / ref['speed_main']['forward_s']:.2f} | {row['speed_main']['peak_mib'] / 1024:.1f} |")
    text = "\n".join(lines)
    print(text)
    (args.out / "speed.md").write_text(text + "\n")
    write_json(args.out / "speed.json", finite_json({"config": args.config, "cpus": os.cpu_count(), "rows": rows}), indent=1)
    print(f"wrote {args.out / 'speed.json'}, {args.out / 'speed.md'}")
    return 0


def main() -> int:
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--world", default="demo")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--variants", default="all", help="comma-separated names, or all")
    parser.add_argument("--budget", type=float, default=1.0, help="epochs as a multiple of the preset's train.epochs")
    parser.add_argument("--epochs", type=float, help="epochs of every run, a fraction allowed (instead of --budget)")
    parser.add_argument("--speed", action="store_true", help="also time every variant's forward at tiny and main shapes")
    parser.add_argument("--speed-only", action="store_true", help="only time the variants (no training)")
    parser.add_argument("--merge", metavar="A.json,B.json", help="no training: one table of the rows of these ablations.json files")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/ablations"))
    args = parser.parse_args()
    args.overrides = [*PAPER, *args.overrides]
    if args.speed_only:
        return _speed_table(args)
    if args.merge:
        # the paper's variants first, then ours, as in every table
        return merge(args.merge, args.out, order=list(variants(load_run_config("tiny"))))
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
        if args.epochs is not None and not args.epochs > 0:
            raise UserError(f"--epochs: expected a positive number, got {args.epochs}")
        chosen = _chosen(variants(load_run_config(args.config, args.overrides)), args.variants)  # before the world is made
        from ego3rt.demo import prepare_world
        from ego3rt.synth.config import load_synth_config

        from ego3rt.outputs import check_output_dir

        check_output_dir(args.out, "--out")  # before the world is made
        args.out.mkdir(parents=True, exist_ok=True)
        synth = load_synth_config(args.world)
        world = prepare_world(args.out, synth, args.world, fresh=False)
        data = [f"data.dataroot={world.dataroot}", f"data.version={synth.version}",
                f"data.train_split={synth.train_split}", f"data.val_split={synth.val_split}", *args.overrides]
        base = load_run_config(args.config, data)
        table = variants(base)
        for name in chosen:
            load_run_config(args.config, [*data, *table[name]])  # a bad variant fails before any training
        epochs = args.epochs or base.train.epochs * args.budget
        rows: dict[str, dict] = {}
        started = time.perf_counter()
        for name in chosen:
            runs = []
            for seed in seeds:
                print(f"[bench_ablations] {name} seed {seed} ({epochs} epochs)", flush=True)
                runs.append(_train(name, seed, table[name], args, data, epochs))
            row = {key: summary([r[key] for r in runs if isinstance(r.get(key), float) and not math.isnan(r[key])])
                   for key in (*METRICS, *DISTANCE, "samples_per_s", "train_minutes")}
            from ego3rt.model import build_model

            row["parameters"] = sum(p.numel() for p in build_model(load_run_config(args.config, [*data, *table[name]])).parameters())
            if args.speed:
                row["speed_tiny"] = _speed(args.config, table[name])
                row["speed_main"] = _speed("main", variants(load_run_config("main"))[name])
            rows[name] = row
            print("  " + ", ".join(f"{k} {row[k]['mean']:.3f} (+-{row[k]['spread'] / 2:.3f})" for k in METRICS), flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    hours = (time.perf_counter() - started) / 3600
    print(f"{len(rows)} variants x {len(seeds)} seeds, {epochs} epochs each, this invocation {hours:.2f} h "
          f"({os.cpu_count()} CPUs; reused runs count nothing)")
    write_table(args.out, {"config": args.config, "seeds": seeds, "epochs": epochs, "hours": hours, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
