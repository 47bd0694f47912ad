"""The command line of the probes of a trained model (``python -m ego3rt.eval.depth``, ``.box_codes``).

Each takes --checkpoint, --data, --split, --out and --device; checks its own arguments and --out before
the work; loads the model; prints its rows and writes them to --out as JSON. A bad input is one
``error:`` line and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from ego3rt.errors import UserError

# (model in eval mode, run config, checkpoint state, split) -> the record written to --out
Probe = Callable[[Any, Any, dict, str], dict]


def probe_parser(prog: str, doc: str, checkpoint_help: str, data_help: str) -> argparse.ArgumentParser:
    """A parser with the arguments every probe shares; the probe adds its own."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help=checkpoint_help)
    parser.add_argument("--data", required=True, help=data_help)
    parser.add_argument("--split", default=None, help="split name (default: the checkpoint's data.val_split)")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    return parser


def run_probe(args: argparse.Namespace, probe: Probe, check: Callable[[], None] | None = None) -> int:
    """``check()`` (the probe's own arguments), --out, the model, then ``probe``; returns the exit code."""
    try:
        from ego3rt.eval.model_io import load_trained_model
        from ego3rt.eval.results import write_json
        from ego3rt.outputs import check_output_file
        from ego3rt.train.distributed import pick_device

        if check is not None:
            check()
        out = check_output_file(args.out, "--out") if args.out else None
        model, cfg, state = load_trained_model(args.checkpoint, args.data, pick_device(args.device))
        record = probe(model, cfg, state, args.split or cfg.data.val_split)
        if out is not None:
            write_json(out, {"checkpoint": str(state["path"]), **record}, indent=1)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
