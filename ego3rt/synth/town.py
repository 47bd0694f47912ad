"""A procedural Manhattan town: straight roads, intersections, crossings, walkways, carparks, buildings.

All coordinates are global (metres, x east, y north). Roads run the whole town, along x
("horizontal", axis 0) or along y ("vertical", axis 1), with 1 or 2 lanes per direction of
LANE_WIDTH; traffic drives on the right. Between two parallel roads and two crossing roads
lies a block: a kerb, a WALKWAY_WIDTH ring of walkway, and an interior with buildings or a
carpark::

        |  walkway  |                    y
    ----+-----------+----  road          ^
        | buildings |                    |
        | / carpark |                    +--> x
    ----+-----------+----
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LANE_WIDTH = 3.5
WALKWAY_WIDTH = 3.0
CROSSING_WIDTH = 4.0
CROSSING_GAP = 0.5  # between the intersection box and its crossings
TOWN_ORIGIN = (100.0, 100.0)  # global position of the town's lower-left corner (inside every map canvas)
SLOT_WIDTH, SLOT_DEPTH = 2.7, 5.5

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1


@dataclass(frozen=True)
class Road:
    """A straight road across the town. axis 0: along x at y = centre; axis 1: along y at x = centre."""

    axis: int
    centre: float
    lanes: int  # per direction
    start: float
    end: float

    @property
    def half_width(self) -> float:
        return self.lanes * LANE_WIDTH

    def rect(self) -> Rect:
        return self.rect_between(self.start, self.end)

    def rect_between(self, s0: float, s1: float, d0: float | None = None, d1: float | None = None) -> Rect:
        """Rectangle from s0 to s1 along the road and from d0 to d1 across it (default: its full width)."""
        d0 = self.centre - self.half_width if d0 is None else d0
        d1 = self.centre + self.half_width if d1 is None else d1
        return (s0, d0, s1, d1) if self.axis == 0 else (d0, s0, d1, s1)

    def heading(self, direction: int) -> float:
        """Yaw of travel in direction +1 / -1 along the road."""
        base = 0.0 if self.axis == 0 else math.pi / 2
        return base if direction > 0 else base + math.pi if self.axis == 0 else -math.pi / 2

    def lane_offset(self, direction: int, lane: int) -> float:
        """Signed offset across the road (along the road's +across axis) of a lane's centre line.

        lane 0 is next to the centre line, lane ``lanes - 1`` at the kerb. Right-hand traffic:
        along +x the right is -y; along +y the right is +x.
        """
        side = -direction if self.axis == 0 else direction
        return side * (lane + 0.5) * LANE_WIDTH

    def point(self, s: np.ndarray | float, across: np.ndarray | float) -> np.ndarray:
        """(..., 2) global points at distance s along and offset ``across`` from the centre line."""
        s, across = np.broadcast_arrays(np.asarray(s, float), np.asarray(across, float))
        pts = (s, self.centre + across) if self.axis == 0 else (self.centre + across, s)
        return np.stack(pts, -1)


@dataclass(frozen=True)
class Segment:
    """A road between two intersections: s0..s1 along ``road`` (kerb to kerb of the crossing roads)."""

    road: int  # index into Town.roads
    s0: float
    s1: float


@dataclass(frozen=True)
class Town:
    roads: tuple[Road, ...]
    segments: tuple[Segment, ...]
    intersections: tuple[Rect, ...]
    crossings: tuple[tuple[Rect, int], ...]  # rectangle, axis of the road it crosses
    walkways: tuple[Rect, ...]
    carparks: tuple[Rect, ...]
    slots: np.ndarray  # (S, 3) parking slots in carparks: x, y, yaw
    buildings: np.ndarray  # (K, 6) axis-aligned boxes: cx, cy, cz, l (along x), w (along y), h
    extent: Rect

    def segment_rect(self, seg: Segment) -> Rect:
        return self.roads[seg.road].rect_between(seg.s0, seg.s1)

    def traffic_heading(self, xy: np.ndarray) -> np.ndarray:
        """(...,) yaw of right-hand traffic on the side of the nearest road that points xy (..., 2) lie on.

        Agents next to a kerb mostly face this way (parked cycles, pedestrians keeping right), as
        lane traffic does; ``tests/test_synth_scenes.py`` measures it over a world's annotations.
        """
        xy = np.asarray(xy, dtype=np.float64)
        best = np.full(xy.shape[:-1], np.inf)
        heading = np.zeros(xy.shape[:-1])
        for road in self.roads:
            along, across = (xy[..., 0], xy[..., 1] - road.centre) if road.axis == 0 else (xy[..., 1], xy[..., 0] - road.centre)
            inside = (along >= road.start) & (along <= road.end)
            closer = inside & (np.abs(across) < best)
            direction = np.where(np.sign(road.lane_offset(1, 0)) == np.sign(across), 1, -1)
            heading = np.where(closer, np.where(direction > 0, road.heading(1), road.heading(-1)), heading)
            best = np.where(closer, np.abs(across), best)
        return heading


def _positions(rng: np.random.Generator, count: int, lanes: list[int], start: float) -> list[float]:
    """Centre lines of ``count`` parallel roads separated by blocks of 55..85 m (kerb to kerb)."""
    out = [start + lanes[0] * LANE_WIDTH]
    for i in range(1, count):
        block = float(rng.uniform(55.0, 85.0)) + 2 * WALKWAY_WIDTH
        out.append(out[-1] + lanes[i - 1] * LANE_WIDTH + block + lanes[i] * LANE_WIDTH)
    return out


def _lots(rng: np.random.Generator, interior: Rect) -> list[tuple[float, float, float, float, float, float]]:
    """Buildings filling a block's interior: lots along its longer side, set back from the walkway."""
    x0, y0, x1, y1 = interior
    along_x = (x1 - x0) >= (y1 - y0)
    length, depth = (x1 - x0, y1 - y0) if along_x else (y1 - y0, x1 - x0)
    n = max(1, int(length // float(rng.uniform(18.0, 30.0))))
    edges = np.linspace(0.0, length, n + 1)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        gap = float(rng.uniform(1.0, 4.0))
        setback = float(rng.uniform(0.5, 3.0))
        d = depth - 2 * setback
        if rng.random() < 0.5:  # two rows back to back, each facing its own street
            rows = [(setback, setback + d * float(rng.uniform(0.35, 0.48))), (depth - setback - d * float(rng.uniform(0.35, 0.48)), depth - setback)]
        else:
            rows = [(setback, depth - setback)]
        for r0, r1 in rows:
            h = float(rng.uniform(6.0, 28.0))
            la, lb = a + gap / 2, b - gap / 2
            if along_x:
                bx0, bx1, by0, by1 = x0 + la, x0 + lb, y0 + r0, y0 + r1
            else:
                bx0, bx1, by0, by1 = x0 + r0, x0 + r1, y0 + la, y0 + lb
            out.append(((bx0 + bx1) / 2, (by0 + by1) / 2, h / 2, bx1 - bx0, by1 - by0, h))
    return out


def _slots(interior: Rect, angled: bool = False) -> list[tuple[float, float, float]]:
    """Parking slots in rows of SLOT_DEPTH facing 7 m aisles, cars parked nose-in (yaw along +-y,
    or at 45 degrees to the aisle when ``angled``)."""
    x0, y0, x1, y1 = interior
    out = []
    y = y0 + 1.0
    facing = 1
    pitch = 5.0 if angled else SLOT_WIDTH
    while y + SLOT_DEPTH <= y1 - 1.0:
        for x in np.arange(x0 + 1.0 + pitch / 2, x1 - 1.0 - pitch / 2, pitch):
            out.append((float(x), y + SLOT_DEPTH / 2, math.pi / 2 * facing - (math.pi / 4 * facing if angled else 0.0)))
        y += SLOT_DEPTH + (7.0 if facing < 0 else 0.0)
        facing = -facing
    return out


def build_town(rng: np.random.Generator, blocks: tuple[int, int]) -> Town:
    """A town of blocks[0] x blocks[1] blocks with blocks + 1 roads each way."""
    nx, ny = blocks
    ox, oy = TOWN_ORIGIN
    lanes_v = [2 if (i in (0, nx) or rng.random() < 0.5) else 1 for i in range(nx + 1)]
    lanes_h = [2 if (j in (0, ny) or rng.random() < 0.5) else 1 for j in range(ny + 1)]
    lanes_v[int(rng.integers(1, nx))] = lanes_h[int(rng.integers(1, ny))] = 2  # an inner avenue each way
    xs = _positions(rng, nx + 1, lanes_v, ox)
    ys = _positions(rng, ny + 1, lanes_h, oy)
    x_lo, x_hi = xs[0] - lanes_v[0] * LANE_WIDTH, xs[-1] + lanes_v[-1] * LANE_WIDTH
    y_lo, y_hi = ys[0] - lanes_h[0] * LANE_WIDTH, ys[-1] + lanes_h[-1] * LANE_WIDTH
    roads = [Road(1, x, l, y_lo, y_hi) for x, l in zip(xs, lanes_v)] + [Road(0, y, l, x_lo, x_hi) for y, l in zip(ys, lanes_h)]
    vertical, horizontal = roads[: nx + 1], roads[nx + 1:]

    segments, crossings, intersections = [], [], []
    for ri, road in enumerate(roads):
        others = horizontal if road.axis == 1 else vertical
        kerbs = [(o.centre - o.half_width, o.centre + o.half_width) for o in others]
        for (_, a), (b, _) in zip(kerbs[:-1], kerbs[1:]):
            segments.append(Segment(ri, a, b))
            for s in (a + CROSSING_GAP, b - CROSSING_GAP - CROSSING_WIDTH):
                crossings.append((road.rect_between(s, s + CROSSING_WIDTH), road.axis))
    for v in vertical:
        for h in horizontal:
            intersections.append((v.centre - v.half_width, h.centre - h.half_width, v.centre + v.half_width, h.centre + h.half_width))

    walkways, carparks, slots, buildings = [], [], [], []
    n_blocks = nx * ny
    carpark_blocks = {int(rng.integers(n_blocks))} | {b for b in range(n_blocks) if rng.random() < 0.2}
    for i in range(nx):
        for j in range(ny):
            kx0, kx1 = xs[i] + vertical[i].half_width, xs[i + 1] - vertical[i + 1].half_width
            ky0, ky1 = ys[j] + horizontal[j].half_width, ys[j + 1] - horizontal[j + 1].half_width
            w = WALKWAY_WIDTH
            walkways += [(kx0, ky0, kx1, ky0 + w), (kx0, ky1 - w, kx1, ky1), (kx0, ky0 + w, kx0 + w, ky1 - w), (kx1 - w, ky0 + w, kx1, ky1 - w)]
            interior = (kx0 + w, ky0 + w, kx1 - w, ky1 - w)
            if i * ny + j in carpark_blocks:
                lot = (interior[0] + 2.0, interior[1] + 2.0, interior[2] - 2.0, interior[3] - 2.0)
                carparks.append(lot)
                slots += _slots(lot, angled=bool(rng.random() < 0.5))
            else:
                buildings += _lots(rng, interior)
    # Beyond the border roads: a walkway and a row of buildings, so that every street is lined.
    depth = 16.0
    for road in (vertical[0], vertical[-1], horizontal[0], horizontal[-1]):
        outward = -1.0 if road in (vertical[0], horizontal[0]) else 1.0
        kerb = road.centre + outward * road.half_width
        walk = sorted((kerb, kerb + outward * WALKWAY_WIDTH))
        lots = sorted((kerb + outward * WALKWAY_WIDTH, kerb + outward * (WALKWAY_WIDTH + depth)))
        walkways.append(road.rect_between(road.start, road.end, *walk))
        buildings += _lots(rng, road.rect_between(road.start, road.end, *lots))
    return Town(
        roads=tuple(roads),
        segments=tuple(segments),
        intersections=tuple(intersections),
        crossings=tuple(crossings),
        walkways=tuple(walkways),
        carparks=tuple(carparks),
        slots=np.array(slots, dtype=np.float64).reshape(-1, 3),
        buildings=np.array(buildings, dtype=np.float64).reshape(-1, 6),
        extent=(x_lo, y_lo, x_hi, y_hi),
    )
