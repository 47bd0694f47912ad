"""``ego3rt visualize``: pictures of a checkpoint on one sample, plus the split's statistics and the run's curves."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "draw a checkpoint's predictions on one sample (BEV, cameras, 3D representation), dataset statistics and curves"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint or run directory of `ego3rt train`")
    parser.add_argument("--data", required=True, metavar="DIR", help="nuScenes-format data root")
    parser.add_argument("--split", default=None, help="split name (default: the checkpoint's data.val_split)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--sample", default=None, metavar="TOKEN", help="sample token to draw")
    which.add_argument("--index", type=int, default=0, metavar="I", help="position of the sample in the split (default 0)")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the pictures")
    parser.add_argument("--version", default=None, help="table folder under --data (default: the checkpoint's, or the only one)")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--score-threshold", type=float, default=0.3, metavar="S", help="draw boxes scoring at least S (default 0.3)")
    parser.add_argument("--no-gt", action="store_true", help="leave the ground truth out of the pictures")
    parser.add_argument("--no-pca", action="store_true", help="only the channel mean of the 3D representation")
    parser.add_argument("--no-stats", action="store_true", help="skip the split's object statistics")
    parser.add_argument("--eval-dir", default=None, type=Path, metavar="DIR",
                        help="devkit evaluation output (metrics_summary.json + metrics_details.json) for PR curves")


def run(args: argparse.Namespace) -> int:
    from types import SimpleNamespace

    import torch

    from ego3rt.data.batch import collate
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.errors import UserError
    from ego3rt.eval.model_io import decoder_for, load_run
    from ego3rt.viz.report import run_pictures
    from ego3rt.viz.sample import render_sample

    if not 0.0 <= args.score_threshold <= 1.0:
        raise UserError(f"--score-threshold: expected a score in [0, 1], got {args.score_threshold}")
    options = SimpleNamespace(data=args.data, version=args.version, batch_size=None, workers=None, device=args.device)
    model, cfg, state = load_run(args.checkpoint, options)
    split = args.split or cfg.data.val_split
    dataset = NuScenesDataset(cfg, split, train=False)
    index = _sample_index(dataset, args.sample, args.index, split)
    batch = collate([dataset[index]])
    device = next(model.parameters()).device
    with torch.no_grad():
        out = model(batch.images.to(device), batch.cameras.to(device))
    detections = decoder_for(cfg)(out.det)[0] if out.det else None
    eyes = getattr(model, "eyes", None)
    polar_grid = eyes.polar if eyes is not None and getattr(eyes, "layout", "polar") == "polar" else None
    written = render_sample(
        args.out, cfg, batch, 0, detections=detections, seg_logits=None if out.seg is None else out.seg[0],
        polar=out.polar[0], bev_features=eyes.to_bev(out.polar[:1])[0] if eyes is not None else None,
        polar_grid=polar_grid, with_gt=not args.no_gt, score_threshold=args.score_threshold, pca=not args.no_pca,
    )
    if not args.no_stats:
        written.append(_statistics(args.out, cfg, split))
    run_dir = _run_dir(Path(state["path"]))
    if run_dir is not None:
        written += run_pictures(run_dir, args.eval_dir, out_dir=args.out)
    elif args.eval_dir is not None:
        from ego3rt.viz.curves import render_pr_curves

        written.append(render_pr_curves(args.out / "pr_curves.png", args.eval_dir))
    print(f"sample {batch.sample_tokens[0]} (index {index} of split {split}, checkpoint step {state['step']})")
    for path in written:
        print(f"wrote {path}")
    return 0


def _sample_index(dataset, token: str | None, index: int, split: str) -> int:
    from ego3rt.errors import UserError

    if len(dataset) == 0:
        raise UserError(f"--split {split}: has no samples")
    if token is not None:
        tokens = [record["token"] for record in dataset.records]
        if token not in tokens:
            raise UserError(f"--sample {token}: not a sample of split {split}")
        return tokens.index(token)
    if not 0 <= index < len(dataset):
        raise UserError(f"--index {index}: expected 0..{len(dataset) - 1} (split {split} has {len(dataset)} samples)")
    return index


def _statistics(out: Path, cfg, split: str) -> Path:
    from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
    from ego3rt.geometry.grid import BevGrid
    from ego3rt.viz.stats import class_counts, location_heatmap, object_locations, render_stats

    nusc = open_nuscenes(cfg.data.dataroot, cfg.data.version)
    xy, labels = object_locations(nusc, split_sample_tokens(nusc, split))
    grid = BevGrid.square(cfg.grid.half_extent, 1.0 if cfg.grid.half_extent % 1 == 0 else cfg.grid.det_resolution)
    return render_stats(out / "stats.png", location_heatmap(xy, grid), class_counts(labels), grid, title=f"split {split}")


def _run_dir(checkpoint: Path) -> Path | None:
    """RUN for a checkpoint at RUN/checkpoints/step_N (None for a checkpoint kept elsewhere)."""
    return checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else None

