"""Agents of the 10 detection classes: sizes, colours, and smooth paths over the scene.

An agent's path is its pose (x, y, yaw) sampled every PATH_DT seconds of scene time (straight
constant-velocity motion, or turns through intersections); box centres sit at z = h / 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ego3rt.classes import ATTRIBUTE_INDEX, CLASS_INDEX, DETECTION_CLASSES

# nuScenes category written for each detection class (the devkit maps it back to the class).
CATEGORY = {
    "car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid", "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction", "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle", "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}
# Mean size (l, w, h) per class, near the nuScenes training-set means.
MEAN_LWH = {
    "car": (4.63, 1.96, 1.74), "truck": (6.94, 2.52, 2.84), "bus": (11.2, 2.94, 3.47), "trailer": (12.3, 2.90, 3.87),
    "construction_vehicle": (6.37, 2.73, 3.19), "pedestrian": (0.73, 0.67, 1.77), "motorcycle": (2.11, 0.77, 1.47),
    "bicycle": (1.70, 0.61, 1.29), "traffic_cone": (0.42, 0.41, 1.08), "barrier": (0.48, 2.49, 0.99),
}
# Base colour per class (RGB in [0, 1]); each instance varies around it.
BASE_COLOUR = {
    "car": (0.55, 0.10, 0.12), "truck": (0.92, 0.90, 0.86), "bus": (0.95, 0.75, 0.10), "trailer": (0.62, 0.66, 0.70),
    "construction_vehicle": (0.95, 0.55, 0.05), "pedestrian": (0.20, 0.30, 0.65), "motorcycle": (0.08, 0.08, 0.10),
    "bicycle": (0.10, 0.60, 0.30), "traffic_cone": (1.00, 0.40, 0.00), "barrier": (0.95, 0.95, 0.95),
}
# Cars come in the colours of a real fleet (shares roughly those of new cars sold in Europe and the US),
# not one class colour: on real data a car is told by its shape, and a dark red car on dark asphalt
# was nearly invisible at the demo's 352x198 (car AP stayed under 0.05 while every brightly coloured
# class learned). Other classes keep one base colour each.
CAR_FLEET = (  # (share, RGB)
    (0.25, (0.90, 0.90, 0.88)),  # white
    (0.20, (0.07, 0.07, 0.08)),  # black
    (0.17, (0.42, 0.43, 0.45)),  # grey
    (0.12, (0.70, 0.71, 0.73)),  # silver
    (0.09, (0.10, 0.18, 0.45)),  # blue
    (0.09, (0.60, 0.08, 0.08)),  # red
    (0.04, (0.60, 0.52, 0.40)),  # beige / brown
    (0.02, (0.12, 0.35, 0.18)),  # green
    (0.02, (0.90, 0.75, 0.15)),  # yellow
)
EGO_LWH = (4.08, 1.85, 1.56)
MOVING_SPEED = 0.5  # m/s: above it a vehicle or pedestrian is "moving"


PATH_DT = 0.05  # s between the stored poses of an agent's path


@dataclass
class AgentList:
    """Agents being spawned, in priority order (earlier ones win collisions), over scene times [0, duration]."""

    rng: np.random.Generator
    duration: float
    rows: list[tuple] = field(default_factory=list)
    paths: list[np.ndarray] = field(default_factory=list)

    @property
    def times(self) -> np.ndarray:
        """(S,) the scene times of the stored path poses."""
        return np.arange(int(round(self.duration / PATH_DT)) + 1) * PATH_DT

    def size(self, name: str, h: float | None = None) -> np.ndarray:
        lwh = np.array(MEAN_LWH[name]) * np.exp(self.rng.normal(0.0, 0.07, 3))
        if h is not None:
            lwh[2] = h * float(np.exp(self.rng.normal(0.0, 0.04)))
        return lwh

    def add(self, name: str, xy, yaw: float, speed: float, attribute: str, lwh: np.ndarray | None = None) -> np.ndarray:
        """Add an agent moving straight along ``yaw`` at ``speed`` from ``xy``; returns its (l, w, h)."""
        t = self.times
        path = np.stack([xy[0] + speed * t * np.cos(yaw), xy[1] + speed * t * np.sin(yaw), np.full_like(t, yaw)], -1)
        return self.add_path(name, path, attribute, lwh)

    def add_path(self, name: str, path: np.ndarray, attribute: str, lwh: np.ndarray | None = None) -> np.ndarray:
        """Add an agent following ``path`` (S, 3) of (x, y, unwrapped yaw) at ``times``; returns its (l, w, h)."""
        lwh = self.size(name) if lwh is None else lwh
        colour = np.clip(np.array(self._base_colour(name)) * float(self.rng.uniform(0.75, 1.15)) + self.rng.normal(0, 0.05, 3), 0, 1)
        attr = ATTRIBUTE_INDEX[attribute] if attribute else -1
        self.rows.append((CLASS_INDEX[name], attr, *lwh, *colour))
        self.paths.append(np.asarray(path, dtype=np.float64))
        return lwh

    def _base_colour(self, name: str) -> tuple[float, float, float]:
        if name != "car":
            return BASE_COLOUR[name]
        shares = np.array([share for share, _ in CAR_FLEET])
        return CAR_FLEET[int(self.rng.choice(len(CAR_FLEET), p=shares / shares.sum()))][1]

    def freeze(self) -> "Agents":
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 8)
        paths = np.stack(self.paths) if self.paths else np.zeros((0, len(self.times), 3))
        return Agents(cls=a[:, 0].astype(np.int64), attribute=a[:, 1].astype(np.int64), lwh=a[:, 2:5],
                      colour=a[:, 5:8].astype(np.float32), path=paths)


@dataclass(frozen=True)
class Agents:
    """M agents. cls (M,) index into DETECTION_CLASSES; attribute (M,) index into ATTRIBUTES or -1.

    path (M, S, 3): global (x, y, unwrapped yaw) at scene times 0, PATH_DT, ..., poses in between
    are interpolated linearly.
    """

    cls: np.ndarray
    attribute: np.ndarray
    lwh: np.ndarray  # (M, 3)
    colour: np.ndarray  # (M, 3) float32
    path: np.ndarray

    def __len__(self) -> int:
        return len(self.cls)

    def pose_at(self, t: float | np.ndarray) -> np.ndarray:
        """(M, 3) (x, y, yaw) at scene time t, or (T, M, 3) for times (T,)."""
        t = np.asarray(t, dtype=np.float64)
        f = np.clip(t / PATH_DT, 0, self.path.shape[1] - 1)
        i0 = np.minimum(np.floor(f).astype(np.int64), max(self.path.shape[1] - 2, 0))
        w = (f - i0)[..., None, None]
        p0 = np.moveaxis(self.path[:, i0], 0, -2)
        p1 = np.moveaxis(self.path[:, np.minimum(i0 + 1, self.path.shape[1] - 1)], 0, -2)
        return p0 * (1 - w) + p1 * w

    def xy_at(self, t: float | np.ndarray) -> np.ndarray:
        """(M, 2) at scene time t, or (T, M, 2) for times (T,)."""
        return self.pose_at(t)[..., :2]

    def boxes_at(self, t: float) -> np.ndarray:
        """(M, 7) global boxes (x, y, z, l, w, h, yaw) at scene time t, yaw wrapped to (-pi, pi]."""
        pose = self.pose_at(t)
        yaw = np.angle(np.exp(1j * pose[:, 2]))
        return np.concatenate([pose[:, :2], self.lwh[:, 2:] / 2, self.lwh, yaw[:, None]], -1)

    def subset(self, keep: np.ndarray) -> "Agents":
        return Agents(self.cls[keep], self.attribute[keep], self.lwh[keep], self.colour[keep], self.path[keep])

    def class_names(self) -> list[str]:
        return [DETECTION_CLASSES[i] for i in self.cls]


def footprint_aabb(xy: np.ndarray, lwh: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(..., 4) axis-aligned half extents and centre of rotated footprints: cx, cy, hx, hy."""
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    hx = (lwh[..., 0] * c + lwh[..., 1] * s) / 2
    hy = (lwh[..., 0] * s + lwh[..., 1] * c) / 2
    return np.stack(np.broadcast_arrays(xy[..., 0], xy[..., 1], hx, hy), -1)


