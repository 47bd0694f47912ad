"""Sensor rigs as JSON files (the format of ``assets/nuscenes_rig_n008.json``), validated on load.

A rig file holds, for each camera, the nuScenes ``calibrated_sensor`` fields (translation,
rotation (w, x, y, z) as ego_from_cam, camera_intrinsic for ``image_size_wh``) and a
timestamp offset to the LIDAR_TOP sweep; and the LIDAR_TOP calibration.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import torch

from ego3rt.errors import UserError
from ego3rt.geometry.transforms import make_transform


@dataclass(frozen=True)
class SensorCalibration:
    """One sensor: ego_from_sensor as translation + unit quaternion; intrinsics for cameras."""

    channel: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]
    intrinsic: tuple[tuple[float, float, float], ...] | None = None
    timestamp_offset_us: int = 0

    def ego_from_sensor(self) -> torch.Tensor:
        """(4, 4) float64"""
        return make_transform(torch.tensor(self.rotation, dtype=torch.float64), torch.tensor(self.translation, dtype=torch.float64))

    def scaled(self, sx: float, sy: float) -> "SensorCalibration":
        """The camera with intrinsics for an image resized by (sx, sy)."""
        k = [list(row) for row in self.intrinsic]
        k[0] = [k[0][0] * sx, k[0][1] * sx, k[0][2] * sx]
        k[1] = [k[1][0] * sy, k[1][1] * sy, k[1][2] * sy]
        return SensorCalibration(self.channel, self.translation, self.rotation, tuple(tuple(r) for r in k), self.timestamp_offset_us)


@dataclass(frozen=True)
class RigSpec:
    image_size_wh: tuple[int, int]
    cameras: tuple[SensorCalibration, ...]
    lidar: SensorCalibration

    def resized(self, width: int, height: int) -> "RigSpec":
        """The rig with every camera's intrinsics scaled to images of width x height."""
        sx, sy = width / self.image_size_wh[0], height / self.image_size_wh[1]
        return RigSpec((width, height), tuple(c.scaled(sx, sy) for c in self.cameras), self.lidar)


DEFAULT_RIG = "nuscenes_rig_n008.json"


def _vector(value: object, length: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise UserError(f"{where}: expected a list of {length} numbers, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected a list of {length} numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise UserError(f"{where}: contains NaN or inf")
    return out


def _rotation(value: object, where: str) -> tuple[float, float, float, float]:
    q = _vector(value, 4, where)
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > 1e-3:
        raise UserError(f"{where}: expected a unit quaternion (w, x, y, z), its norm is {norm:.4f}")
    return tuple(v / norm for v in q)  # type: ignore[return-value]


def _intrinsic(value: object, where: str) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise UserError(f"{where}: expected a 3x3 matrix, got {value!r}")
    k = tuple(_vector(row, 3, f"{where}[{i}]") for i, row in enumerate(value))
    if k[0][0] <= 0 or k[1][1] <= 0 or k[2] != (0.0, 0.0, 1.0) or k[1][0] != 0:
        raise UserError(f"{where}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return k  # type: ignore[return-value]


def load_rig(path: str | Path | None = None) -> RigSpec:
    """Load and validate a rig file; ``None`` loads the bundled nuScenes n008 rig.

    Raises UserError naming the file and field on anything malformed.
    """
    if path is None:
        text = resources.files("ego3rt.assets").joinpath(DEFAULT_RIG).read_text()
        name = f"<bundled {DEFAULT_RIG}>"
    else:
        name = str(path)
        try:
            text = Path(path).read_text()
        except OSError as error:
            raise UserError(f"{name}: cannot read rig file ({error.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise UserError(f"{name}: not valid JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(data, dict):
        raise UserError(f"{name}: expected a JSON object with image_size_wh, cameras and LIDAR_TOP")
    for key in ("image_size_wh", "cameras", "LIDAR_TOP"):
        if key not in data:
            raise UserError(f"{name}: missing field '{key}'")
    size = _vector(data["image_size_wh"], 2, f"{name}: image_size_wh")
    if min(size) <= 0 or any(v != int(v) for v in size):
        raise UserError(f"{name}: image_size_wh must be two positive integers, got {data['image_size_wh']}")
    cameras_raw = data["cameras"]
    if not isinstance(cameras_raw, dict) or not cameras_raw:
        raise UserError(f"{name}: cameras must be a non-empty object of channel -> calibration")
    cameras = []
    for channel, cam in cameras_raw.items():
        where = f"{name}: cameras.{channel}"
        if not isinstance(cam, dict):
            raise UserError(f"{where}: expected an object")
        for key in ("translation", "rotation", "camera_intrinsic"):
            if key not in cam:
                raise UserError(f"{where}: missing field '{key}'")
        cameras.append(
            SensorCalibration(
                channel=channel,
                translation=_vector(cam["translation"], 3, f"{where}.translation"),  # type: ignore[arg-type]
                rotation=_rotation(cam["rotation"], f"{where}.rotation"),
                intrinsic=_intrinsic(cam["camera_intrinsic"], f"{where}.camera_intrinsic"),
                timestamp_offset_us=int(cam.get("timestamp_offset_us", 0)),
            )
        )
    lidar_raw = data["LIDAR_TOP"]
    if not isinstance(lidar_raw, dict) or "translation" not in lidar_raw or "rotation" not in lidar_raw:
        raise UserError(f"{name}: LIDAR_TOP needs translation and rotation")
    lidar = SensorCalibration(
        "LIDAR_TOP",
        _vector(lidar_raw["translation"], 3, f"{name}: LIDAR_TOP.translation"),  # type: ignore[arg-type]
        _rotation(lidar_raw["rotation"], f"{name}: LIDAR_TOP.rotation"),
    )
    return RigSpec((int(size[0]), int(size[1])), tuple(cameras), lidar)
