"""Field values the devkit computes with (``ego3rt.data.fields``): every bad value named, every good one passed."""

from __future__ import annotations

import pytest

from ego3rt.data.fields import first_field_problem

GOOD = {
    "sample": [{"token": "s", "timestamp": 1533151603547590}],
    "sample_data": [{"token": "d", "timestamp": 1533151603512404}],
    "ego_pose": [{"token": "e", "timestamp": 1533151603512404, "translation": [600.1, 1647.5, 0.0]}],
    "calibrated_sensor": [{"token": "c", "translation": [1.7, 0.0, 1.5]}],
    "sample_annotation": [{"token": "a", "translation": [601.0, 1650.2, 1.1], "size": [1.9, 4.6, 1.6],
                           "num_lidar_pts": 12, "num_radar_pts": 0}],
}

BAD = [
    ("sample", "timestamp", "yesterday"), ("sample", "timestamp", 1.5e15), ("sample", "timestamp", True),
    ("sample_data", "timestamp", None), ("ego_pose", "timestamp", "1"),
    ("ego_pose", "translation", [1, 2]), ("ego_pose", "translation", [1, 2, float("inf")]),
    ("calibrated_sensor", "translation", "1 2 3"),
    ("sample_annotation", "translation", ["1", 2, 3]), ("sample_annotation", "translation", [1, 2, float("nan")]),
    ("sample_annotation", "size", [0, 1.8, 1.5]), ("sample_annotation", "size", [-4, 1.8, 1.5]),
    ("sample_annotation", "size", [float("nan"), 1.8, 1.5]), ("sample_annotation", "size", [1.8, 1.5]),
    ("sample_annotation", "size", [True, 1.8, 1.5]),
    ("sample_annotation", "num_lidar_pts", -5), ("sample_annotation", "num_lidar_pts", 2.5),
    ("sample_annotation", "num_radar_pts", "0"),
]


def _with(table: str, field: str, value) -> dict:
    tables = {name: [dict(row) for row in rows] for name, rows in GOOD.items()}
    tables[table].append({**tables[table][0], "token": "bad", field: value})
    return tables


def test_good_values_pass() -> None:
    assert first_field_problem(GOOD) is None
    assert first_field_problem({}) is None  # tables a root does not have are not this check's business


@pytest.mark.parametrize(("table", "field", "value"), BAD)
def test_a_bad_value_is_named_with_its_table_record_and_field(table: str, field: str, value) -> None:
    problem = first_field_problem(_with(table, field, value))
    assert problem is not None and problem.startswith(f"{table}.json: {table} bad has {field} {value!r} (expected ")


def test_an_absent_field_is_left_to_the_devkit() -> None:
    tables = {name: [dict(row) for row in rows] for name, rows in GOOD.items()}
    del tables["sample_annotation"][0]["size"]
    assert first_field_problem(tables) is None
