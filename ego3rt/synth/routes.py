"""Routes through the town: straight along a lane, or turning at the next intersection.

A route is a polyline with headings; an agent or the ego at arc length s0 + speed * t at scene
time t. Right-hand traffic: right turns go from the kerb lane into the kerb lane, left turns from
the inner lane into the inner lane, along a quarter circle tangent to both lane centre lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ego3rt.synth.town import Road, Town


@dataclass(frozen=True)
class Route:
    """A polyline with headings: points (N, 2), unwrapped yaws (N,), arc lengths (N,) from its start."""

    points: np.ndarray
    yaws: np.ndarray
    lengths: np.ndarray

    @staticmethod
    def make(points: np.ndarray, yaws: np.ndarray) -> "Route":
        lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])
        return Route(points, yaws, lengths)

    def poses(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) (x, y, yaw) at arc lengths s (...)."""
        return np.stack([np.interp(s, self.lengths, self.points[:, 0]), np.interp(s, self.lengths, self.points[:, 1]),
                         np.interp(s, self.lengths, self.yaws)], -1)


@dataclass(frozen=True)
class EgoPath:
    """The ego drives along ``route`` at ``speed``, at arc length s0 at scene time 0."""

    route: Route
    s0: float
    speed: float

    def pose(self, t: float) -> tuple[float, float, float]:
        """(x, y, yaw) of the ego at scene time t (s)."""
        x, y, yaw = self.route.poses(np.asarray(self.s0 + self.speed * t))
        return float(x), float(y), float(yaw)


def lane_xy(road: Road, s: float, direction: int, lane: int, extra: float = 0.0) -> np.ndarray:
    off = road.lane_offset(direction, lane)
    return road.point(s, off + np.sign(off) * extra)


def straight_route(road: Road, direction: int, lane: int, s_now: float, back: float = 30.0) -> Route:
    heading = road.heading(direction)
    points = np.stack([lane_xy(road, s_now - direction * back, direction, lane), lane_xy(road, s_now + direction * 500.0, direction, lane)])
    return Route.make(points, np.array([heading, heading]))


def turn_route(town: Town, road: Road, direction: int, lane: int, s_now: float, right: bool, back: float = 30.0) -> Route | None:
    """The route from ``back`` m behind s_now in a lane that turns right (from the kerb lane, into
    the kerb lane) or left (from the inner lane, into the inner lane) at the next intersection."""
    crossing = [r for r in town.roads if r.axis != road.axis and (r.centre - direction * r.half_width - s_now) * direction > 1.0]
    if not crossing:
        return None
    other = min(crossing, key=lambda r: abs(r.centre - s_now))
    heading = road.heading(direction)
    new_heading = heading + (-math.pi / 2 if right else math.pi / 2)
    new_dir = 1 if math.cos(other.heading(1) - new_heading) > 0.5 else -1
    new_lane = other.lanes - 1 if right else 0
    u_a = np.array([math.cos(heading), math.sin(heading)])
    u_b = np.array([math.cos(new_heading), math.sin(new_heading)])
    start = lane_xy(road, s_now, direction, lane)
    entry = lane_xy(road, other.centre - direction * other.half_width, direction, lane)
    exit_ = lane_xy(other, road.centre + new_dir * road.half_width, new_dir, new_lane)
    corner = entry + u_a * float(np.dot(exit_ - entry, u_a))  # where the two lane lines cross
    radius = min(float(np.linalg.norm(corner - entry)), float(np.linalg.norm(exit_ - corner)))
    radius = max(radius, 6.0)  # tight right turns start on the crossing, as drivers do
    t1, t2 = corner - radius * u_a, corner + radius * u_b
    if float(np.dot(t1 - start, u_a)) < 0:
        return None
    centre = t1 + radius * np.array([-u_a[1], u_a[0]]) * (-1 if right else 1)
    a0 = math.atan2(t1[1] - centre[1], t1[0] - centre[0])
    sweep = np.linspace(0.0, -math.pi / 2 if right else math.pi / 2, 24)
    arc = centre + radius * np.stack([np.cos(a0 + sweep), np.sin(a0 + sweep)], -1)
    points = np.concatenate([(start - back * u_a)[None], arc, (t2 + 200.0 * u_b)[None]])
    return Route.make(points, np.concatenate([[heading], heading + sweep, [new_heading]]))


def turn_path(town: Town, road: Road, direction: int, lane: int, s_now: float, speed: float, times: np.ndarray,
               right: bool) -> np.ndarray | None:
    """(S, 3) path at ``times`` of a vehicle at s_now that turns at the next intersection, or None."""
    route = turn_route(town, road, direction, lane, s_now, right, back=0.0)
    return None if route is None else route.poses(speed * times)
