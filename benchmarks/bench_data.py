"""Does more data help at the same budget? The main job's preset trained on worlds of more drives through its town.

    .venv/bin/python benchmarks/bench_data.py [--config tiny] [--world demo] [--train-scenes 9,36,135]
        [--seeds 0,1] [--score-seed 7] [--score-set "blocks=[4, 6]"] [--out runs/bench/data]

Every world is the ``--world`` preset with another number of training scenes (``scenes`` = N +
the preset's ``val_scenes``): the same seed, town and drives, so scene i is the same drive in all of
them and a larger world holds every drive of a smaller one. Every run trains for the optimiser steps
the preset takes on its own world (``train.epochs`` x its steps per epoch; ``--steps`` to choose), so
a larger world is seen fewer times, not longer. The runs are scored on a second world that none of
them saw, of another seed and town (``--score-seed``, ``--score-set``), on both of its splits, by the
devkit's DetectionEval and the map IoU. Reported per world: training samples, the world's generation
minutes, and per scoring split the mean over seeds and the spread (max - min) of mAP, NDS, mATE,
mAOE, drivable IoU, mIoU, car AP, car AP at 2 m and the mAP of objects 30-50 m away. Writes
``data.json``, ``data.md`` and ``data.png``. Not part of CI: one demo-length training per (world,
seed). A finished run is reused (one trained with other values of the keys set here is refused), so
the benchmark resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from ablation_table import DISTANCE, METRICS, cell, summary  # noqa: E402
from bench_ablations import _distance, _train  # noqa: E402


def _positive_ints(text: str, flag: str, example: str, zero: bool = False) -> list[int]:
    from ego3rt.errors import UserError

    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) < (0 if zero else 1):
        kind = "non-negative" if zero else "positive"
        raise UserError(f"{flag}: expected {kind} integers separated by commas, like {example}, got {text!r}")
    return values


def _world(out: Path, preset: str, overrides: list[str]):
    """(synth config, generated world, its generation minutes; 0 when an earlier invocation made it)."""
    from ego3rt.demo import prepare_world
    from ego3rt.synth.config import load_synth_config

    synth = load_synth_config(preset, overrides)
    started = time.perf_counter()
    world = prepare_world(out, synth, preset, fresh=False)
    minutes_file = out / "world_minutes.json"
    if not minutes_file.is_file():
        minutes_file.write_text(json.dumps({"minutes": (time.perf_counter() - started) / 60}))
    return synth, world, json.loads(minutes_file.read_text())["minutes"]


def _score(run: Path, world, split: str) -> dict[str, float]:
    """Headline and distance metrics of ``run``'s last checkpoint on ``split`` of ``world`` (reused when scored)."""
    from ego3rt.eval.pipeline import headline

    out = run / "score" / split
    if not (out / "metrics.json").is_file():
        from ego3rt.eval.model_io import decoder_for, load_trained_model
        from ego3rt.eval.pipeline import evaluate_model
        from ego3rt.train.distributed import pick_device
        from ego3rt.train.pointers import last_checkpoint

        device = pick_device("auto", 0)
        checkpoint = last_checkpoint(run)
        model, cfg, state = load_trained_model(checkpoint, str(world.dataroot), device)
        evaluate_model(model, cfg, split, out, device, decoder_for(cfg) if cfg.model.det_head else None,
                       extra={"checkpoint": str(checkpoint), "step": state["step"]})
    full = json.loads((out / "metrics.json").read_text())
    return {**headline(full), **_distance(full)}


