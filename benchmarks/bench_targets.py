"""Cost of the CenterPoint targets, detection loss, decoding and BEV augmentation at main-preset shapes.

References in the same run (ratios in the table):
  targets   vs a per-object Python loop drawing each Gaussian in its window (mmdet3d's way); the
            two heatmaps are checked equal first.
  loss      vs the sigmoid + sum of the same head maps (a memory-traffic floor).
  decode    vs top-k alone (what the score threshold + per-class circle NMS add).
  augment   maps (B, 5, 480, 480) vs the model's feature warp (B, 256, 160, 160).

    .venv/bin/python benchmarks/bench_targets.py [--batch 4] [--objects 60] [--threads 1] [--out runs/bench/targets.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ego3rt.classes import TASK_GROUPS  # noqa: E402
from ego3rt.geometry.grid import BevGrid, warp_bev  # noqa: E402
from ego3rt.train.augment import BevAugmentation  # noqa: E402
from ego3rt.postprocess.decode import decode_detections  # noqa: E402
from ego3rt.train.loss_config import AugmentConfig, DecodeConfig, LossConfig  # noqa: E402
from ego3rt.train.losses import DetectionLoss  # noqa: E402
from ego3rt.train.targets import LOCAL_INDEX, TASK_OF_CLASS, build_targets, gaussian_radius  # noqa: E402


def best_of(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def loop_heatmaps(boxes: list[torch.Tensor], labels: list[torch.Tensor], grid: BevGrid, cfg: LossConfig) -> list[torch.Tensor]:
    """Reference: one Python iteration per object, its Gaussian drawn in its (2r+1)^2 window."""
    h, w = grid.shape
    out = [torch.zeros(len(boxes), len(g), h, w) for g in TASK_GROUPS]
    for b, (box, label) in enumerate(zip(boxes, labels)):
        colrow = grid.pixel_from_metric(box[:, :2])
        for k in range(len(box)):
            ix, iy = int(colrow[k, 0].floor()), int(colrow[k, 1].floor())
            if not (0 <= ix < w and 0 <= iy < h):
                continue
            r = gaussian_radius(box[k:k + 1, 3] / grid.resolution, box[k:k + 1, 4] / grid.resolution, cfg.gaussian_overlap)
            r = max(cfg.min_radius_of_class()[int(label[k])], int(r))
            sigma = (2 * r + 1) / 6
            ys, xs = torch.arange(-r, r + 1, dtype=torch.float32)[:, None], torch.arange(-r, r + 1, dtype=torch.float32)[None]
            gauss = torch.exp(-(xs**2 + ys**2) / (2 * sigma**2))
            x0, x1, y0, y1 = max(ix - r, 0), min(ix + r + 1, w), max(iy - r, 0), min(iy + r + 1, h)
            patch = gauss[y0 - iy + r:y1 - iy + r, x0 - ix + r:x1 - ix + r]
            heat = out[TASK_OF_CLASS[int(label[k])]][b, LOCAL_INDEX[int(label[k])]]
            heat[y0:y1, x0:x1] = torch.maximum(heat[y0:y1, x0:x1], patch)
    return out


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--objects", type=int, default=60, help="boxes per sample (nuScenes mean is ~40)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("runs/bench/targets.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    grid, seg_grid = BevGrid.square(48.0, 0.6), BevGrid.square(48.0, 0.2)
    g = torch.Generator().manual_seed(0)
    boxes, labels = [], []
    for _ in range(args.batch):
        box = torch.rand(args.objects, 9, generator=g)
        box[:, :2] = box[:, :2] * 94 - 47
        box[:, 3:6] = box[:, 3:6] * 4 + 0.5
        box[:, 6] = box[:, 6] * 6.28 - 3.14
        boxes.append(box)
        labels.append(torch.randint(0, 10, (args.objects,), generator=g))
    cfg = LossConfig()
    targets = build_targets(boxes, labels, grid, cfg)
    for ours, ref in zip(targets, loop_heatmaps(boxes, labels, grid, cfg)):
        torch.testing.assert_close(ours.heatmap, ref, atol=1e-6, rtol=0)
    h, w = grid.shape
    shapes = {"reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}
    det = [dict({"heatmap": torch.randn(args.batch, len(grp), h, w, generator=g) - 3},
                **{k: torch.randn(args.batch, c, h, w, generator=g) for k, c in shapes.items()}) for grp in TASK_GROUPS]
    trainable = [{k: v.clone().requires_grad_() for k, v in d.items()} for d in det]
    loss = DetectionLoss(cfg)
    aug = BevAugmentation.draw(args.batch, AugmentConfig(rotate_prob=1.0, scale_prob=1.0), g)
    maps = (torch.rand(args.batch, 5, *seg_grid.shape, generator=g) > 0.5).float()
    features = torch.randn(args.batch, 256, h, w, generator=g)

    def floor_loss() -> None:
        torch.stack([v.sigmoid().sum() for d in trainable for v in d.values()]).sum().backward()

    rows = [
        ("build_targets", best_of(lambda: build_targets(boxes, labels, grid, cfg), args.repeat),
         "per-object loop", best_of(lambda: loop_heatmaps(boxes, labels, grid, cfg), 1)),
        ("DetectionLoss fwd+bwd", best_of(lambda: loss(trainable, targets)["det.total"].backward(), args.repeat),
         "sigmoid+sum fwd+bwd", best_of(floor_loss, args.repeat)),
        ("decode_detections", best_of(lambda: decode_detections(det, grid, DecodeConfig()), args.repeat),
         "top-k only", best_of(lambda: [d["heatmap"].sigmoid().reshape(args.batch, -1).topk(500) for d in det], args.repeat)),
        ("augment boxes+maps", best_of(lambda: (aug.boxes(boxes), aug.maps(maps, seg_grid)), args.repeat),
         "warp_bev features", best_of(lambda: warp_bev(features, aug.bev_from_aug, grid), args.repeat)),
    ]
    print(f"batch {args.batch}, {args.objects} boxes/sample, det grid {h}x{w}, {args.threads} thread(s)")
    print(f"{'what':24s} {'ms':>9s}   {'reference':22s} {'ms':>9s} {'ratio':>7s}")
    results = []
    for name, t, ref_name, ref in rows:
        print(f"{name:24s} {t * 1e3:9.1f}   {ref_name:22s} {ref * 1e3:9.1f} {t / ref:7.2f}")
        results.append({"what": name, "ms": t * 1e3, "reference": ref_name, "reference_ms": ref * 1e3, "ratio": t / ref})
    result = {"batch": args.batch, "objects": args.objects, "threads": args.threads, "rows": results}
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
