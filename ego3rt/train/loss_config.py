"""Settings of the CenterPoint targets and losses, of decoding, and of the BEV feature augmentation.

Defaults are the authors' released configuration (see ``shared/notes/official-code.md``);
where we differ it is said at the field.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Literal

from ego3rt.classes import DETECTION_CLASSES, MAP_CLASSES, NMS_RADII, TASK_GROUPS


def group_name(group: tuple[str, ...]) -> str:
    """Name of a task group in configs and logs, e.g. 'truck+construction_vehicle'."""
    return "+".join(group)


def _listed(value):
    """A config value as the user wrote it: tuples as lists."""
    return list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True)
class LossConfig:
    """Heatmap targets, Gaussian focal loss, L1 box loss, attribute CE and map BCE."""

    gaussian_overlap: float = 0.1
    # cells; one number for every task group, or (ours) one per group of ego3rt.classes.TASK_GROUPS
    # (car, truck+construction_vehicle, bus+trailer, pedestrian, motorcycle+bicycle, barrier+traffic_cone)
    min_radius: int | tuple[int, ...] = 2
    max_objects: int = 500  # per task group and sample; further objects get no target
    # ours (0 = CenterPoint: the box code at the centre cell only): also regress it at the cells within
    # this many cells of the centre cell (Chebyshev), weighted by the object's Gaussian, with the
    # centre offset measured from each cell, so that a peak one cell off decodes to the centre
    regression_radius: int = 0
    focal_alpha: float = 2.0
    focal_gamma: float = 4.0
    heatmap_weight: float = 1.0
    # over (dx, dy, z, log l, log w, log h, sin, cos, vx, vy)
    code_weights: tuple[float, ...] = (1.0,) * 8 + (0.2, 0.2)
    box_weight: float = 0.25
    # ours (the authors have no attribute head): cross-entropy at the centre cells
    attribute_weight: float = 0.2
    # one weight per map class, in ego3rt.classes.MAP_CLASSES order (the paper gives no values)
    seg_weights: tuple[float, ...] = (1.0,) * len(MAP_CLASSES)
    # ours: BCE weight of the positive pixels per map class (torch's pos_weight; 1 = plain BCE).
    # Thin layers cover a few % of the map; weighting their pixels up moves the probability of
    # an uncertain positive above the 0.5 threshold that the IoU is measured at.
    seg_pos_weights: tuple[float, ...] = (1.0,) * len(MAP_CLASSES)
    # ours: weight of the auxiliary depth loss (ego3rt.train.depth), used only with model.depth_head
    depth_weight: float = 1.0
    # ours: weight of the auxiliary perspective loss (ego3rt.train.perspective), used only with model.perspective_head
    perspective_weight: float = 1.0

    def __post_init__(self) -> None:
        if len(self.code_weights) != 10:
            raise ValueError(f"LossConfig.code_weights: expected 10 numbers, got {len(self.code_weights)}")
        for name in ("seg_weights", "seg_pos_weights"):
            values = getattr(self, name)
            if len(values) != len(MAP_CLASSES) or min(values) < 0:
                raise ValueError(f"train.loss.{name}: expected {len(MAP_CLASSES)} non-negative numbers "
                                 f"({', '.join(MAP_CLASSES)}), got {list(values)}")
        if not 0 < self.gaussian_overlap < 1 or self.max_objects < 1:
            raise ValueError(f"LossConfig: expected 0 < gaussian_overlap < 1, max_objects >= 1, got {self}")
        if isinstance(self.regression_radius, bool) or not isinstance(self.regression_radius, int) or not 0 <= self.regression_radius <= 3:
            raise ValueError(f"train.loss.regression_radius: expected a number of cells 0..3, got {self.regression_radius!r}")
        radii = (self.min_radius,) if isinstance(self.min_radius, int) else self.min_radius
        if (not isinstance(self.min_radius, int) and len(radii) != len(TASK_GROUPS)) or min(radii, default=-1) < 0:
            raise ValueError(f"train.loss.min_radius: expected a number of cells >= 0, or one per task group "
                             f"({', '.join(group_name(g) for g in TASK_GROUPS)}), got {_listed(self.min_radius)}")

    def min_radius_of_group(self) -> tuple[int, ...]:
        """The least Gaussian radius (cells) of every task group, in TASK_GROUPS order."""
        return (self.min_radius,) * len(TASK_GROUPS) if isinstance(self.min_radius, int) else self.min_radius

    def min_radius_of_class(self) -> tuple[int, ...]:
        """The least Gaussian radius (cells) of every class, in DETECTION_CLASSES order."""
        group_of = {name: t for t, group in enumerate(TASK_GROUPS) for name in group}
        return tuple(self.min_radius_of_group()[group_of[name]] for name in DETECTION_CLASSES)


@dataclass(frozen=True)
class DecodeConfig:
    """Top-k, score threshold, per-class circle NMS and attribute defaults."""

    max_candidates: int = 500  # top-k per task group
    score_threshold: float = 0.1  # keep scores strictly above
    nms_radii: tuple[tuple[float, ...], ...] = NMS_RADII  # per task group, one per class in the group
    # "squared": suppress when the SQUARED centre distance <= radius, as mmdet3d's circle_nms does
    # (the released values were tuned that way); "metres": when the distance <= radius.
    nms_distance: Literal["squared", "metres"] = "squared"
    max_per_class: int = 83
    # ours, off in the authors' config: keep only heatmap cells that are the maximum of their 3x3
    # neighbourhood before top-k (CenterNet's peak extraction). Without it, the cells around a
    # peak of a large Gaussian (buses, trailers) survive the circle NMS as false positives ranked
    # above other objects: the decoded oracle of a synthetic split (tests/test_decode_ceiling.py)
    # reaches mAP 0.991 at 0.6 m without it, 1.000 with it. On a grid coarser than ~1 m, peaks of
    # objects in neighbouring cells suppress each other (cones in a row, barriers end to end), while
    # a learned peak of a car spreads over its neighbour cells, which the authors' NMS radii (tuned
    # for 0.6 m cells) do not reach: there, name the task groups that get it (the tiny preset: the truck group).
    # true: every task group; false: none; a list of task-group names ("car", "motorcycle+bicycle").
    local_maximum: bool | tuple[str, ...] = True
    max_per_sample: int = 500  # the nuScenes submission limit
    moving_speed: float = 0.2  # m/s; above it the default attribute is "moving" / "with rider"

    def __post_init__(self) -> None:
        if len(self.nms_radii) != len(TASK_GROUPS) or any(
            len(r) != len(g) for r, g in zip(self.nms_radii, TASK_GROUPS)
        ):
            raise ValueError(f"DecodeConfig.nms_radii: expected one radius per class of each task group {TASK_GROUPS}")
        if self.max_candidates < 1 or self.max_per_class < 1 or self.max_per_sample < 1:
            raise ValueError(f"DecodeConfig: expected positive max_candidates, max_per_class, max_per_sample, got {self}")
        if not isinstance(self.local_maximum, bool):
            names = [group_name(g) for g in TASK_GROUPS]
            for name in self.local_maximum:
                if name not in names:
                    close = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    raise ValueError(f"local_maximum: expected true, false or a list of task groups of "
                                     f"{', '.join(names)}, got {name!r}{hint}")

    def peaks_only(self, group: tuple[str, ...]) -> bool:
        """Whether task group ``group`` (a tuple of class names) decodes only its 3x3 local maxima."""
        if isinstance(self.local_maximum, bool):
            return self.local_maximum
        return group_name(group) in self.local_maximum


@dataclass(frozen=True)
class AugmentConfig:
    """Random rotation, scale and mirrors of the BEV features (training only), two ways to draw them.

    scheme "authors" (the released configuration): with ``rotate_scale_prob`` a rotation and a
    scale together; independently, with ``flip_prob`` one mirror, x or y with equal chance (never
    both, so no sample is turned by 180 degrees): P(none) = 1 - p, P(x only) = P(y only) = p / 2.
    scheme "independent": the rotation, the scale and each mirror by its own probability
    (``rotate_prob``, ``scale_prob``, ``flip_x_prob``, ``flip_y_prob``); with all four at 0.5,
    a quarter of the samples are mirrored in both x and y, i.e. turned by 180 degrees.
    """

    enabled: bool = True
    scheme: Literal["authors", "independent"] = "authors"
    max_rotation_deg: float = 22.5  # uniform in [-max, +max]
    scale_range: tuple[float, float] = (0.95, 1.05)  # uniform; applied to features AND boxes alike
    # scheme "authors"
    rotate_scale_prob: float = 0.5
    flip_prob: float = 0.5  # one mirror: x -> -x (front/back) or y -> -y (left/right), each half the time
    # scheme "independent"
    rotate_prob: float = 0.5
    scale_prob: float = 0.5
    flip_x_prob: float = 0.5
    flip_y_prob: float = 0.5
    # ours: z and h keep their values (the warp scales the BEV plane only); True scales them too
    scale_height: bool = False

    def __post_init__(self) -> None:
        for name in ("rotate_scale_prob", "flip_prob", "rotate_prob", "scale_prob", "flip_x_prob", "flip_y_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"train.augment.{name}: expected a probability in [0, 1], got {getattr(self, name)}")
        if self.scheme not in ("authors", "independent"):
            raise ValueError(f"train.augment.scheme: expected 'authors' or 'independent', got {self.scheme!r}")
        if not 0 <= self.max_rotation_deg <= 180:
            raise ValueError(f"train.augment.max_rotation_deg: expected 0..180, got {self.max_rotation_deg}")
        if not 0 < self.scale_range[0] <= self.scale_range[1]:
            raise ValueError(f"train.augment.scale_range: expected 0 < low <= high, got {list(self.scale_range)}")
