"""What :class:`ego3rt.Predictor` returns for one frame: boxes, scores, classes, attributes and the BEV map.

Boxes are ego3rt box vectors ``(x, y, z, l, w, h, yaw, vx, vy)`` (:mod:`ego3rt.geometry.boxes`) in
the ego frame of the frame's cameras (x forward, y left, z up; for a nuScenes sample the ego pose
of its LIDAR_TOP key frame), best score first. ``to_global`` moves them into the world frame of
an ego pose, ``to_nuscenes_json`` writes the devkit's result boxes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ego3rt.classes import ATTRIBUTES, DETECTION_CLASSES, MAP_CLASSES
from ego3rt.errors import UserError
from ego3rt.geometry.boxes import transform_boxes
from ego3rt.geometry.grid import BevGrid

BOX_FIELDS = ("x", "y", "z", "l", "w", "h", "yaw", "vx", "vy")


def pose_matrix(ego_pose: Any, where: str = "ego_pose") -> Tensor:
    """(4, 4) float64 global_from_ego from a 4x4 matrix or a nuScenes ego_pose record (translation, rotation w x y z)."""
    from ego3rt.geometry.nuscenes_poses import transform_from_record
    from ego3rt.geometry.transforms import check_rigid

    try:
        if isinstance(ego_pose, Mapping):
            matrix = transform_from_record(ego_pose)
        else:
            matrix = torch.as_tensor(np.asarray(ego_pose, dtype=np.float64))
    except (KeyError, TypeError, ValueError, RuntimeError):
        matrix = None
    if matrix is None or tuple(matrix.shape) != (4, 4):
        raise UserError(f"{where}: expected a 4x4 global_from_ego matrix or a record with translation (x, y, z) "
                        f"and rotation (w, x, y, z), got {type(ego_pose).__name__}")
    try:
        check_rigid(matrix, where)
    except ValueError as error:
        raise UserError(str(error)) from None
    return matrix


@dataclass
class Prediction:
    """One frame's predictions.

    boxes (K, 9) float32 in ``frame`` ("ego" or "global"); scores (K,); labels (K,) long into
    ``ego3rt.classes.DETECTION_CLASSES``; attributes (K,) long into ``ATTRIBUTES`` (-1: the class's
    default, as in results files). map_probabilities (5, Hs, Ws) float32 sigmoid of the map head on
    ``seg_grid`` (rows +y, columns +x, ``MAP_CLASSES`` order), None without a map head.
    global_from_ego (4, 4) float64 and sample_token are known for nuScenes samples.
    A checkpoint without a detection head has no boxes: reading them is a UserError.
    """

    detections: dict[str, Tensor] | None
    map_probabilities: Tensor | None
    det_grid: BevGrid
    seg_grid: BevGrid
    frame: str = "ego"
    global_from_ego: Tensor | None = None
    sample_token: str | None = None
    cameras: tuple[str, ...] = field(default_factory=tuple)

    def _get(self, name: str) -> Tensor:
        if self.detections is None:
            raise UserError("prediction: the checkpoint has no detection head (model.det_head false): no boxes; "
                            "map_probabilities holds its maps")
        return self.detections[name]

    @property
    def boxes(self) -> Tensor:
        return self._get("boxes")

    @property
    def scores(self) -> Tensor:
        return self._get("scores")

    @property
    def labels(self) -> Tensor:
        return self._get("labels")

    @property
    def attributes(self) -> Tensor:
        return self._get("attributes")

    @property
    def class_names(self) -> list[str]:
        return [DETECTION_CLASSES[i] for i in self.labels.tolist()]

    @property
    def attribute_names(self) -> list[str]:
        """The devkit attribute of every box ("" for cones and barriers), as the results files write it."""
        from ego3rt.eval.results import DEFAULT_ATTRIBUTE

        return [ATTRIBUTES[a] if a >= 0 else DEFAULT_ATTRIBUTE[DETECTION_CLASSES[c]]
                for c, a in zip(self.labels.tolist(), self.attributes.tolist())]

    @property
    def map_classes(self) -> tuple[str, ...]:
        return MAP_CLASSES

    def __len__(self) -> int:
        return 0 if self.detections is None else int(self.detections["boxes"].shape[0])

    def _pose(self, ego_pose: Any) -> Tensor:
        if ego_pose is not None:
            return pose_matrix(ego_pose)
        if self.global_from_ego is None:
            raise UserError("ego_pose: needed (a 4x4 global_from_ego or a nuScenes ego_pose record); "
                            "only predictions of nuScenes samples know theirs")
        return self.global_from_ego

    def to_global(self, ego_pose: Any = None) -> "Prediction":
        """The boxes in the global frame of ``ego_pose`` (default: the sample's own pose, for nuScenes samples)."""
        if self.frame != "ego":
            raise UserError("to_global: the boxes are in the global frame already")
        pose = self._pose(ego_pose)
        detections = None
        if self.detections is not None:
            detections = {**self.detections, "boxes": transform_boxes(self.boxes.double(), pose).float()}
        return replace(self, detections=detections, frame="global", global_from_ego=pose)

    def to_nuscenes_json(self, sample_token: str | None = None, ego_pose: Any = None, max_boxes: int = 500) -> list[dict[str, Any]]:
        """The devkit's result boxes of this frame (global frame, (w, l, h), quaternions), best first."""
        from ego3rt.eval.results import sample_results

        token = sample_token or self.sample_token
        if token is None:
            raise UserError("sample_token: needed for nuScenes result boxes")
        pose = torch.eye(4, dtype=torch.float64) if self.frame == "global" else self._pose(ego_pose)
        return sample_results(token, self.boxes, self.scores, self.labels, self.attributes, pose, max_boxes)

    def to_dict(self, score_threshold: float = 0.0) -> dict[str, Any]:
        """JSON-ready boxes in this prediction's frame (scores >= ``score_threshold``)."""
        out: dict[str, Any] = {"boxes_frame": self.frame, "box_fields": list(BOX_FIELDS), "cameras": list(self.cameras)}
        if self.sample_token is not None:
            out["sample_token"] = self.sample_token
        if self.detections is None:
            out["boxes"] = None
            return out
        boxes = []
        for box, score, name, attribute in zip(self.boxes.double().tolist(), self.scores.double().tolist(),
                                               self.class_names, self.attribute_names):
            if score < score_threshold:
                continue
            vx, vy = (0.0 if v != v else v for v in box[7:9])  # NaN velocities written as 0
            boxes.append({"class": name, "score": score, "attribute": attribute,
                          **dict(zip(BOX_FIELDS, box[:7] + [vx, vy]))})
        out["boxes"] = boxes
        return out
