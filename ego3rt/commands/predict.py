"""``ego3rt predict``: a nuScenes results JSON of a checkpoint for every sample of a split (annotated or not)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ego3rt.commands.eval import add_model_arguments

HELP = "write a nuScenes detection results JSON of a checkpoint for a split (also splits without annotations)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint or run directory of `ego3rt train`")
    parser.add_argument("--out", required=True, metavar="FILE", help="results JSON to write")
    add_model_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from ego3rt.errors import UserError
    from ego3rt.eval.model_io import decoder_for, load_run
    from ego3rt.eval.pipeline import complete_and_write, infer_split
    from ego3rt.outputs import check_output_file
    from ego3rt.train.distributed import cleanup, init_distributed

    check_output_file(args.out, "--out")  # before the inference, not after it
    info = init_distributed(args.device)
    try:
        model, cfg, _ = load_run(args.checkpoint, args)
        split = args.split or cfg.data.val_split
        writer = infer_split(model, cfg, split, info.device, decoder_for(cfg), info, progress=args.progress and info.is_main)
        if writer is None:  # not rank 0
            return 0
        if not writer.results:
            raise UserError(f"--checkpoint {args.checkpoint}: the model has no detection head (train.mode seg?)")
        path = complete_and_write(writer, cfg, split, Path(args.out))
        boxes = sum(len(v) for v in writer.results.values())
        print(f"results: {path} ({len(writer.results)} samples, {boxes} boxes)")
        return 0
    finally:
        cleanup()
