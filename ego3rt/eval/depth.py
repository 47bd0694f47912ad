"""How well a trained depth head (``model.depth_head``) places surfaces: errors by depth band on a split.

    python -m ego3rt.eval.depth --checkpoint RUN --data DIR [--split SPLIT] [--out depth.json]

Every cell of the head's map with a lidar target (the nearest return, as in training:
:mod:`ego3rt.train.depth`; the evaluation's image geometry, no augmentation) compares the expected
depth of the predicted distribution, sum_k p_k c_k over the bin centres c_k, with its target.
Per band of target depth: cells, median |error| (m), median |error| / depth, the share within
2 m, and the median signed error (negative: the head puts the surface nearer than it is).
"""

from __future__ import annotations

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
    from ego3rt.eval.probe_cli import probe_parser, run_probe

    parser = probe_parser("python -m ego3rt.eval.depth", __doc__, "checkpoint or run directory of a model with model.depth_head",
                          "nuScenes-format data root with the split's LIDAR_TOP files")
    args = parser.parse_args(argv)

    def probe(model, cfg, state, split: str) -> dict:
        if model.depth_head is None:
            raise UserError(f"--checkpoint {state['path']}: its model has no depth head (model.depth_head.enabled is false)")
        rows = depth_errors(model, cfg, split)
        if not rows:
            raise UserError(f"--split {split}: no lidar return of its samples falls in a camera image")
        print(f"Depth head on {split} ({args.data}): expected depth against the nearest lidar return per cell")
        print(format_rows(rows))
        return {"split": split, "rows": rows}

    return run_probe(args, probe)


if __name__ == "__main__":
    raise SystemExit(main())
