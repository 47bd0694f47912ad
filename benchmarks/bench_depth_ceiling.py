"""What the pixel grid allows: the devkit's AP of an oracle whose only error is distance read from whole pixels.

    .venv/bin/python benchmarks/bench_depth_ceiling.py [--data ROOT [--version V] | --world demo] [--split S]
        [--scales 0.5,1,2] [--cues row,row+width] [--seed 0] [--out runs/bench/depth_ceiling]

Without ``--data`` it generates the ``--world`` synthetic preset into ``OUT/world`` (reused when
there) and scores its validation split. ``--split`` defaults to that split, or for ``--data`` to
``val``, else ``synth_val``.

A camera gives the direction to an object exactly and its distance only through where the object
stands in the image. This benchmark asks how much detection that alone leaves possible at an input
size. Every box the devkit keeps on ``--split`` becomes a prediction equal to it (size, yaw,
velocity, attribute). The only change: its centre is moved along the horizontal line of sight from
the camera that sees it most centrally, by the distance error of reading a position to within one
pixel:

- ``row``: the row of the box's nearest bottom corner, its ground contact. It is known to within
  +-half a pixel row, so the error is uniform in +-delta_row / 2. delta_row is the distance along
  the line of sight that moves that corner by one row (numeric, so any pitch and rig is exact). It
  grows with the square of the distance.
- ``row+width``: the contact row and the box's apparent width (the column extent of its 8 corners),
  each with its own uniform half-pixel error, combined by inverse variance.
  The width cue is the optimistic one: it assumes the object's true size is known.
- ``exact``: no error, the reference, always scored (``--cues`` picks the others). Only boxes whose
  centre projects inside some image are predicted (in every row), so it misses the few that no image
  holds and reads just under 1.0.

Scale s multiplies the root's image size and intrinsics (1: its own images; the demo world's
352x198 at 2 is 704x396). Each scale's pixel derivatives grow by s and its delta by 1/s.

Scores are distinct, surest first (the smallest error spread; ``exact`` nearest first), so the
devkit ranks the oracle as a well-calibrated model would. The figure is a ceiling for a
detector that reads distance from these cues alone, not a bound on every detector. Size, shading,
context and several frames carry more; anti-aliasing in real images carries sub-pixel positions.

Writes ``depth_ceiling.json`` and ``depth_ceiling.md``. Each row has the devkit's mAP, NDS and mATE,
car AP overall and at each of its four thresholds, and the median delta_row of cars by distance
band at that scale. The ``exact`` row is the reference in the same run. No training, a few seconds
of devkit per row.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CUES = ("row", "row+width")
CAR_BANDS = ((0.0, 20.0), (20.0, 30.0), (30.0, 50.0))  # metres from the ego, as ego3rt.eval.ranges
STEP = 0.05  # metres along the line of sight of the numeric derivatives


def _project(points_cam: np.ndarray, intrinsic: np.ndarray) -> np.ndarray:
    """points_cam: (3, N) in the camera frame -> (2, N) pixels (u, v)."""
    uvw = intrinsic @ points_cam
    return uvw[:2] / uvw[2:3]


def _corners(center: np.ndarray, size: tuple[float, float, float], rotation: Any) -> np.ndarray:
    """The devkit's 8 box corners (3, 8) in the box's own frame, from nuscenes.utils.data_classes.Box."""
    from nuscenes.utils.data_classes import Box

    return Box(list(center), list(size), rotation).corners()


class CameraView:
    """One camera of one sample in global coordinates, from a one-camera rig of
    :class:`ego3rt.eval.overlap.SampleCameras` (the devkit's calibration and ego poses)."""

    def __init__(self, rig: Any, bev_from_global: Any) -> None:
        self.cam_from_global = (rig.cam_from_ego[0, 0] @ bev_from_global).numpy()
        self.origin = np.linalg.inv(self.cam_from_global)[:3, 3]  # the camera centre in global coordinates
        self.intrinsic = rig.intrinsics[0, 0].numpy()
        self.height, self.width = rig.image_size

    def to_cam(self, points_global: np.ndarray) -> np.ndarray:
        """(3, N) global -> (3, N) camera frame."""
        return self.cam_from_global[:3, :3] @ points_global + self.cam_from_global[:3, 3:4]

    def sight(self, center: np.ndarray) -> np.ndarray:
        """Unit vector (3,) from the camera to ``center``, horizontal (z = 0) in global axes."""
        ray = np.array([center[0] - self.origin[0], center[1] - self.origin[1], 0.0])
        return ray / max(np.linalg.norm(ray), 1e-9)


def pixel_deltas(view: CameraView, center: np.ndarray, size: tuple[float, float, float], rotation: Any,
                 ) -> tuple[float, float]:
    """(delta_row, delta_width): metres along the horizontal line of sight from ``view``'s camera
    that move the box's nearest bottom corner by one image row, and its apparent width (column extent
    of the 8 corners) by one pixel, at the view's own image size. Central differences of +-STEP."""
    corners = _corners(center, size, rotation)  # (3, 8) global
    bottom = np.argsort(corners[2])[:4]
    near = bottom[np.argmin(view.to_cam(corners[:, bottom])[2])]
    sight = view.sight(center)[:, None]
    rows, widths = [], []
    for step in (-STEP, STEP):
        uv = _project(view.to_cam(corners + step * sight), view.intrinsic)
        rows.append(uv[1, near])
        widths.append(uv[0].max() - uv[0].min())
    per_metre_row = abs(rows[1] - rows[0]) / (2 * STEP)
    per_metre_width = abs(widths[1] - widths[0]) / (2 * STEP)
    return 1.0 / max(per_metre_row, 1e-9), 1.0 / max(per_metre_width, 1e-9)


def best_view(views: list[CameraView], center: np.ndarray) -> CameraView | None:
    """The camera whose image holds ``center``'s projection nearest its principal column; None if no image holds it."""
    best, best_off = None, math.inf
    for view in views:
        p = view.to_cam(center[:, None])
        if p[2, 0] <= 0.1:
            continue
        u, v = _project(p, view.intrinsic)[:, 0]
        if not (0 <= u < view.width and 0 <= v < view.height):
            continue
        off = abs(u - view.intrinsic[0, 2]) / view.intrinsic[0, 0]
        if off < best_off:
            best, best_off = view, off
    return best


def sample_views(cameras: Any, sample_token: str) -> list[CameraView]:
    """The sample's cameras (``SampleCameras`` order: the sample's camera sample_data) as CameraViews."""
    bev_from_global, rigs = cameras(sample_token)
    return [CameraView(rig, bev_from_global) for rig in rigs]


def _seen_boxes(nusc: Any, gt: Any) -> list[dict[str, Any]]:
    """Every kept ground-truth box whose centre some camera image holds, with its pixel deltas at scale 1."""
    from pyquaternion import Quaternion

    from ego3rt.eval.overlap import SampleCameras

    cameras = SampleCameras(nusc)
    seen = []
    for token in gt.sample_tokens:
        views = sample_views(cameras, token)
        for box in gt[token]:
            center = np.array(box.translation, dtype=np.float64)
            view = best_view(views, center)
            if view is None:
                continue
            rotation = Quaternion(box.rotation)
            delta_row, delta_width = pixel_deltas(view, center, tuple(box.size), rotation)
            seen.append({"token": token, "box": box, "sight": view.sight(center), "delta_row": delta_row,
                         "delta_width": delta_width})
    return seen


def _error(item: dict[str, Any], scale: float, cue: str, rng: np.random.Generator) -> tuple[float, float]:
    """(error along the line of sight in metres, its standard deviation) of one box at ``scale``."""
    if cue == "exact":
        return 0.0, 0.0
    delta_row = item["delta_row"] / scale
    error_row = rng.uniform(-delta_row / 2, delta_row / 2)
    if cue == "row":
        return error_row, delta_row / math.sqrt(12)
    delta_width = item["delta_width"] / scale
    error_width = rng.uniform(-delta_width / 2, delta_width / 2)
    w_row, w_width = delta_row ** -2, delta_width ** -2
    return (w_row * error_row + w_width * error_width) / (w_row + w_width), math.sqrt(1 / (w_row + w_width)) / math.sqrt(12)


def oracle_results(seen: list[dict[str, Any]], tokens: list[str], scale: float, cue: str, seed: int) -> dict[str, Any]:
    """A nuScenes results file (as a dict) of the oracle at ``scale`` with ``cue``; distinct scores, surest first."""
    rng = np.random.default_rng(seed)
    boxes, spreads = [], []
    for item in seen:
        box = item["box"]
        error, spread = _error(item, scale, cue, rng)
        translation = (np.array(box.translation) + error * item["sight"]).tolist()
        boxes.append((item["token"], {
            "sample_token": item["token"], "translation": translation, "size": list(box.size),
            "rotation": list(box.rotation), "velocity": [0.0 if math.isnan(v) else float(v) for v in box.velocity],
            "detection_name": box.detection_name, "detection_score": 0.0, "attribute_name": box.attribute_name}))
        spreads.append(box.ego_dist if cue == "exact" else spread)
    order = np.argsort(np.array(spreads), kind="stable")
    for rank, i in enumerate(order):
        boxes[i][1]["detection_score"] = 1.0 - (rank + 1) / (len(order) + 1)
    results: dict[str, list[dict[str, Any]]] = {t: [] for t in tokens}
    for token, box in boxes:
        results[token].append(box)
    from ego3rt.eval.results import DEFAULT_META

    return {"meta": dict(DEFAULT_META), "results": results}


def _car_deltas(seen: list[dict[str, Any]], scale: float) -> dict[str, float | None]:
    out = {}
    for low, high in CAR_BANDS:
        deltas = [s["delta_row"] / scale for s in seen if s["box"].detection_name == "car" and low <= s["box"].ego_dist < high]
        out[f"{low:g}-{high:g}m"] = float(np.median(deltas)) if deltas else None
    return out


def _parse_scales(text: str) -> list[float]:
    from ego3rt.errors import UserError

    try:
        scales = [float(v) for v in text.split(",")]
    except ValueError:
        scales = []
    if not scales or not all(math.isfinite(s) and s > 0 for s in scales):
        raise UserError(f"--scales: expected positive numbers separated by commas, like 0.5,1,2, got {text!r}")
    return scales


def _parse_cues(text: str) -> list[str]:
    from ego3rt.errors import UserError

    cues = [c.strip() for c in text.split(",")]
    unknown = [c for c in cues if c not in CUES]
    if unknown or not cues:
        raise UserError(f"--cues: expected some of {', '.join(CUES)} separated by commas, got {text!r}")
    return cues


def _write(out: Path, table: dict[str, Any]) -> None:
    from ego3rt.eval.results import finite_json, write_json

    bands = [f"{low:g}-{high:g}m" for low, high in CAR_BANDS]
    header = ["scale", "image", "cue", "mAP", "NDS", "mATE", "car AP", "car AP@0.5/1/2/4 m",
              *[f"car m/row {b}" for b in bands]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in table["rows"]:
        at = " / ".join(f"{row['car_ap_at'][k]:.3f}" for k in ("0.5", "1.0", "2.0", "4.0"))
        deltas = ["" if row["cue"] == "exact" or row["car_m_per_row"][b] is None else f"{row['car_m_per_row'][b]:.2f}"
                  for b in bands]
        lines.append(f"| {row['scale']:g} | {row['image'][0]}x{row['image'][1]} | {row['cue']} | {row['mAP']:.3f} | "
                     f"{row['NDS']:.3f} | {row['mATE']:.3f} | {row['car_ap']:.3f} | {at} | " + " | ".join(deltas) + " |")
    text = "\n".join(lines)
    print(text)
    (out / "depth_ceiling.md").write_text(text + "\n")
    write_json(out / "depth_ceiling.json", finite_json(table), indent=1)
    print(f"wrote {out / 'depth_ceiling.json'}, {out / 'depth_ceiling.md'}")


def main(argv: list[str] | None = None) -> int:
    import contextlib
    import io
    import json

    from ego3rt.errors import UserError
    from ego3rt.eval.detection import _filtered_gt, evaluate_detection
    from ego3rt.eval.devkit import available_splits, guess_version, open_nuscenes, split_sample_tokens
    from ego3rt.eval.results import write_json
    from ego3rt.outputs import check_output_dir

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="nuScenes-format data root (default: generate --world)")
    parser.add_argument("--version", default=None, help="table folder under --data (default: the only one)")
    parser.add_argument("--world", default="demo", help="synthetic-world preset generated when --data is not given")
    parser.add_argument("--split", default=None, help="split to score (default: val or synth_val)")
    parser.add_argument("--scales", default="0.5,1,2", help="image-size factors (1: the root's own images)")
    parser.add_argument("--cues", default="row,row+width", help=f"distance cues: some of {', '.join(CUES)}")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pixel errors")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/depth_ceiling"))
    args = parser.parse_args(argv)
    try:
        from nuscenes.eval.common.config import config_factory

        scales, cues = _parse_scales(args.scales), _parse_cues(args.cues)
        split = args.split
        check_output_dir(args.out, "--out")  # creates nothing; before the work that fills it
        if args.data is None:
            from ego3rt.demo import prepare_world
            from ego3rt.synth.config import load_synth_config

            if args.version is not None:
                raise UserError("--version: only with --data (a generated world has its preset's version)")
            synth = load_synth_config(args.world)
            args.out.mkdir(parents=True, exist_ok=True)
            world = prepare_world(args.out, synth, args.world, fresh=False)
            args.data, version, split = Path(world.dataroot), synth.version, split or synth.val_split
        else:
            version = args.version or guess_version(args.data)
        nusc = open_nuscenes(args.data, version)
        if split is None:
            found = available_splits(nusc)
            split = next((s for s in ("val", "synth_val") if s in found), None)
            if split is None:
                raise UserError(f"--split: {args.data} has neither val nor synth_val; pass one of {', '.join(found)}")
        tokens = split_sample_tokens(nusc, split)
        with contextlib.redirect_stderr(io.StringIO()):  # the devkit's progress bars
            gt = _filtered_gt(nusc, split, tokens, config_factory("detection_cvpr_2019"))
        seen = _seen_boxes(nusc, gt)
        first_camera = nusc.get("sample_data", nusc.get("sample", tokens[0])["data"]["CAM_FRONT"])
        size = (first_camera["width"], first_camera["height"])
        print(f"[bench_depth_ceiling] {split}: {len(gt.all)} boxes kept by the devkit, {len(seen)} with their "
              f"centre in an image; images {size[0]}x{size[1]}", flush=True)
        args.out.mkdir(parents=True, exist_ok=True)
        rows = []
        for scale, cue in [(1.0, "exact")] + [(s, c) for s in scales for c in cues]:
            name = f"{cue}-x{scale:g}"
            results_path = write_json(args.out / "results" / f"{name}.json", oracle_results(seen, tokens, scale, cue, args.seed))
            metrics = evaluate_detection(args.data, version, split, results_path, args.out / "eval" / name, nusc=nusc,
                                         breakdown=False)
            label_aps = json.loads((args.out / "eval" / name / "metrics_summary.json").read_text())["label_aps"]["car"]
            rows.append({"scale": scale, "image": [round(size[0] * scale), round(size[1] * scale)], "cue": cue,
                         "mAP": metrics["mAP"], "NDS": metrics["NDS"], "mATE": metrics["mATE"],
                         "car_ap": metrics["per_class"]["car"]["AP"], "car_ap_at": label_aps,
                         "per_class_ap": {k: v["AP"] for k, v in metrics["per_class"].items()},
                         "car_m_per_row": _car_deltas(seen, scale)})
            print(f"  {name}: mAP {metrics['mAP']:.3f}, car AP {metrics['per_class']['car']['AP']:.3f}", flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    _write(args.out, {"data": str(args.data), "version": version, "split": split, "seed": args.seed,
                      "num_kept": len(gt.all), "num_seen": len(seen), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