def _plot(rows: list[dict], splits: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.6, 4.0), dpi=110)
    samples = [r["train_samples"] for r in rows]
    for key in ("mAP", "NDS", "iou/drivable_area", "mIoU", "car AP"):
        colour = None
        for split, style in zip(splits, ("-", "--")):
            means = [r["scores"][split][key]["mean"] for r in rows]
            halves = [r["scores"][split][key]["spread"] / 2 for r in rows]
            line = ax.errorbar(samples, means, yerr=halves, fmt="o" + style, capsize=2, color=colour,
                               label=f"{key.replace('iou/', 'IoU ')} ({split})")
            colour = line[0].get_color()
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(samples, [str(s) for s in samples])
    ax.set_xlabel("training samples (the same optimiser steps)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("more data, same steps: devkit metrics on a world no run saw", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _write(out: Path, table: dict) -> None:
    from ego3rt.eval.results import finite_json, write_json

    header = ["training scenes", "samples", "world min", "scored on", *METRICS, *DISTANCE]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table["rows"]:
        for split in table["score_splits"]:
            cells = [str(row["train_scenes"]), str(row["train_samples"]), f"{row['world_minutes']:.1f}", split]
            cells += [cell(row["scores"][split][k]) for k in (*METRICS, *DISTANCE)]
            lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    print(text)
    (out / "data.md").write_text(text + "\n")
    _plot(table["rows"], table["score_splits"], out / "data.png")
    write_json(out / "data.json", finite_json(table), indent=1)
    print(f"wrote {out / 'data.json'}, {out / 'data.md'}, {out / 'data.png'}")


def main() -> int:
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError
    from ego3rt.outputs import check_output_dir
    from ego3rt.synth.config import load_synth_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--world", default="demo", help="synthetic-world preset of the training worlds")
    parser.add_argument("--train-scenes", default="9,36,135", help="training scenes of each world (comma separated)")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps of every run (default: the preset's on --world)")
    parser.add_argument("--score-seed", type=int, default=7, help="seed of the scoring world")
    parser.add_argument("--score-set", action="append", default=None, metavar="KEY=VALUE",
                        help="synth override of the scoring world (repeatable; default: blocks=[4, 6])")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override of the training preset (repeatable)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/data"))
    args = parser.parse_args()
    score_set = ["blocks=[4, 6]"] if args.score_set is None else args.score_set
    try:
        scenes = _positive_ints(args.train_scenes, "--train-scenes", "9,36,135")
        seeds = _positive_ints(args.seeds, "--seeds", "0,1", zero=True)
        if args.steps is not None and args.steps < 1:
            raise UserError(f"--steps: expected a positive integer, got {args.steps}")
        synth = load_synth_config(args.world)
        score_overrides = [f"seed={args.score_seed}", *score_set]
        if synth.seed == args.score_seed:
            raise UserError(f"--score-seed {args.score_seed}: the training worlds' seed; the scoring world must be another")
        load_synth_config(args.world, score_overrides)  # a bad override fails before any world is made
        base = load_run_config(args.config, args.overrides)
        batches = (synth.scenes - synth.val_scenes) * synth.samples_per_scene // base.train.batch_size
        steps = args.steps or base.train.total_steps(math.ceil(batches / base.train.accumulate))
        check_output_dir(args.out, "--out")  # before the worlds are made
        args.out.mkdir(parents=True, exist_ok=True)
        print(f"[bench_data] scoring world: --world {args.world} with {' '.join(score_overrides)}", flush=True)
        score_synth, score_world, _ = _world(args.out / "score-world", args.world, score_overrides)
        score_splits = [score_synth.val_split, score_synth.train_split]
        rows = []
        for n in scenes:
            print(f"[bench_data] {n} training scenes ({n * synth.samples_per_scene} samples), {steps} steps", flush=True)
            world_synth, world, minutes = _world(args.out / f"world-{n}", args.world, [f"scenes={n + synth.val_scenes}"])
            data = [f"data.dataroot={world.dataroot}", f"data.version={world_synth.version}",
                    f"data.train_split={world_synth.train_split}", f"data.val_split={world_synth.val_split}"]
            runs = {split: [] for split in score_splits}
            minutes_trained = []
            for seed in seeds:
                print(f"  seed {seed}", flush=True)
                trained = _train(f"scenes{n}", seed, [*args.overrides, f"train.max_steps={steps}"], args, data,
                                 base.train.epochs)
                minutes_trained.append(trained["train_minutes"])
                for split in score_splits:
                    runs[split].append(_score(args.out / f"scenes{n}-seed{seed}", score_world, split))
            scores = {split: {key: summary([r[key] for r in found if isinstance(r.get(key), float) and not math.isnan(r[key])])
                              for key in (*METRICS, *DISTANCE)} for split, found in runs.items()}
            rows.append({"train_scenes": n, "train_samples": n * synth.samples_per_scene, "world_minutes": minutes,
                         "train_minutes": summary(minutes_trained), "scores": scores})
            print("  " + ", ".join(f"{split} mAP {scores[split]['mAP']['mean']:.3f}" for split in score_splits), flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    _write(args.out, {"config": args.config, "world": args.world, "seeds": seeds, "steps": steps,
                      "score_world": score_overrides, "score_splits": score_splits, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
