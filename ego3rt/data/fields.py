"""The values of the nuScenes fields that ego3rt and the devkit compute with, checked once per table load.

The devkit reads them without a check: a box size of 0 or NaN, a negative lidar-point count or a
translation of strings gives silently wrong targets and metrics, or a TypeError deep in
``box_velocity``. ``first_field_problem`` names the first bad value::

    sample_annotation.json: sample_annotation 1a2b... has size [0, 1.8, 1.5] (expected 3 finite numbers > 0, w l h in metres)

Quaternions are checked where they are used (their norm, ``ego3rt.data.records``), intrinsics too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any


def _numbers(value: Any, count: int, positive: bool = False) -> bool:
    return (isinstance(value, (list, tuple)) and len(value) == count
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (v > 0 or not positive)
                    for v in value))


def _xyz(value: Any) -> bool:
    return _numbers(value, 3)


def _size(value: Any) -> bool:
    return _numbers(value, 3, positive=True)


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _count(value: Any) -> bool:
    return _integer(value) and value >= 0


XYZ = (_xyz, "3 finite numbers, x y z in metres")
TIMESTAMP = (_integer, "an integer, microseconds")
COUNT = (_count, "an integer >= 0")
# table -> (field, test, what was expected); a field that is absent is the devkit's concern (a KeyError it names)
FIELDS: dict[str, tuple[tuple[str, Callable[[Any], bool], str], ...]] = {
    "sample": (("timestamp", *TIMESTAMP),),
    "sample_data": (("timestamp", *TIMESTAMP),),
    "ego_pose": (("timestamp", *TIMESTAMP), ("translation", *XYZ)),
    "calibrated_sensor": (("translation", *XYZ),),
    "sample_annotation": (("translation", *XYZ), ("size", _size, "3 finite numbers > 0, w l h in metres"),
                          ("num_lidar_pts", *COUNT), ("num_radar_pts", *COUNT)),
}


def first_field_problem(tables: Mapping[str, Sequence[dict[str, Any]]]) -> str | None:
    """The first record of ``tables`` (table name -> records) whose value of a checked field is bad, or None."""
    for table, checks in FIELDS.items():
        for row in tables.get(table, ()):
            for field, test, expected in checks:
                if field in row and not test(row[field]):
                    return f"{table}.json: {table} {row.get('token')} has {field} {row[field]!r} (expected {expected})"
    return None
