"""``ego3rt visualize``: pictures of a checkpoint on one sample, plus the split's statistics and the run's curves."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "draw a checkpoint's predictions on samples (BEV, cameras, 3D representation), dataset statistics and curves"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint or run directory of `ego3rt train`")
    parser.add_argument("--data", required=True, metavar="DIR", help="nuScenes-format data root")
    parser.add_argument("--split", default=None, help="split name (default: the checkpoint's data.val_split)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--sample", default=None, metavar="TOKEN", help="sample token to draw")
    which.add_argument("--index", type=int, nargs="+", default=[0], metavar="I",
                       help="position(s) of the sample(s) in the split (default 0); later ones are named index<I>_*.png")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the pictures")
    parser.add_argument("--version", default=None, help="table folder under --data (default: the checkpoint's, or the only one)")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--score-threshold", type=float, default=0.3, metavar="S", help="draw boxes scoring at least S (default 0.3)")
    parser.add_argument("--no-gt", action="store_true", help="leave the ground truth out of the pictures")
    parser.add_argument("--no-pca", action="store_true", help="only the channel mean of the 3D representation")
    parser.add_argument("--no-stats", action="store_true", help="skip the split's object statistics")
    parser.add_argument("--eval-dir", default=None, type=Path, metavar="DIR",
                        help="output folder of `ego3rt eval` (its results.json, or the devkit's metrics_details.json) "
                             "for precision-recall curves")


def run(args: argparse.Namespace) -> int:
    from ego3rt.outputs import check_output_dir
    from ego3rt.viz.visualize import visualize_checkpoint

    check_output_dir(args.out, "--out")  # before the model runs
    result = visualize_checkpoint(
        args.checkpoint, args.data, args.out, split=args.split, sample=args.sample, index=args.index,
        version=args.version, device=args.device, score_threshold=args.score_threshold, with_gt=not args.no_gt,
        pca=not args.no_pca, stats=not args.no_stats, eval_dir=args.eval_dir,
    )
    print(f"sample {result['sample']} (index {result['index']} of split {result['split']}, checkpoint step {result['step']})")
    for path in result["pictures"].values():
        print(f"wrote {path}")
    return 0
