"""nuScenes detection results files: ego3rt predictions in, the devkit's JSON format out.

A results file is::

    {"meta": {"use_camera": true, "use_lidar": false, ...},
     "results": {sample_token: [box, ...], ...}}

and each box holds, in the **global** frame: translation (x, y, z), size (w, l, h),
rotation (w, x, y, z), velocity (vx, vy) in m/s, detection_name, detection_score and
attribute_name (one of the devkit's 8 or ""). At most 500 boxes per sample: the writer
keeps the 500 best-scoring ones.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES
from ego3rt.interrupts import raise_if_interrupted
from ego3rt.geometry.boxes import BOX_DIM, VX, VY, nuscenes_from_boxes

MAX_BOXES_PER_SAMPLE = 500  # the devkit's detection_cvpr_2019 max_boxes_per_sample

# The attribute written when a prediction carries none (-1): the most common, devkit-valid one of
# each class (CenterPoint's defaults). Cones and barriers have no attribute at all.
DEFAULT_ATTRIBUTE = {
    "car": "vehicle.parked",
    "truck": "vehicle.parked",
    "bus": "vehicle.moving",
    "trailer": "vehicle.parked",
    "construction_vehicle": "vehicle.parked",
    "pedestrian": "pedestrian.moving",
    "motorcycle": "cycle.without_rider",
    "bicycle": "cycle.without_rider",
    "traffic_cone": "",
    "barrier": "",
}

DEFAULT_META = {"use_camera": True, "use_lidar": False, "use_radar": False, "use_map": False, "use_external": False}


def sample_results(
    sample_token: str,
    boxes: Tensor,
    scores: Tensor,
    labels: Tensor,
    attributes: Tensor | None,
    global_from_bev: Tensor,
    max_boxes: int = MAX_BOXES_PER_SAMPLE,
) -> list[dict[str, Any]]:
    """The devkit result boxes of one sample, best score first.

    boxes: (K, 9) ego3rt box vectors (x, y, z, l, w, h, yaw, vx, vy) in the BEV frame;
    scores: (K,); labels: (K,) into DETECTION_CLASSES; attributes: (K,) into ATTRIBUTES,
    -1 (or None for all) = use DEFAULT_ATTRIBUTE of the class; global_from_bev: (4, 4).
    Non-finite velocities are written as 0. Keeps at most ``max_boxes`` boxes.
    """
    k = boxes.shape[0]
    if boxes.dim() != 2 or boxes.shape[1] != BOX_DIM:
        raise ValueError(f"boxes: expected shape (K, {BOX_DIM}), got {tuple(boxes.shape)}")
    if scores.shape != (k,) or labels.shape != (k,):
        raise ValueError(f"scores, labels: expected shape ({k},), got {tuple(scores.shape)} and {tuple(labels.shape)}")
    if attributes is None:
        attributes = torch.full((k,), -1, dtype=torch.long)
    if attributes.shape != (k,):
        raise ValueError(f"attributes: expected shape ({k},), got {tuple(attributes.shape)}")
    if global_from_bev.shape != (4, 4):
        raise ValueError(f"global_from_bev: expected shape (4, 4), got {tuple(global_from_bev.shape)}")
    if k and (labels.min() < 0 or labels.max() >= len(DETECTION_CLASSES)):
        raise ValueError(f"labels: expected values in [0, {len(DETECTION_CLASSES)}), got {labels.min()}..{labels.max()}")
    if k and (attributes.min() < -1 or attributes.max() >= len(ATTRIBUTES)):
        raise ValueError(f"attributes: expected values in [-1, {len(ATTRIBUTES)}), got {attributes.min()}..{attributes.max()}")

    order = torch.argsort(scores.detach().cpu().double(), descending=True, stable=True)[:max_boxes]
    boxes = boxes.detach().cpu().double()[order].clone()
    boxes[:, VX:VY + 1] = torch.nan_to_num(boxes[:, VX:VY + 1], nan=0.0, posinf=0.0, neginf=0.0)
    fields = {k: v.tolist() for k, v in nuscenes_from_boxes(boxes, global_from_bev.detach().cpu().double()).items()}
    scores = scores.detach().cpu().double()[order].tolist()
    labels = labels.detach().cpu()[order].tolist()
    attributes = attributes.detach().cpu()[order].tolist()
    out = []
    for i, (score, label, attribute) in enumerate(zip(scores, labels, attributes)):
        name = DETECTION_CLASSES[label]
        out.append({
            "sample_token": sample_token,
            "translation": fields["translation"][i],
            "size": fields["size"][i],
            "rotation": fields["rotation"][i],
            "velocity": fields["velocity"][i],
            "detection_name": name,
            "detection_score": score,
            "attribute_name": DEFAULT_ATTRIBUTE[name] if attribute < 0 else ATTRIBUTES[attribute],
        })
    return out


class ResultsWriter:
    """Collects per-sample predictions and writes one results file.

    >>> writer = ResultsWriter()
    >>> writer.add(token, boxes, scores, labels, attributes, global_from_bev)  # once per sample
    >>> writer.write("results.json")
    """

    def __init__(self, meta: dict[str, Any] | None = None, max_boxes: int = MAX_BOXES_PER_SAMPLE) -> None:
        self.meta = {**DEFAULT_META, **(meta or {})}
        self.max_boxes = max_boxes
        self.results: dict[str, list[dict[str, Any]]] = {}

    def add(
        self,
        sample_token: str,
        boxes: Tensor,
        scores: Tensor,
        labels: Tensor,
        attributes: Tensor | None,
        global_from_bev: Tensor,
    ) -> None:
        """Add one sample (shapes as :func:`sample_results`); a sample added twice is an error."""
        if sample_token in self.results:
            raise ValueError(f"sample_token: {sample_token} was added twice")
        self.results[sample_token] = sample_results(
            sample_token, boxes, scores, labels, attributes, global_from_bev, self.max_boxes
        )

    def merge(self, results: dict[str, list[dict[str, Any]]]) -> None:
        """Merge results gathered from another process (distributed inference)."""
        twice = self.results.keys() & results.keys()
        if twice:
            raise ValueError(f"results: sample {sorted(twice)[0]} came from two processes")
        self.results.update(results)

    def as_dict(self) -> dict[str, Any]:
        return {"meta": dict(self.meta), "results": self.results}

    def write(self, path: str | Path) -> Path:
        """Write the results file atomically (temporary file + rename); returns the path."""
        return write_json(path, self.as_dict())


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_json(path: str | Path, data: Any, indent: int | None = None) -> Path:
    """Write JSON atomically: a crash mid-write leaves any previous file intact.

    The file gets the mode of any new file (0666 less the umask), not the temporary file's 0600.
    UserError naming the path and the cause when the folder cannot be written (the temporary
    file is removed).
    """
    from ego3rt.errors import UserError

    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, allow_nan=False, indent=indent)
        raise_if_interrupted()
        os.replace(tmp, path)
    except OSError as error:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise UserError(f"{path}: cannot write ({error.strerror or error})") from None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path


def finite_json(value: Any) -> Any:
    """NaN / inf -> None, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        return finite_json(value.item())
    return value
