"""Attributes of detections: CenterPoint's default from class and speed, or an attribute head's argmax.

Default (as CenterPoint / mmdet3d format nuScenes results), with speed = |(vx, vy)|::

    speed > moving_speed:  car, truck, bus, trailer, construction_vehicle -> vehicle.moving
                           motorcycle, bicycle                            -> cycle.with_rider
                           pedestrian                                     -> pedestrian.moving
    otherwise:             pedestrian -> pedestrian.standing,  bus -> vehicle.stopped,
                           car, truck, trailer, construction_vehicle -> vehicle.parked,
                           motorcycle, bicycle -> cycle.without_rider
    barrier, traffic_cone: none (-1) always.

The speed is a norm, so BEV-frame and global-frame velocities give the same answer.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ego3rt.classes import ATTRIBUTE_INDEX, ATTRIBUTES, DETECTION_CLASSES

VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
CYCLES = ("motorcycle", "bicycle")


def _default_table() -> tuple[list[int], list[int]]:
    """Per class (devkit order): attribute index when moving, when still (-1 = none)."""
    moving, still = [], []
    for name in DETECTION_CLASSES:
        if name in VEHICLES:
            moving.append(ATTRIBUTE_INDEX["vehicle.moving"])
            still.append(ATTRIBUTE_INDEX["vehicle.stopped" if name == "bus" else "vehicle.parked"])
        elif name in CYCLES:
            moving.append(ATTRIBUTE_INDEX["cycle.with_rider"])
            still.append(ATTRIBUTE_INDEX["cycle.without_rider"])
        elif name == "pedestrian":
            moving.append(ATTRIBUTE_INDEX["pedestrian.moving"])
            still.append(ATTRIBUTE_INDEX["pedestrian.standing"])
        else:
            moving.append(-1)
            still.append(-1)
    return moving, still


MOVING, STILL = _default_table()


def valid_attributes() -> Tensor:
    """(10, 8) bool: which attributes the devkit accepts for each detection class."""
    table = torch.zeros(len(DETECTION_CLASSES), len(ATTRIBUTES), dtype=torch.bool)
    for c, name in enumerate(DETECTION_CLASSES):
        prefix = "vehicle." if name in VEHICLES else "cycle." if name in CYCLES else "pedestrian." if name == "pedestrian" else None
        for a, attribute in enumerate(ATTRIBUTES):
            table[c, a] = prefix is not None and attribute.startswith(prefix)
    return table


def default_attributes(labels: Tensor, velocity: Tensor, moving_speed: float = 0.2) -> Tensor:
    """labels (K,) long, velocity (K, 2) m/s -> attribute indices (K,) long (-1 = none)."""
    if velocity.shape != (*labels.shape, 2):
        raise ValueError(f"velocity: expected ({labels.shape[0]}, 2), got {tuple(velocity.shape)}")
    moving = torch.tensor(MOVING, device=labels.device)[labels]
    still = torch.tensor(STILL, device=labels.device)[labels]
    return torch.where(velocity.norm(dim=-1) > moving_speed, moving, still)


def attributes_from_logits(logits: Tensor, labels: Tensor) -> Tensor:
    """Argmax of attribute logits (K, 8) among the attributes valid for each label (K,) -> (K,) long."""
    valid = valid_attributes().to(logits.device)[labels]  # k 8
    best = logits.float().masked_fill(~valid, float("-inf")).argmax(dim=-1)
    return torch.where(valid.any(dim=-1), best, torch.full_like(best, -1))
