"""The links between nuScenes tables, checked once, so that a dangling token is one line naming the table.

The devkit follows these links with ``nusc.get(table, token)``, which raises a bare KeyError
(while building its reverse index, or later, deep in indexing or evaluation). ``first_problem``
walks every link of the 13 tables and describes the first dangling one::

    scene.json: scene 1a2b... has log_token 'nope', which is not in log.json
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

# (table, field, referenced table); a field holding a list references every item
REFERENCES = (
    ("sample", "scene_token", "scene"),
    ("scene", "log_token", "log"),
    ("scene", "first_sample_token", "sample"),
    ("scene", "last_sample_token", "sample"),
    ("sample_data", "sample_token", "sample"),
    ("sample_data", "ego_pose_token", "ego_pose"),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor"),
    ("calibrated_sensor", "sensor_token", "sensor"),
    ("sample_annotation", "sample_token", "sample"),
    ("sample_annotation", "instance_token", "instance"),
    ("sample_annotation", "attribute_tokens", "attribute"),
    ("sample_annotation", "visibility_token", "visibility"),
    ("instance", "category_token", "category"),
    ("map", "log_tokens", "log"),
)


def _shape_problem(tables: Mapping[str, Any]) -> str | None:
    for name, rows in tables.items():
        if not isinstance(rows, list) or not all(isinstance(row, dict) and isinstance(row.get("token"), str) for row in rows):
            return f"{name}.json: expected a list of records, each with a string 'token'"
    return None


def first_problem(tables: Mapping[str, Sequence[dict[str, Any]]]) -> str | None:
    """The first dangling link of ``tables`` (table name -> its records), or None when every link holds."""
    shape = _shape_problem(tables)
    if shape:
        return shape
    tokens = {name: {row["token"] for row in rows} for name, rows in tables.items()}
    for table, field, target in REFERENCES:
        if table not in tables or target not in tables:
            continue
        for row in tables[table]:
            if field not in row:
                if field == "visibility_token":  # optional in the devkit's schema
                    continue
                return f"{table}.json: {table} {row['token']} has no field '{field}'"
            values = row[field] if isinstance(row[field], list) else [row[field]]
            for value in values:
                if value == "" and field == "visibility_token":
                    continue
                if not isinstance(value, str) or value not in tokens[target]:
                    return f"{table}.json: {table} {row['token']} has {field} {value!r}, which is not in {target}.json"
    if "log" in tables and "map" in tables:
        mapped = {token for row in tables["map"] for token in row.get("log_tokens", [])}
        for row in tables["log"]:
            if row["token"] not in mapped:
                return f"map.json: no map lists log {row['token']} in its log_tokens"
    return None
