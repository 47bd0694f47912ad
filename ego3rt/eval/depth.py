"""How well a trained depth head (``model.depth_head``) places surfaces: errors by depth band on a split.

    python -m ego3rt.eval.depth --checkpoint RUN --data DIR [--split SPLIT] [--out depth.json]

Every cell of the head's map with a lidar target (the nearest return, as in training:
:mod:`ego3rt.train.depth`; the evaluation's image geometry, no augmentation) compares the expected
depth of the predicted distribution, sum_k p_k c_k over the bin centres c_k, with its target.
Per band of target depth: cells, median |error| (m), median |error| / depth, the share within
2 m, and the median signed error (negative: the head puts the surface nearer than it is).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch import Tensor

from ego3rt.errors import UserError

BANDS = ((1.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 40.0), (40.0, 50.0), (50.0, 61.0))


def band_errors(expected: Tensor, target: Tensor, bands=BANDS) -> list[dict]:
    """expected, target (V,) metres of the cells with a target -> one row per band holding cells."""
    rows = []
    for low, high in bands:
        inside = (target >= low) & (target < high)
        if not inside.any():
            continue
        error = expected[inside] - target[inside]
        rows.append({"band": f"{low:g}-{high:g} m", "cells": int(inside.sum()), "median_abs_error_m": float(error.abs().median()),
                     "median_relative_error": float((error.abs() / target[inside]).median()),
                     "within_2m": float((error.abs() < 2.0).float().mean()), "median_error_m": float(error.median())})
    return rows


@torch.no_grad()
def depth_errors(model, cfg, split: str, batch_size: int = 2) -> list[dict]:
    """Rows of :func:`band_errors` for ``model`` (eval mode, with a depth head) on ``split`` of ``cfg.data``."""
    from ego3rt.data.batch import collate
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.train.depth import depth_targets

    head = cfg.model.depth_head
    dataset = NuScenesDataset(cfg, split, train=False, lidar=True)
    device = next(model.parameters()).device
    centres = head.centres().to(device)
    expected, targets = [], []
    for start in range(0, len(dataset), batch_size):
        batch = collate([dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]).to(device)
        features = model.image_features(batch.images, batch.cameras.valid)
        logits = model.depth_head(features[head.level])  # b n d h w
        target = depth_targets(batch.points, batch.cameras, tuple(logits.shape[-2:]), batch.content_hw)
        has = target > 0
        expected.append((logits.softmax(2) * centres[:, None, None]).sum(2)[has].cpu())
        targets.append(target[has].cpu())
    return band_errors(torch.cat(expected), torch.cat(targets))


def format_rows(rows: list[dict]) -> str:
    lines = [f"{'target depth':<14}{'cells':>8}{'median |err|':>14}{'relative':>10}{'within 2 m':>12}{'median err':>12}"]
    for r in rows:
        lines.append(f"{r['band']:<14}{r['cells']:>8}{r['median_abs_error_m']:>12.2f} m{r['median_relative_error']:>10.3f}"
                     f"{r['within_2m']:>12.3f}{r['median_error_m']:>10.2f} m")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ego3rt.eval.depth", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="checkpoint or run directory of a model with model.depth_head")
    parser.add_argument("--data", required=True, help="nuScenes-format data root with the split's LIDAR_TOP files")
    parser.add_argument("--split", default=None, help="split name (default: the checkpoint's data.val_split)")
    parser.add_argument("--out", default=None, help="also write the rows as JSON here")
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    args = parser.parse_args(argv)
    try:
        from ego3rt.eval.model_io import load_trained_model
        from ego3rt.eval.results import write_json
        from ego3rt.outputs import check_output_file
        from ego3rt.train.distributed import pick_device

        out = check_output_file(args.out, "--out") if args.out else None
        model, cfg, state = load_trained_model(args.checkpoint, args.data, pick_device(args.device))
        if model.depth_head is None:
            raise UserError(f"--checkpoint {state['path']}: its model has no depth head (model.depth_head.enabled is false)")
        split = args.split or cfg.data.val_split
        rows = depth_errors(model, cfg, split)
        if not rows:
            raise UserError(f"--split {split}: no lidar return of its samples falls in a camera image")
        print(f"Depth head on {split} ({args.data}): expected depth against the nearest lidar return per cell")
        print(format_rows(rows))
        if out is not None:
            write_json(out, {"checkpoint": str(state["path"]), "split": split, "rows": rows}, indent=1)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
