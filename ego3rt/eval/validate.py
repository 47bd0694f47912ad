"""Check a nuScenes results file before the devkit sees it, with one-line messages.

The devkit asserts deep inside its loaders (or raises a bare KeyError for a missing sample of
a custom split); we check everything it relies on first and name the sample and field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES
from ego3rt.errors import UserError
from ego3rt.eval.results import MAX_BOXES_PER_SAMPLE

_VECTOR_FIELDS = {"translation": 3, "size": 3, "rotation": 4, "velocity": 2}


def load_results(path: str | Path) -> dict[str, Any]:
    """Read a results file; UserError if it is missing or not JSON."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: results file not found")
    try:
        with open(path) as f:
            return json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise UserError(f"{path}: not a JSON file ({error})") from None


def validate_results(
    data: Any, sample_tokens: Iterable[str], source: str = "results", max_boxes: int = MAX_BOXES_PER_SAMPLE
) -> int:
    """Raise UserError unless ``data`` is a valid results dict for exactly ``sample_tokens``.

    Checks: top-level "meta" (dict) and "results" (dict); result keys equal the split's samples
    (none missing, none extra); each value a list of at most ``max_boxes`` boxes; each box has
    sample_token equal to its key, finite translation (3), size (3, > 0), rotation (4, non-zero
    norm) and velocity (2), a known detection_name, a finite float detection_score and an
    attribute_name among the devkit's or "". Returns the total number of boxes.
    """
    if not isinstance(data, dict):
        raise UserError(f"{source}: expected a JSON object with 'meta' and 'results'")
    for key in ("meta", "results"):
        if not isinstance(data.get(key), dict):
            raise UserError(f"{source}: field '{key}' missing or not an object")
    results = data["results"]
    expected = set(sample_tokens)
    missing = expected - results.keys()
    if missing:
        raise UserError(
            f"{source}: results miss {len(missing)} of the split's {len(expected)} samples (e.g. {sorted(missing)[0]})"
        )
    extra = results.keys() - expected
    if extra:
        raise UserError(f"{source}: results hold {len(extra)} samples not in the split (e.g. {sorted(extra)[0]})")
    total = 0
    for token, boxes in results.items():
        where = f"{source}: results[{token}]"
        if not isinstance(boxes, list):
            raise UserError(f"{where}: expected a list of boxes")
        if len(boxes) > max_boxes:
            raise UserError(f"{where}: {len(boxes)} boxes, at most {max_boxes} allowed")
        for i, box in enumerate(boxes):
            _check_box(box, token, f"{where}[{i}]")
        total += len(boxes)
    return total


def _check_box(box: Any, token: str, where: str) -> None:
    if not isinstance(box, dict):
        raise UserError(f"{where}: expected an object")
    if box.get("sample_token") != token:
        raise UserError(f"{where}.sample_token: expected {token}, got {box.get('sample_token')!r}")
    for name, length in _VECTOR_FIELDS.items():
        value = box.get(name)
        if not (isinstance(value, list) and len(value) == length and all(_is_finite_number(v) for v in value)):
            raise UserError(f"{where}.{name}: expected {length} finite numbers, got {value!r}")
    if min(box["size"]) <= 0:
        raise UserError(f"{where}.size: expected (w, l, h) > 0, got {box['size']}")
    if math.fsum(v * v for v in box["rotation"]) < 1e-12:
        raise UserError(f"{where}.rotation: expected a quaternion (w, x, y, z) of non-zero norm")
    if box.get("detection_name") not in DETECTION_CLASSES:
        raise UserError(f"{where}.detection_name: expected one of {', '.join(DETECTION_CLASSES)}, got {box.get('detection_name')!r}")
    score = box.get("detection_score")
    if not (isinstance(score, float) and math.isfinite(score)):
        raise UserError(f"{where}.detection_score: expected a finite float (e.g. 1.0, not 1), got {score!r}")
    if box.get("attribute_name") not in (*ATTRIBUTES, ""):
        raise UserError(f"{where}.attribute_name: expected one of {', '.join(ATTRIBUTES)} or \"\", got {box.get('attribute_name')!r}")


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
