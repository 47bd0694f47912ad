"""Sun shadows on the ground: each box's shadow is the convex hull of its corners projected along
the sun direction onto z = 0. Buildings' shadows are rasterised once per scene (the sun is fixed
per scene) on the ground raster's cells; agents' shadows are tested per sample as polygons."""

from __future__ import annotations

import numpy as np
import shapely
from PIL import Image, ImageDraw

from ego3rt.synth.ground import RES, Ground
from ego3rt.synth.raycast import Boxes

SHADE = 0.55  # ground brightness in shadow


def shadow_polygons(boxes: Boxes, sun: np.ndarray) -> list[np.ndarray]:
    """Per box the (P, 2) exterior of its ground shadow for a sun in direction ``sun`` (3,), z > 0."""
    corners = boxes.corners()  # k 8 3
    ground = corners[..., :2] - corners[..., 2:3] / sun[2] * sun[:2]  # k 8 2
    hulls = shapely.convex_hull(shapely.multipoints(np.concatenate([corners[..., :2], ground], 1)))
    return [np.asarray(shapely.get_coordinates(h)) for h in np.atleast_1d(hulls)]


def building_shadow_raster(ground: Ground, buildings: Boxes, sun: np.ndarray) -> np.ndarray:
    """(rows, cols) bool: the ground cells in the buildings' shadows."""
    rows, cols = ground.labels.shape
    image = Image.new("1", (cols, rows), 0)
    draw = ImageDraw.Draw(image)
    for poly in shadow_polygons(buildings, sun):
        pix = (poly - np.array(ground.origin)) / RES
        draw.polygon([tuple(p) for p in pix], fill=1)
    return np.asarray(image, dtype=bool)


def in_agent_shadows(xy: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """(P,) bool: which ground points xy (P, 2) lie in any of the shadow polygons."""
    out = np.zeros(len(xy), dtype=bool)
    for poly in polygons:
        lo, hi = poly.min(0), poly.max(0)
        near = (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1]) & ~out
        if near.any():
            out[near] = shapely.contains_xy(shapely.Polygon(poly), xy[near, 0], xy[near, 1])
    return out
