"""Per-sample metadata read once from the devkit: cameras, poses, filtered boxes (the index's rows).

Every pose is composed through the global frame with
:func:`ego3rt.geometry.nuscenes_poses.bev_from_sensor`; boxes are converted with
:func:`ego3rt.geometry.boxes.boxes_from_nuscenes` and filtered as the official evaluation
does: categories outside the 10 detection classes, boxes whose centre is outside the BEV
range, and boxes with zero lidar + radar points are left out.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from PIL import Image

from ego3rt.classes import ATTRIBUTE_INDEX, CLASS_INDEX, VISIBILITY_LEVELS
from ego3rt.errors import UserError
from ego3rt.geometry.boxes import boxes_from_nuscenes
from ego3rt.geometry.grid import BevGrid
from ego3rt.geometry.nuscenes_poses import bev_from_sensor, global_from_bev
from ego3rt.geometry.transforms import rigid_inverse

LIDAR = "LIDAR_TOP"


def _check_rotation(record: dict[str, Any], what: str) -> None:
    q = record.get("rotation")
    if not isinstance(q, (list, tuple)) or len(q) != 4 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in q):
        raise UserError(f"{what}: rotation must be a quaternion (w, x, y, z), got {q!r}")
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > 1e-3:
        raise UserError(f"{what}: rotation is not a rotation (expected a unit quaternion (w, x, y, z), its norm is {norm:.4f})")


def _intrinsic(calib: dict[str, Any], what: str) -> torch.Tensor:
    k = calib.get("camera_intrinsic")
    try:
        matrix = torch.tensor(k, dtype=torch.float64)
    except (TypeError, ValueError):
        matrix = None
    if matrix is None or matrix.shape != (3, 3) or not torch.isfinite(matrix).all() or matrix[0, 0] <= 0 or matrix[1, 1] <= 0 \
            or matrix[2].tolist() != [0.0, 0.0, 1.0]:
        raise UserError(f"{what}: camera_intrinsic must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k!r}")
    return matrix


_END_MARKERS = {"JPEG": b"\xff\xd9", "PNG": b"IEND\xaeB`\x82"}


def _has_end_marker(path: Path, kind: str, window: int = 1024) -> bool:
    """Whether a JPEG or PNG file holds its end marker: a cheap test for truncation.

    The indexing reads image headers, not their data; a file cut short keeps its header but
    loses the marker. Usually the file ends with it (give or take padding); a JPEG with a tail
    after it must still hold FF D9 after its last start-of-scan marker (FF DA): entropy-coded
    data never holds FF D9 (header tables may). Decoding every image is ``ego3rt index --decode``.
    """
    marker = _END_MARKERS[kind]
    with open(path, "rb") as handle:
        handle.seek(0, 2)
        size = handle.tell()
        handle.seek(max(0, size - window))
        if handle.read().rstrip(b"\0\r\n ").endswith(marker):
            return True
        if kind != "JPEG":
            return False
        handle.seek(0)
        data = handle.read()
    scan = data.rfind(b"\xff\xda")
    return scan >= 0 and data.find(marker, scan + 2) >= 0


def image_record(nusc, sample: dict[str, Any], channel: str, lidar_pose: dict[str, Any]) -> dict[str, Any]:
    """One camera of a sample: file, size, intrinsics (3, 3) and bev_from_cam (4, 4), float64; checked."""
    token = sample["data"].get(channel)
    if token is None:
        present = ", ".join(sorted(c for c in sample["data"] if c.startswith("CAM")))
        raise UserError(f"sample {sample['token']}: has no {channel} (its cameras: {present or 'none'}); configured in data.cameras")
    sd = nusc.get("sample_data", token)
    calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    _check_rotation(calib, f"calibrated_sensor {calib['token']} ({channel})")
    _check_rotation(pose, f"ego_pose {pose['token']} ({channel})")
    intrinsic = _intrinsic(calib, f"calibrated_sensor {calib['token']} ({channel})")
    path = Path(nusc.dataroot) / sd["filename"]
    if not path.is_file():
        raise UserError(f"{path}: missing image of sample_data {token} ({channel})")
    try:
        with Image.open(path) as image:  # reads the header only
            width, height = image.size
            kind = image.format
    except OSError as error:
        raise UserError(f"{path}: not a readable image ({error})") from None
    if kind in _END_MARKERS and not _has_end_marker(path, kind):
        raise UserError(f"{path}: truncated image (the {kind} data has no end marker)")
    if (height, width) != (sd["height"], sd["width"]):
        raise UserError(f"{path}: image is {width}x{height} but sample_data {token} says {sd['width']}x{sd['height']}")
    return {
        "channel": channel,
        "filename": sd["filename"],
        "hw": (int(sd["height"]), int(sd["width"])),
        "intrinsic": intrinsic,
        "bev_from_cam": bev_from_sensor(calib, pose, lidar_pose),
        "sample_data_token": token,
    }


def lidar_record(nusc, lidar_sd: dict[str, Any], lidar_pose: dict[str, Any]) -> dict[str, Any]:
    """The key frame's point cloud: file and bev_from_lidar (4, 4) float64, read only for depth supervision
    (:mod:`ego3rt.data.lidar`). A bad lidar calibration is kept as ``error`` (raised only when the points
    are needed): a camera-only run does not read it."""
    calib = nusc.get("calibrated_sensor", lidar_sd["calibrated_sensor_token"])
    try:
        _check_rotation(calib, f"calibrated_sensor {calib['token']} ({LIDAR})")
        pose = bev_from_sensor(calib, lidar_pose, lidar_pose)
        if not torch.isfinite(pose).all():
            raise ValueError(f"translation {calib.get('translation')!r} is not finite")
        return {"filename": lidar_sd["filename"], "bev_from_lidar": pose}
    except (UserError, KeyError, TypeError, ValueError) as error:
        message = str(error) if isinstance(error, UserError) else f"calibrated_sensor {calib.get('token')} ({LIDAR}): bad translation or rotation ({error})"
        return {"filename": lidar_sd["filename"], "bev_from_lidar": None, "error": message}


VISIBILITY_RANK = {level: int(token) for token, level in VISIBILITY_LEVELS}  # "v0-40" -> 1 ... "v80-100" -> 4


def _visibility_level(nusc, ann: dict[str, Any]) -> int:
    """1..4 for the annotation's visibility level (0-40 % ... 80-100 % visible), 0 when it has none."""
    token = ann.get("visibility_token")
    if not token:
        return 0
    try:
        return VISIBILITY_RANK.get(nusc.get("visibility", token)["level"], 0)
    except KeyError:
        return 0


