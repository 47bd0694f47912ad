"""``ego3rt train``: train a preset on a nuScenes-format root (one process, or K under torchrun).

    ego3rt train --config tiny --data DIR --out runs/tiny [--set train.epochs=2] [--resume]
    torchrun --nproc_per_node=2 -m ego3rt train --config tiny --data DIR --out runs/tiny
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ego3rt.commands.config import add_config_arguments

HELP = "train a preset on a nuScenes-format data root (torchrun for several devices); --resume continues a run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--data", required=True, metavar="DIR", help="nuScenes-format data root (sets data.dataroot)")
    parser.add_argument("--version", default=None, help="table folder under --data (sets data.version; default: the preset's, else the only one)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="run directory: checkpoints, log.jsonl, tensorboard/ (default runs/<preset>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out exactly where it stopped")


def run(args: argparse.Namespace) -> int:
    import os

    from ego3rt.config import load_run_config
    from ego3rt.errors import UserError
    from ego3rt.outputs import check_output_dir
    from ego3rt.train.loop import train

    out = check_output_dir(Path("runs") / (Path(args.config).stem if args.config else "default")
                           if args.out is None else args.out, "--out")
    data = Path(args.data)
    if not data.is_dir():
        raise UserError(f"--data {data}: not a directory")
    overrides = [f"data.dataroot={data}", *([f"data.version={args.version}"] if args.version else []), *args.overrides]
    cfg = load_run_config(args.config, overrides)
    if not args.version and not (data / cfg.data.version).is_dir():  # e.g. a synthetic world's v1.0-synth
        from ego3rt.eval.devkit import guess_version

        cfg = load_run_config(args.config, [*overrides, f"data.version={guess_version(data)}"])
    best = train(cfg, out, resume=args.resume)
    if os.environ.get("RANK", "0") == "0":  # torchrun's rank; one line per run, not per process
        print(f"checkpoint: {best}")
        print(f"log: {out / 'log.jsonl'}  (tensorboard --logdir {out / 'tensorboard'})")
    return 0
