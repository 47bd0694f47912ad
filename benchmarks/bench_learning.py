"""Does longer training keep improving? The main job's preset trained for 1x, 2x and 4x its budget.

    .venv/bin/python benchmarks/bench_learning.py [--config tiny] [--world demo] [--multiples 1,2,4]
        [--data DIR] [--out runs/bench/learning]

Every run starts from the same seed on the same synthetic world (generated from the ``--world``
preset, or ``--data``) and differs only in its epoch budget (``multiple x train.epochs`` of the
preset; the learning-rate schedule stretches with it). Each is scored on the world's validation
split by the devkit's DetectionEval and the map IoU, as ``make demo`` scores its run. Writes
``learning.json``, ``learning.md`` (the table) and ``learning.png`` (metrics against training
samples seen). Not part of CI: 1 + 2 + 4 = 7 times the demo's training time. A finished run is
reused: ``make demo``'s ``runs/demo/train`` copied to ``OUT/x1`` (with ``--data runs/demo/world``,
the same data root string) is the 1x run, if a ``done.json`` with its training minutes is beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

METRICS = ("mAP", "NDS", "mATE", "mAOE", "mAVE", "mIoU", "iou/drivable_area")


def _run(cfg, out: Path) -> dict:
    from ego3rt.eval.pipeline import headline
    from ego3rt.train.loop import train

    from ego3rt.train.pointers import holds_a_run

    done = out / "done.json"  # a finished run is reused (its training minutes recorded when it finished)
    started = time.perf_counter()
    best = train(cfg, out, resume=bool(holds_a_run(out)) if out.is_dir() else False)
    if not done.is_file():
        done.write_text(json.dumps({"train_minutes": (time.perf_counter() - started) / 60}))
    minutes = json.loads(done.read_text())["train_minutes"]
    metrics = json.loads(sorted((out / "eval").glob("step_*/metrics.json"))[-1].read_text())
    flat = headline(metrics)
    per_class = {name: row["AP"] for name, row in (metrics.get("detection") or {}).get("per_class", {}).items()}
    return {**flat, "car AP": per_class.get("car"), "train_minutes": minutes, "checkpoint": str(best)}


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    seen = [r["samples_seen"] for r in rows]
    for key in ("mAP", "NDS", "car AP", "mIoU", "iou/drivable_area", "mAOE"):
        ax.plot(seen, [r.get(key) for r in rows], marker="o", label=key.replace("iou/", "IoU "))
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(seen, [f"{r['multiple']}x\n{r['samples_seen']}" for r in rows])
    ax.set_xlabel("training budget (x demo) / samples seen")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncols=2)
    ax.set_title("longer training: devkit metrics on the validation split", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> int:
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--world", default="demo", help="synthetic-world preset (ignored with --data)")
    parser.add_argument("--data", default=None, help="a nuScenes-format root instead of a generated world")
    parser.add_argument("--multiples", default="1,2,4", help="budgets as multiples of the preset's train.epochs")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/learning"))
    args = parser.parse_args()
    try:
        multiples = [int(m) for m in args.multiples.split(",")]
        if not multiples or min(multiples) < 1:
            raise ValueError
    except ValueError:
        print(f"error: --multiples: expected positive integers like 1,2,4, got {args.multiples!r}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        data = [f"data.dataroot={args.data}"] if args.data else []
        if not args.data:
            from ego3rt.demo import prepare_world
            from ego3rt.synth.config import load_synth_config

            synth = load_synth_config(args.world)
            world = prepare_world(args.out, synth, args.world, fresh=False)
            data = [f"data.dataroot={world.dataroot}", f"data.version={synth.version}",
                    f"data.train_split={synth.train_split}", f"data.val_split={synth.val_split}"]
        base = load_run_config(args.config, [*data, *args.overrides])
        rows = []
        for multiple in multiples:
            epochs = base.train.epochs * multiple
            every = base.train.eval_every * multiple if base.train.eval_every > 0 else epochs  # the preset's evaluations, stretched
            cfg = load_run_config(args.config, [*data, *args.overrides, f"train.epochs={epochs}", f"train.eval_every={every}",
                                                "train.progress=false"])
            print(f"[bench_learning] {multiple}x: {epochs} epochs", flush=True)
            row = {"multiple": multiple, "epochs": epochs, **_run(cfg, args.out / f"x{multiple}")}
            log = [json.loads(line) for line in (args.out / f"x{multiple}" / "log.jsonl").read_text().splitlines()]
            steps = max(r["step"] for r in log)
            row["samples_seen"] = steps * cfg.train.batch_size * cfg.train.accumulate
            rows.append(row)
            print("  " + ", ".join(f"{k} {row[k]:.3f}" for k in METRICS if isinstance(row.get(k), float)), flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    header = ["budget", "samples seen", "train min", *METRICS, "car AP"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [f"{row['multiple']}x ({row['epochs']} epochs)", str(row["samples_seen"]), f"{row['train_minutes']:.1f}"]
        cells += [f"{row[k]:.3f}" if isinstance(row.get(k), float) else "-" for k in (*METRICS, "car AP")]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    (args.out / "learning.md").write_text(table + "\n")
    _plot(rows, args.out / "learning.png")
    print(f"wrote {write_json(args.out / 'learning.json', finite_json({'config': args.config, 'rows': rows}), indent=1)}, "
          f"{args.out / 'learning.md'}, {args.out / 'learning.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