def box_targets(nusc, sample: dict[str, Any], bev_from_global: torch.Tensor, grid: BevGrid) -> dict[str, Any]:
    """Filtered boxes (M, 9) float64 in the BEV frame, labels (M,), attributes (M,) (-1: none), visibility
    levels (M,) (1..4, 0: none), tokens."""
    from nuscenes.eval.detection.utils import category_to_detection_name

    rows, labels, attributes, visibility, tokens = [], [], [], [], []
    for ann_token in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_token)
        name = category_to_detection_name(ann["category_name"])
        if name is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
            continue
        _check_rotation(ann, f"sample_annotation {ann_token}")
        velocity = nusc.box_velocity(ann_token)[:2]  # global (vx, vy), NaN when the devkit cannot estimate it
        rows.append([*ann["translation"], *ann["size"], *ann["rotation"], *velocity])
        attribute = -1
        if ann["attribute_tokens"]:
            attribute = ATTRIBUTE_INDEX.get(nusc.get("attribute", ann["attribute_tokens"][0])["name"], -1)
        labels.append(CLASS_INDEX[name])
        attributes.append(attribute)
        visibility.append(_visibility_level(nusc, ann))
        tokens.append(ann_token)
    if rows:
        table = torch.tensor(rows, dtype=torch.float64)
        boxes = boxes_from_nuscenes(table[:, 0:3], table[:, 3:6], table[:, 6:10], table[:, 10:12], bev_from_global)
    else:
        boxes = torch.zeros(0, 9, dtype=torch.float64)
    keep = grid.contains(boxes[:, :2])
    return {
        "boxes": boxes[keep],
        "labels": torch.tensor(labels, dtype=torch.long).reshape(-1)[keep],
        "attributes": torch.tensor(attributes, dtype=torch.long).reshape(-1)[keep],
        "visibility": torch.tensor(visibility, dtype=torch.long).reshape(-1)[keep],
        "annotation_tokens": [t for t, k in zip(tokens, keep.tolist()) if k],
    }


def sample_record(nusc, sample_token: str, cameras: tuple[str, ...], grid: BevGrid, allow_missing: bool = False) -> dict[str, Any]:
    """Everything the dataset needs about one sample, without the map (see :mod:`ego3rt.data.index`).

    allow_missing: a camera of ``cameras`` that the sample lacks is left out instead of being an
    error; then ``slots`` holds the position in ``cameras`` of every entry of ``images`` and
    ``missing`` the channels left out (a sample needs at least one of the cameras).
    """
    sample = nusc.get("sample", sample_token)
    if LIDAR not in sample["data"]:
        raise UserError(f"sample {sample_token}: has no {LIDAR} (needed for the BEV frame)")
    lidar_sd = nusc.get("sample_data", sample["data"][LIDAR])
    lidar_pose = nusc.get("ego_pose", lidar_sd["ego_pose_token"])
    _check_rotation(lidar_pose, f"ego_pose {lidar_pose['token']} ({LIDAR})")
    pose = global_from_bev(lidar_pose)
    present = [i for i, channel in enumerate(cameras) if channel in sample["data"] or not allow_missing]
    if not present:
        have = ", ".join(sorted(c for c in sample["data"] if c.startswith("CAM")))
        raise UserError(f"sample {sample_token}: has none of the cameras of data.cameras ({', '.join(cameras)}); its cameras: {have or 'none'}")
    images = [image_record(nusc, sample, cameras[i], lidar_pose) for i in present]
    slots = {"slots": present, "missing": [c for i, c in enumerate(cameras) if i not in present]} if allow_missing else {}
    scene = nusc.get("scene", sample["scene_token"])
    log = nusc.get("log", scene["log_token"])
    return {
        "token": sample_token,
        "scene": scene["name"],
        "location": log["location"],
        "log_token": log["token"],
        "global_from_bev": pose,
        "images": images,
        "lidar": lidar_record(nusc, lidar_sd, lidar_pose),
        **slots,
        **box_targets(nusc, sample, rigid_inverse(pose), grid),
    }
