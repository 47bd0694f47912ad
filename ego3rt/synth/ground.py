"""The town's ground as a label raster (0.1 m cells) with markings, and its colours and texture.

The raster is drawn with PIL from the same rectangles that the map expansion file stores, so
what the cameras see on the ground is what ``NuScenesMap.get_map_mask`` returns.
Row iy, column ix covers global [x0 + ix res, +res) x [y0 + iy res, +res).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from ego3rt.synth.town import CROSSING_WIDTH, LANE_WIDTH, Rect, Town

RES = 0.1
TERRAIN, ROAD, WALKWAY, CARPARK, CROSSING_STRIPE, WHITE_LINE, YELLOW_LINE, SLOT_LINE = range(8)
DRIVABLE_LABELS = (ROAD, CARPARK, CROSSING_STRIPE, WHITE_LINE, YELLOW_LINE, SLOT_LINE)

# Base colours (RGB in [0, 1]) and texture strength per label.
PALETTE = np.array(
    [
        [0.36, 0.42, 0.25],  # terrain: grass and soil
        [0.27, 0.27, 0.29],  # asphalt
        [0.62, 0.60, 0.56],  # walkway paving
        [0.38, 0.37, 0.36],  # carpark asphalt
        [0.86, 0.86, 0.84],  # crossing stripes
        [0.88, 0.88, 0.86],  # lane markings, stop lines
        [0.85, 0.70, 0.15],  # road divider (double yellow)
        [0.80, 0.80, 0.78],  # parking slot lines
    ],
    dtype=np.float32,
)
TEXTURE = np.array([0.35, 0.12, 0.10, 0.12, 0.05, 0.05, 0.05, 0.05], dtype=np.float32)
LIDAR_INTENSITY = np.array([12, 8, 20, 10, 60, 60, 50, 55], dtype=np.float32)
DASH, GAP = 3.0, 6.0


@dataclass(frozen=True)
class Ground:
    labels: np.ndarray  # (rows, cols) uint8
    origin: tuple[float, float]  # global (x, y) of cell (0, 0)'s corner
    texture: np.ndarray  # (T, T) float32 in [-1, 1], tiled every T * TEXTURE_CELL metres

    def lookup(self, xy: np.ndarray) -> np.ndarray:
        """Labels (...) at global points xy (..., 2); TERRAIN outside the raster."""
        ix = np.floor((xy[..., 0] - self.origin[0]) / RES).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.origin[1]) / RES).astype(np.int64)
        rows, cols = self.labels.shape
        inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
        out = np.full(xy.shape[:-1], TERRAIN, dtype=np.uint8)
        out[inside] = self.labels[iy[inside], ix[inside]]
        return out

    def lookup_mask(self, xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Values (...) of a bool raster ``mask`` (shaped like labels) at global points xy (..., 2); False outside."""
        ix = np.floor((xy[..., 0] - self.origin[0]) / RES).astype(np.int64)
        iy = np.floor((xy[..., 1] - self.origin[1]) / RES).astype(np.int64)
        rows, cols = mask.shape
        inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
        out = np.zeros(xy.shape[:-1], dtype=bool)
        out[inside] = mask[iy[inside], ix[inside]]
        return out

    def colour(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RGB (..., 3) float32 and labels (...) of the ground at global points xy (..., 2)."""
        labels = self.lookup(xy)
        t = self.texture.shape[0]
        tx = np.floor(xy[..., 0] / TEXTURE_CELL).astype(np.int64) % t
        ty = np.floor(xy[..., 1] / TEXTURE_CELL).astype(np.int64) % t
        shade = 1.0 + TEXTURE[labels] * self.texture[ty, tx]
        return PALETTE[labels] * shade[..., None], labels


TEXTURE_CELL = 0.25


def _texture(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """Smooth-ish value noise: white noise blurred by a 3x3 box, plus fine grain."""
    noise = rng.uniform(-1, 1, (size, size)).astype(np.float32)
    blurred = sum(np.roll(np.roll(noise, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)) / 9.0
    return np.clip(2.0 * blurred + 0.3 * noise, -1, 1).astype(np.float32)


def dashes(p0: np.ndarray, p1: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Dash end points along the straight line p0 -> p1 (DASH m painted, GAP m blank)."""
    length = float(np.linalg.norm(p1 - p0))
    unit = (p1 - p0) / max(length, 1e-9)
    out, s = [], 0.0
    while s < length:
        out.append((p0 + unit * s, p0 + unit * min(s + DASH, length)))
        s += DASH + GAP
    return out


def divider_lines(town: Town) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """(road dividers, lane dividers) as straight (p0, p1) global lines, one per segment each.

    They stop 1 m short of the crossings, so every divider is one straight line.
    """
    road_div, lane_div = [], []
    for seg in town.segments:
        road = town.roads[seg.road]
        s0 = seg.s0 + 0.5 + CROSSING_WIDTH + 1.0
        s1 = seg.s1 - 0.5 - CROSSING_WIDTH - 1.0
        road_div.append((road.point(s0, 0.0), road.point(s1, 0.0)))
        if road.lanes == 2:
            for side in (-1, 1):
                lane_div.append((road.point(s0, side * LANE_WIDTH), road.point(s1, side * LANE_WIDTH)))
    return road_div, lane_div


def build_ground(town: Town, rng: np.random.Generator) -> Ground:
    x0, y0, x1, y1 = town.extent
    margin = 30.0
    origin = (x0 - margin, y0 - margin)
    cols = int(np.ceil((x1 - x0 + 2 * margin) / RES))
    rows = int(np.ceil((y1 - y0 + 2 * margin) / RES))
    image = Image.new("L", (cols, rows), TERRAIN)
    draw = ImageDraw.Draw(image)

    def px(x: float, y: float) -> tuple[float, float]:
        return ((x - origin[0]) / RES, (y - origin[1]) / RES)

    def rect(r: Rect, label: int) -> None:
        a, b = px(r[0], r[1]), px(r[2], r[3])
        draw.rectangle([a, (b[0] - 1, b[1] - 1)], fill=label)

    def line(p0: np.ndarray, p1: np.ndarray, width_m: float, label: int) -> None:
        draw.line([px(*p0), px(*p1)], fill=label, width=max(1, int(round(width_m / RES))))

    for r in town.walkways:
        rect(r, WALKWAY)
    for r in town.carparks:
        rect(r, CARPARK)
    for road in town.roads:
        rect(road.rect(), ROAD)
    for (cx0, cy0, cx1, cy1), axis in town.crossings:  # zebra stripes parallel to the road
        if axis == 0:
            for y in np.arange(cy0 + 0.3, cy1 - 0.3, 1.2):
                rect((cx0, y, cx1, y + 0.6), CROSSING_STRIPE)
        else:
            for x in np.arange(cx0 + 0.3, cx1 - 0.3, 1.2):
                rect((x, cy0, x + 0.6, cy1), CROSSING_STRIPE)
    road_div, lane_div = divider_lines(town)
    for p0, p1 in road_div:  # double yellow: two 0.12 m lines 0.3 m apart
        normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]]) / np.linalg.norm(p1 - p0)
        for side in (-0.15, 0.15):
            line(p0 + side * normal, p1 + side * normal, 0.12, YELLOW_LINE)
    for p0, p1 in lane_div:
        for a, b in dashes(p0, p1):
            line(a, b, 0.15, WHITE_LINE)
    for x, y, yaw in town.slots:  # the two side lines of each slot
        along = np.array([np.cos(yaw), np.sin(yaw)]) * 2.6
        across = np.array([-np.sin(yaw), np.cos(yaw)]) * 1.3
        for side in (-1, 1):
            line(np.array([x, y]) + side * across - along, np.array([x, y]) + side * across + along, 0.12, SLOT_LINE)
    return Ground(np.asarray(image, dtype=np.uint8), origin, _texture(rng))


def semantic_prior(ground: Ground) -> tuple[np.ndarray, float]:
    """The map table's PNG: 255 on drivable surface and walkways, rows from the top (north),
    covering global [0, x_max + 100 m] x [0, y_max + 100 m] at RES, as ``nuscenes.utils.map_mask.MapMask`` reads it."""
    labels = ground.labels
    rows, cols = labels.shape
    ox, oy = int(round(ground.origin[0] / RES)), int(round(ground.origin[1] / RES))
    pad = int(100 / RES)  # 100 m beyond the town to the north and east: the devkit crops +-57 m around the ego
    mask = np.zeros((oy + rows + pad, ox + cols + pad), dtype=np.uint8)
    mask[oy:oy + rows, ox:ox + cols] = np.where(np.isin(labels, DRIVABLE_LABELS + (WALKWAY,)), 255, 0)
    return mask[::-1], RES
