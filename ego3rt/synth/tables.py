"""The 13 nuScenes tables with their official fields, and deterministic tokens.

Records are plain dicts in the devkit's field order; :class:`Tables` collects them and writes
``<dataroot>/<version>/<table>.json``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from ego3rt.classes import ATTRIBUTES, VISIBILITY_LEVELS
from ego3rt.geometry.rig_file import RigSpec

TABLE_NAMES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
               "scene", "sample", "sample_data", "sample_annotation", "map")

# All categories of nuScenes(-lidarseg) with their official indices.
CATEGORIES = (
    "noise", "animal", "human.pedestrian.adult", "human.pedestrian.child", "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility", "human.pedestrian.police_officer", "human.pedestrian.stroller",
    "human.pedestrian.wheelchair", "movable_object.barrier", "movable_object.debris", "movable_object.pushable_pullable",
    "movable_object.trafficcone", "static_object.bicycle_rack", "vehicle.bicycle", "vehicle.bus.bendy", "vehicle.bus.rigid",
    "vehicle.car", "vehicle.construction", "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.motorcycle",
    "vehicle.trailer", "vehicle.truck", "flat.driveable_surface", "flat.other", "flat.sidewalk", "flat.terrain",
    "static.manmade", "static.other", "static.vegetation", "vehicle.ego",
)


def visibility_token(fraction: float) -> str:
    """nuScenes visibility token of an object of which ``fraction`` is visible in the cameras."""
    return "1" if fraction < 0.4 else "2" if fraction < 0.6 else "3" if fraction < 0.8 else "4"


def yaw_quaternion(yaw: float) -> list[float]:
    """(w, x, y, z) of a rotation by yaw about +z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


class Tables:
    """Collects the 13 tables; ``token(*parts)`` is an md5 of the parts and a salt (the seed)."""

    def __init__(self, salt: str) -> None:
        self.salt = salt
        self.records: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLE_NAMES}

    def token(self, *parts: object) -> str:
        return hashlib.md5("/".join([self.salt, *map(str, parts)]).encode()).hexdigest()

    def add(self, table: str, **fields: Any) -> str:
        self.records[table].append(fields)
        return fields["token"]

    def add_vocabularies(self) -> None:
        for index, name in enumerate(CATEGORIES):
            self.add("category", token=self.token("category", name), name=name, description=f"nuScenes category {name}", index=index)
        for name in ATTRIBUTES:
            self.add("attribute", token=self.token("attribute", name), name=name, description=f"nuScenes attribute {name}")
        for token, level in VISIBILITY_LEVELS:
            self.add("visibility", token=token, level=level, description=f"visibility of whole object is between {level[1:].replace('-', ' and ')} %")

    def add_sensors(self, rig: RigSpec) -> dict[str, str]:
        """sensor + calibrated_sensor rows of the rig; returns channel -> calibrated_sensor token."""
        out = {}
        for cal, modality in [(c, "camera") for c in rig.cameras] + [(rig.lidar, "lidar")]:
            sensor = self.add("sensor", token=self.token("sensor", cal.channel), channel=cal.channel, modality=modality)
            out[cal.channel] = self.add(
                "calibrated_sensor", token=self.token("calibrated_sensor", cal.channel), sensor_token=sensor,
                translation=list(cal.translation), rotation=list(cal.rotation),
                camera_intrinsic=[list(row) for row in cal.intrinsic] if cal.intrinsic is not None else [])
        return out

    def category_token(self, name: str) -> str:
        return self.token("category", name)

    def attribute_token(self, name: str) -> str:
        return self.token("attribute", name)

    def link(self, table: str, records: list[dict[str, Any]]) -> None:
        """Fill prev/next of consecutive records (already in the table) of one chain."""
        for a, b in zip(records[:-1], records[1:]):
            a["next"], b["prev"] = b["token"], a["token"]

    def write(self, table_root: Path) -> None:
        table_root.mkdir(parents=True, exist_ok=True)
        for name, rows in self.records.items():
            (table_root / f"{name}.json").write_text(json.dumps(rows, indent=0))
