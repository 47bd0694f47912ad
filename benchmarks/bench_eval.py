"""Evaluation time: results writing, validation + DetectionEval, the overlap and distance breakdowns, map IoU.

Reference in the same run: the devkit's DetectionEval on its own (load + filter + evaluate), so
the table shows what our checks and the breakdowns add, as ratios. Map IoU: the meter with the
threshold sweep (one histogram pass) vs a plain single-threshold count.

    .venv/bin/python benchmarks/bench_eval.py                      # generates the tiny synthetic world
    .venv/bin/python benchmarks/bench_eval.py --data DIR --version V --split S --out runs/bench/eval.json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _noisy_ground_truth(nusc, tokens: list[str], path: Path, copies: int) -> tuple[Path, int]:
    """GT boxes jittered (and repeated ``copies`` times with lower scores) through ResultsWriter."""
    from nuscenes.eval.detection.utils import category_to_detection_name

    from ego3rt.classes import CLASS_INDEX
    from ego3rt.eval.results import ResultsWriter
    from ego3rt.geometry.boxes import boxes_from_nuscenes
    from ego3rt.geometry.nuscenes_poses import global_from_bev
    from ego3rt.geometry.transforms import rigid_inverse

    g = torch.Generator().manual_seed(0)
    writer = ResultsWriter()
    for token in tokens:
        sample = nusc.get("sample", token)
        g_from_b = global_from_bev(nusc.get("ego_pose", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["ego_pose_token"]))
        anns = [nusc.get("sample_annotation", a) for a in sample["anns"]]
        anns = [a for a in anns if category_to_detection_name(a["category_name"])]
        t = lambda k: torch.tensor([a[k] for a in anns], dtype=torch.float64).reshape(len(anns), -1)  # noqa: E731
        boxes = boxes_from_nuscenes(t("translation"), t("size"), t("rotation"), torch.zeros(len(anns), 2, dtype=torch.float64), rigid_inverse(g_from_b))
        labels = torch.tensor([CLASS_INDEX[category_to_detection_name(a["category_name"])] for a in anns], dtype=torch.long)
        boxes = boxes.repeat(copies, 1)
        boxes[:, :2] += torch.randn(boxes.shape[0], 2, generator=g, dtype=torch.float64)
        scores = torch.rand(boxes.shape[0], generator=g, dtype=torch.float64)
        writer.add(token, boxes, scores, labels.repeat(copies), None, g_from_b)
    writer.write(path)
    return path, sum(len(v) for v in writer.results.values())


def main() -> int:
    from ego3rt.eval.results import finite_json, write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="data root (default: generate the tiny synthetic world)")
    parser.add_argument("--version", default=None)
    parser.add_argument("--split", default=None)
    parser.add_argument("--copies", type=int, default=5, help="predictions per GT box")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", default="runs/bench/eval.json")
    args = parser.parse_args()
    torch.set_num_threads(2)

    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval

    from ego3rt.eval.detection import evaluate_detection
    from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
    from ego3rt.eval.segmentation import SegmentationMeter

    tmp = Path(tempfile.mkdtemp(prefix="bench_eval_"))
    if args.data is None:
        from ego3rt.synth import generate
        from ego3rt.synth.config import load_synth_config

        synth = load_synth_config("tiny")
        world = generate(tmp / "world", synth)
        args.data, args.version, args.split = str(world.dataroot), world.version, args.split or synth.val_split
    if args.version is None or args.split is None:
        parser.error("--version and --split are required with --data")
    nusc = open_nuscenes(args.data, args.version)
    tokens = split_sample_tokens(nusc, args.split)
    rows: list[tuple[str, float, float]] = []  # name, seconds, ratio to its reference

    write_s = _time(lambda: _noisy_ground_truth(nusc, tokens, tmp / "results.json", args.copies), args.repeat)
    results, num_boxes = _noisy_ground_truth(nusc, tokens, tmp / "results.json", args.copies)
    cfg = config_factory("detection_cvpr_2019")

    def devkit_only() -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            DetectionEval(nusc, cfg, str(results), args.split, str(tmp / "devkit"), verbose=False).evaluate()

    devkit_s = _time(devkit_only, args.repeat)
    ours_s = _time(lambda: evaluate_detection(args.data, args.version, args.split, results, tmp / "ours", nusc=nusc, breakdown=False), args.repeat)
    full_s = _time(lambda: evaluate_detection(args.data, args.version, args.split, results, tmp / "full", nusc=nusc), args.repeat)
    rows += [
        ("devkit DetectionEval alone (reference)", devkit_s, 1.0),
        ("results writer (ours, from BEV boxes)", write_s, write_s / devkit_s),
        ("evaluate_detection, no breakdown", ours_s, ours_s / devkit_s),
        ("evaluate_detection + overlap and distance breakdowns", full_s, full_s / devkit_s),
    ]

    probs = torch.rand(1, 5, 480, 480, generator=torch.Generator().manual_seed(0))
    target = probs > 0.6
    sweep = SegmentationMeter()

    def plain_single() -> None:  # one threshold, the obvious way
        pred = probs > 0.5
        (pred & target).sum(dim=(0, 2, 3)), (pred | target).sum(dim=(0, 2, 3))

    single_s = _time(plain_single, args.repeat)
    sweep_s = _time(lambda: sweep.update(probs, target), args.repeat)
    rows += [
        ("map IoU, 1 sample 5x480x480, plain 0.5 threshold (reference)", single_s, 1.0),
        (f"map IoU, SegmentationMeter at {len(sweep.thresholds)} thresholds", sweep_s, sweep_s / single_s),
    ]

    print(f"{len(tokens)} samples, {num_boxes} predicted boxes, {torch.get_num_threads()} threads")
    print(f"{'what':<64}{'seconds':>10}{'ratio':>8}")
    for name, seconds, ratio in rows:
        print(f"{name:<64}{seconds:>10.3f}{ratio:>8.2f}")
    result = {"data": args.data, "version": args.version, "split": args.split, "samples": len(tokens), "pred_boxes": num_boxes,
              "threads": torch.get_num_threads(), "rows": [{"name": n, "seconds": s, "ratio": r} for n, s, r in rows]}
    print(f"wrote {write_json(args.out, finite_json(result), indent=2)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
