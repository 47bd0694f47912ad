"""Does longer training keep improving? The main job's preset trained for 1x, 2x and 4x its budget.

    .venv/bin/python benchmarks/bench_learning.py [--config tiny] [--world demo] [--multiples 1,2,4]
        [--data DIR] [--score DATA:SPLIT ...] [--out runs/bench/learning]

Every run starts from the same seed on the same synthetic world (generated from the ``--world``
preset, or ``--data``) and differs only in its epoch budget (``multiple x train.epochs`` of the
preset; the learning-rate schedule stretches with it). Each is scored on the world's validation
split by the devkit's DetectionEval and the map IoU, as ``make demo`` scores its run, and on every
``--score DATA:SPLIT`` (a split of another nuScenes-format root, e.g. a second synthetic world: the
validation drives of one town measure partly memory of its streets). Writes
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
OWN = "own validation split"


def _flat(metrics: dict) -> dict:
    """The headline scalars of a metrics.json, and car AP."""
    from ego3rt.eval.pipeline import headline

    per_class = {name: row["AP"] for name, row in (metrics.get("detection") or {}).get("per_class", {}).items()}
    return {**headline(metrics), "car AP": per_class.get("car")}


def _parse_scores(values: list[str], trained: str) -> list[tuple[str, str]]:
    """``--score DATA:SPLIT`` values -> (data root, split), each checked against its tables before any training,
    in the table folder ``ego3rt eval`` would read for runs of version ``trained`` (:func:`devkit.version_for`)."""
    from ego3rt.errors import UserError
    from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens, version_for

    pairs = []
    for value in values:
        data, colon, split = value.rpartition(":")
        if not colon or not data or not split:
            raise UserError(f"--score {value!r}: expected DATA:SPLIT, e.g. W7:synth_val")
        if not Path(data).is_dir():
            raise UserError(f"--score {value}: {data} is not a directory")
        try:
            split_sample_tokens(open_nuscenes(data, version_for(data, trained)), split, "split")
        except UserError as error:
            raise UserError(f"--score {value}: {error}") from None
        pairs.append((data, split))
    return pairs


def _score_elsewhere(run: Path, data: str, split: str, out: Path) -> dict:
    """The metrics of the run's last checkpoint (the one its own row reads) on ``split`` of ``data``, as ``ego3rt
    eval`` scores them; reused from ``out`` when there."""
    from dataclasses import replace

    from ego3rt.eval.devkit import version_for
    from ego3rt.eval.model_io import decoder_for, load_trained_model
    from ego3rt.eval.pipeline import evaluate_model
    from ego3rt.train.distributed import pick_device
    from ego3rt.train.pointers import last_checkpoint

    path = out / "metrics.json"
    if not path.is_file():
        device = pick_device("auto", 0)
        model, cfg, state = load_trained_model(last_checkpoint(run), data, device)
        cfg = replace(cfg, data=replace(cfg.data, version=version_for(data, cfg.data.version)))
        evaluate_model(model, cfg, split, out, device, decoder_for(cfg) if cfg.model.det_head else None,
                       extra={"checkpoint": str(state["path"]), "step": state["step"]})
    return _flat(json.loads(path.read_text()))


def _run(cfg, out: Path) -> dict:
    from ego3rt.train.loop import train
    from ego3rt.train.pointers import holds_a_run

    done = out / "done.json"  # a finished run is reused (its training minutes recorded when it finished)
    started = time.perf_counter()
    best = train(cfg, out, resume=bool(holds_a_run(out)) if out.is_dir() else False)
    if not done.is_file():
        done.write_text(json.dumps({"train_minutes": (time.perf_counter() - started) / 60}))
    minutes = json.loads(done.read_text())["train_minutes"]
    metrics = json.loads(sorted((out / "eval").glob("step_*/metrics.json"))[-1].read_text())
    return {**_flat(metrics), "train_minutes": minutes, "checkpoint": str(best)}


def _short(where: str) -> str:
    """"/path/to/W7:synth_val" -> "W7:synth_val" for the table and the plot (learning.json keeps the path)."""
    root, colon, split = where.rpartition(":")
    return f"{Path(root).name}:{split}" if colon else where


def _table(rows: list[dict]) -> str:
    header = ["budget", "samples seen", "train min", "scored on", *METRICS, "car AP"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        for where, flat in [(OWN, row), *row.get("elsewhere", {}).items()]:
            cells = [f"{row['multiple']}x ({row['epochs']} epochs)", str(row["samples_seen"]), f"{row['train_minutes']:.1f}", _short(where)]
            cells += [f"{flat[k]:.3f}" if isinstance(flat.get(k), float) else "-" for k in (*METRICS, "car AP")]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _plot(rows: list[dict], path: Path) -> None:
    """Metrics against samples seen: the own validation split solid, each --score split dashed (mAP, NDS, mIoU)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    seen = [r["samples_seen"] for r in rows]
    colours = {}
    for key in ("mAP", "NDS", "car AP", "mIoU", "iou/drivable_area", "mAOE"):
        (line,) = ax.plot(seen, [r.get(key) for r in rows], marker="o", label=key.replace("iou/", "IoU "))
        colours[key] = line.get_color()
    styles = iter(("--", ":", "-."))
    for where in rows[0].get("elsewhere", {}):
        style = next(styles, "--")
        for key in ("mAP", "NDS", "mIoU"):
            ax.plot(seen, [r["elsewhere"][where].get(key) for r in rows], marker=".", linestyle=style,
                    color=colours[key], label=f"{key}, {_short(where)}")
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(seen, [f"{r['multiple']}x\n{r['samples_seen']}" for r in rows])
    ax.set_xlabel("training budget (x demo) / samples seen")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncols=2)
    ax.set_title("longer training: devkit metrics (solid: the world's own validation split)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError
    from ego3rt.eval.results import finite_json, write_json
    from ego3rt.synth.config import load_synth_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="tiny")
    parser.add_argument("--world", default="demo", help="synthetic-world preset (ignored with --data)")
    parser.add_argument("--data", default=None, help="a nuScenes-format root instead of a generated world")
    parser.add_argument("--multiples", default="1,2,4", help="budgets as multiples of the preset's train.epochs")
    parser.add_argument("--score", action="append", default=[], metavar="DATA:SPLIT",
                        help="also score every run on this split of this data root (repeatable)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/learning"))
    args = parser.parse_args(argv)
    try:
        multiples = [int(m) for m in args.multiples.split(",")]
        if not multiples or min(multiples) < 1:
            raise ValueError
    except ValueError:
        print(f"error: --multiples: expected positive integers like 1,2,4, got {args.multiples!r}", file=sys.stderr)
        return 2
    try:
        synth = None if args.data else load_synth_config(args.world)
        checked = load_run_config(args.config, args.overrides)  # a bad --set fails before any world or training
        trained = synth.version if synth else checked.data.version
        elsewhere = _parse_scores(args.score, trained)  # before any world or training
        args.out.mkdir(parents=True, exist_ok=True)
        data = [f"data.dataroot={args.data}"] if args.data else []
        if synth:
            from ego3rt.demo import prepare_world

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
            run = args.out / f"x{multiple}"
            row = {"multiple": multiple, "epochs": epochs, **_run(cfg, run)}
            log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
            steps = max(r["step"] for r in log)
            row["samples_seen"] = steps * cfg.train.batch_size * cfg.train.accumulate
            row["elsewhere"] = {f"{root}:{split}": _score_elsewhere(run, root, split, run / "scored" / f"{i}_{Path(root).name}_{split}")
                                for i, (root, split) in enumerate(elsewhere)}
            rows.append(row)
            for where, flat in [(OWN, row), *row["elsewhere"].items()]:
                print(f"  {where}: " + ", ".join(f"{k} {flat[k]:.3f}" for k in METRICS if isinstance(flat.get(k), float)), flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    table = _table(rows)
    print(table)
    (args.out / "learning.md").write_text(table + "\n")
    _plot(rows, args.out / "learning.png")
    print(f"wrote {write_json(args.out / 'learning.json', finite_json({'config': args.config, 'rows': rows}), indent=1)}, "
          f"{args.out / 'learning.md'}, {args.out / 'learning.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
