"""A user's images and calibration -> the network input of a checkpoint, as its data section prepares images.

Every accepted form of camera calibration becomes a list of :class:`CameraInput` (one camera: its
name, its image as given, its intrinsics for that image and ego_from_cam); :func:`network_input`
then resizes, crops and pads each image exactly as the dataset does (``data.resize_hw`` /
``resize_scale``, ``crop_hw``, ``pad_divisor``, ``normalization``: :mod:`ego3rt.data.images`),
folds that into the intrinsics, and puts every camera into its training slot by name (slots
without a camera are padding: zero image, ``valid`` False).

Accepted calibration (``rig``):

* a rig JSON path or :class:`~ego3rt.geometry.rig_file.RigSpec` (the format ``ego3rt synth --rig``
  reads): its cameras by channel name; intrinsics are for ``image_size_wh`` and are scaled to the
  images' size (as ``ego3rt synth`` does), which must have the same aspect ratio;
* a :class:`~ego3rt.geometry.camera_rig.CameraRig` with B = 1: intrinsics for the images as given
  (all of its ``image_size``), ego_from_cam; names from ``names`` or the training order;
* a mapping name -> {"intrinsics": 3x3, "ego_from_camera": 4x4} (numbers, arrays or tensors).

Images: a list in the order of the rig's cameras, or a mapping name -> image; each an (H, W, 3)
uint8 RGB array or tensor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ego3rt.data.images import normalize_into, plan_geometry
from ego3rt.errors import UserError
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.rig_file import RigSpec, load_rig
from ego3rt.geometry.transforms import check_rigid

ASPECT_TOLERANCE = 0.02  # relative: an image "fits" a rig file's image_size_wh up to this aspect-ratio difference


@dataclass(frozen=True)
class CameraInput:
    """One camera: image (H, W, 3) uint8 RGB; intrinsics (3, 3) float64 for that image; ego_from_cam (4, 4) float64."""

    name: str
    image: np.ndarray
    intrinsics: Tensor
    ego_from_cam: Tensor


def as_image(image: Any, where: str) -> np.ndarray:
    """An (H, W, 3) uint8 array or tensor -> a contiguous numpy array; UserError naming ``where`` otherwise."""
    if isinstance(image, Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) == 0:
        kind = f"{image.dtype} array of shape {tuple(image.shape)}" if isinstance(image, np.ndarray) else type(image).__name__
        raise UserError(f"{where}: expected an H x W x 3 uint8 RGB image, got a {kind}")
    return np.ascontiguousarray(image)


def _matrix(value: Any, shape: tuple[int, int], where: str) -> Tensor:
    try:
        matrix = torch.as_tensor(np.asarray(value, dtype=np.float64))
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected a {shape[0]}x{shape[1]} matrix of numbers, got {type(value).__name__}") from None
    if tuple(matrix.shape) != shape:
        raise UserError(f"{where}: expected a {shape[0]}x{shape[1]} matrix, got shape {tuple(matrix.shape)}")
    if not torch.isfinite(matrix).all():
        raise UserError(f"{where}: contains NaN or inf")
    return matrix


def check_intrinsics(k: Tensor, where: str) -> Tensor:
    if k[0, 0] <= 0 or k[1, 1] <= 0 or k[2].tolist() != [0.0, 0.0, 1.0] or k[1, 0] != 0:
        raise UserError(f"{where}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k.tolist()}")
    return k


def _images_by_name(images: Sequence[Any] | Mapping[str, Any], names: list[str], what: str) -> dict[str, Any]:
    """Pair images with camera names: a mapping (a subset of ``names``) or a list of exactly len(names)."""
    if isinstance(images, Mapping):
        unknown = [n for n in images if n not in names]
        if unknown:
            raise UserError(f"images: camera {unknown[0]!r} is not in {what} (its cameras: {', '.join(names)})")
        return dict(images)
    if isinstance(images, (str, bytes)) or not isinstance(images, Sequence):
        raise UserError(f"images: expected a list of images or a mapping camera name -> image, got {type(images).__name__}")
    if len(images) != len(names):
        raise UserError(f"images: {len(images)} images for the {len(names)} cameras of {what} ({', '.join(names)}); "
                        f"pass a mapping camera name -> image for a subset")
    return dict(zip(names, images))


def _from_rig_spec(images: Any, spec: RigSpec, what: str) -> list[CameraInput]:
    names = [c.channel for c in spec.cameras]
    by_name = _images_by_name(images, names, what)
    width, height = spec.image_size_wh
    out = []
    for cam in spec.cameras:
        if cam.channel not in by_name:
            continue
        image = as_image(by_name[cam.channel], f"images[{cam.channel!r}]")
        h, w = image.shape[:2]
        if abs((w / h) / (width / height) - 1) > ASPECT_TOLERANCE:
            raise UserError(f"images[{cam.channel!r}]: {w}x{h} does not fit {what}, whose intrinsics are for "
                            f"{width}x{height} (image_size_wh): another aspect ratio")
        k = torch.tensor(cam.scaled(w / width, h / height).intrinsic, dtype=torch.float64)
        out.append(CameraInput(cam.channel, image, k, cam.ego_from_sensor()))
    return out


def _from_camera_rig(images: Any, rig: CameraRig, names: Sequence[str] | None, slots: Sequence[str]) -> list[CameraInput]:
    if rig.batch_size != 1:
        raise UserError(f"rig: expected a CameraRig of one sample (B = 1), got B = {rig.batch_size}")
    n = rig.num_cameras
    names = list(names) if names is not None else list(slots[:n])
    if len(names) != n:
        raise UserError(f"names: {len(names)} names for the {n} cameras of the CameraRig")
    by_name = _images_by_name(images, names, "the CameraRig")
    h, w = rig.image_size
    out = []
    for i, name in enumerate(names):
        if name not in by_name or not bool(rig.valid[0, i]):
            continue
        image = as_image(by_name[name], f"images[{name!r}]")
        if image.shape[:2] != (h, w):
            raise UserError(f"images[{name!r}]: {image.shape[1]}x{image.shape[0]} but the CameraRig's image_size is {w}x{h} (W x H)")
        k = check_intrinsics(rig.intrinsics[0, i].detach().cpu().double(), f"rig.intrinsics of {name}")
        out.append(CameraInput(name, image, k, rig.ego_from_cam[0, i].detach().cpu().double()))
    return out


def _from_mapping(images: Any, rig: Mapping[str, Any]) -> list[CameraInput]:
    names = list(rig)
    by_name = _images_by_name(images, names, "the rig")
    out = []
    for name in names:
        cam = rig[name]
        if not isinstance(cam, Mapping):
            raise UserError(f"rig[{name!r}]: expected a mapping with 'intrinsics' (3x3) and 'ego_from_camera' (4x4)")
        for key, meaning in (("intrinsics", "3x3 pixel_from_camera of its image"), ("ego_from_camera", "4x4 ego_from_camera, OpenCV axes")):
            if key not in cam:
                raise UserError(f"rig[{name!r}]: missing '{key}' ({meaning})")
        if name not in by_name:
            continue
        k = check_intrinsics(_matrix(cam["intrinsics"], (3, 3), f"rig[{name!r}].intrinsics"), f"rig[{name!r}].intrinsics")
        out.append(CameraInput(name, as_image(by_name[name], f"images[{name!r}]"), k,
                               _matrix(cam["ego_from_camera"], (4, 4), f"rig[{name!r}].ego_from_camera")))
    return out


def camera_inputs(images: Any, rig: Any, slots: Sequence[str], names: Sequence[str] | None = None) -> list[CameraInput]:
    """The cameras of one frame from any accepted form of images + calibration (see the module docstring)."""
    if isinstance(rig, (str, Path)):
        cameras = _from_rig_spec(images, load_rig(rig), f"rig {rig}")
    elif isinstance(rig, RigSpec):
        cameras = _from_rig_spec(images, rig, "the rig")
    elif isinstance(rig, CameraRig):
        cameras = _from_camera_rig(images, rig, names, slots)
    elif isinstance(rig, Mapping):
        cameras = _from_mapping(images, rig)
    else:
        raise UserError(f"rig: expected a rig JSON path, a RigSpec, a CameraRig or a mapping name -> calibration, got {type(rig).__name__}")
    if names is not None and not isinstance(rig, CameraRig):
        raise UserError("names: only for a CameraRig (the other rigs name their cameras)")
    if not cameras:
        raise UserError("images: no image for any camera of the rig")
    return cameras


def network_input(cameras: list[CameraInput], data_cfg: Any, slots: Sequence[str]) -> tuple[Tensor, CameraRig]:
    """(images (1, N, 3, H, W) float32 normalised, CameraRig (1, N)) with N = len(slots), each camera in its slot.

    As :class:`ego3rt.data.dataset.NuScenesDataset` prepares an evaluation sample (bottom-centre
    crop, no photometric distortion), so the same images give the same tensors. UserError for a
    camera name that is not a slot, a camera given twice, or calibration that is not a camera.
    """
    index = {name: i for i, name in enumerate(slots)}
    seen: set[str] = set()
    for cam in cameras:
        if cam.name not in index:
            raise UserError(f"camera {cam.name!r}: the checkpoint never saw it; its cameras (data.cameras) are {', '.join(slots)}")
        if cam.name in seen:
            raise UserError(f"camera {cam.name!r}: given twice")
        seen.add(cam.name)
        try:
            check_rigid(cam.ego_from_cam[None], f"ego_from_camera of {cam.name}")
        except ValueError as error:
            raise UserError(str(error)) from None
    geometries = [plan_geometry(cam.image.shape[:2], data_cfg, train=False) for cam in cameras]
    size = (max(g.padded_hw[0] for g in geometries), max(g.padded_hw[1] for g in geometries))
    n = len(slots)
    images = torch.zeros(n, 3, *size)
    intrinsics, poses = torch.eye(3).repeat(n, 1, 1), torch.eye(4).repeat(n, 1, 1)
    valid = torch.zeros(1, n, dtype=torch.bool)
    for cam, geometry in zip(cameras, geometries):
        slot = index[cam.name]
        normalize_into(images[slot], geometry.apply(cam.image), data_cfg.normalization)
        intrinsics[slot], poses[slot], valid[0, slot] = geometry.intrinsics(cam.intrinsics), cam.ego_from_cam, True
    return images[None], CameraRig(intrinsics[None], poses[None], size, valid)


def padded_size(image_hw: tuple[int, int], data_cfg: Any) -> tuple[int, int]:
    """(H, W) of the network input for a source image of ``image_hw`` under ``data_cfg``."""
    return plan_geometry(tuple(image_hw), data_cfg, train=False).padded_hw