def resolve_collisions(agents: Agents, times: np.ndarray, margin: float = 0.15) -> Agents:
    """Drop every agent whose footprint overlaps an earlier (higher-priority) kept agent at any time.

    times: (T,) scene times checked. Footprints are the rotated boxes' axis-aligned hulls, which
    are exact for the axis-aligned headings of most of the town's traffic (conservative in turns).
    """
    pose = agents.pose_at(times)  # t m 3
    fp = footprint_aabb(pose[..., :2], agents.lwh[None], pose[..., 2])  # t m 4
    dx = np.abs(fp[:, :, None, 0] - fp[:, None, :, 0]) < fp[:, :, None, 2] + fp[:, None, :, 2] + margin
    dy = np.abs(fp[:, :, None, 1] - fp[:, None, :, 1]) < fp[:, :, None, 3] + fp[:, None, :, 3] + margin
    overlap = (dx & dy).any(axis=0)  # m m
    keep = np.ones(len(agents), dtype=bool)
    for i in range(len(agents)):
        if keep[i] and i > 0 and (overlap[i, :i] & keep[:i]).any():
            keep[i] = False
    return agents.subset(keep)


def moving_attribute(name: str, speed: float, parked: bool) -> str:
    """The nuScenes attribute that agrees with an agent's motion."""
    if name in ("car", "truck", "bus", "trailer", "construction_vehicle"):
        return "vehicle.moving" if speed > MOVING_SPEED else "vehicle.parked" if parked else "vehicle.stopped"
    if name == "pedestrian":
        return "pedestrian.moving" if speed > MOVING_SPEED else "pedestrian.standing"
    if name in ("motorcycle", "bicycle"):
        return "cycle.with_rider" if not parked else "cycle.without_rider"
    return ""
