"""``ego3rt demo``: the main job, from nothing to official metrics and a report.

synthetic world (demo preset) -> train the tiny CPU preset -> official nuScenes evaluation of
the trained model and of the same model untrained -> pictures -> ``report.md`` / ``report.html``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "main job: synthesise the demo world, train the tiny preset, evaluate officially, write a report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="run directory (default runs/demo)")
    parser.add_argument("--config", default="tiny", metavar="PRESET", help="training preset (default tiny)")
    parser.add_argument("--world", default="demo", metavar="PRESET", help="synthetic-world preset (default demo)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override of the training preset, e.g. --set train.epochs=2 (repeatable)")
    parser.add_argument("--world-set", dest="world_overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override of the world preset, e.g. --world-set scenes=4 (repeatable)")
    parser.add_argument("--fresh", action="store_true", help="regenerate the world and retrain even if they exist")


def run(args: argparse.Namespace) -> int:
    from ego3rt.demo import run_demo
    from ego3rt.outputs import check_output_dir

    check_output_dir(args.out, "--out")
    run_demo(args.out, args.config, args.overrides, args.world, args.world_overrides, fresh=args.fresh)
    return 0
