"""BEV map targets from the nuScenes map expansion, rasterised with the devkit on an ego3rt grid.

Orientation: ``NuScenesMap.get_map_mask`` with ``patch_angle = ego yaw (degrees)`` returns
masks whose columns run along ego +x (forward) and rows along ego +y (left), which is the
``[iy, ix]`` order of :mod:`ego3rt.geometry`; no flip or transpose is needed.

Half a cell: the devkit draws with OpenCV, whose pixel j is centred on the integer canvas
coordinate j, i.e. at ``x_min + j * res`` of the patch. ego3rt cells are centred at
``x_min + (j + 0.5) * res``. We therefore centre the patch half a cell forward and left of the
grid centre (:func:`map_patch`), so that every devkit pixel centre is an ego3rt cell centre.

Dividers: the devkit's ``mask_for_lines`` iterates a MultiLineString directly, which shapely 2
forbids, so a divider clipped into several pieces by the patch crashes ``get_map_mask``. We
take the clipped divider geometry from the devkit (``get_map_geom``), split every
MultiLineString into its LineStrings (``shapely.get_parts``, nothing is dropped) and draw each
piece with the devkit's own ``mask_for_lines``, in the devkit's canvas transform.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely import affinity

from ego3rt.classes import MAP_CLASSES, MAP_LAYERS
from ego3rt.geometry.grid import BevGrid

POLYGON_CLASSES = tuple(c for c in MAP_CLASSES if c != "divider")
DIVIDER_LAYERS = MAP_LAYERS["divider"]


def map_patch(global_from_bev: np.ndarray, grid: BevGrid) -> tuple[tuple[float, float, float, float], float]:
    """The devkit patch of a BEV grid: ((x_centre, y_centre, height, width) global metres, angle degrees).

    global_from_bev: (4, 4) the LIDAR_TOP key frame's ego pose. The angle is the pose's yaw
    (rotation about global +z); pitch and roll are ignored, as the map is flat.
    """
    rotation = np.asarray(global_from_bev, dtype=np.float64)[:3, :3]
    yaw = math.atan2(rotation[1, 0], rotation[0, 0])
    # Grid centre, moved half a cell along +x and +y of the BEV frame (see the module docstring).
    cx = 0.5 * (grid.x_min + grid.x_max) + 0.5 * grid.resolution
    cy = 0.5 * (grid.y_min + grid.y_max) + 0.5 * grid.resolution
    c, s = math.cos(yaw), math.sin(yaw)
    gx = global_from_bev[0, 3] + c * cx - s * cy
    gy = global_from_bev[1, 3] + s * cx + c * cy
    height, width = grid.y_max - grid.y_min, grid.x_max - grid.x_min
    return (float(gx), float(gy), float(height), float(width)), math.degrees(yaw)


def divider_mask(nusc_map, patch_box: tuple[float, float, float, float], patch_angle: float, canvas_hw: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8: road and lane dividers in the patch, every clipped piece drawn."""
    from nuscenes.map_expansion.map_api import NuScenesMapExplorer

    _, _, patch_h, patch_w = patch_box
    canvas_h, canvas_w = canvas_hw
    mask = np.zeros(canvas_hw, np.uint8)
    for _, lines in nusc_map.explorer.get_map_geom(patch_box, patch_angle, list(DIVIDER_LAYERS)):
        for line in lines:  # patch-local metres, centred on the patch, already rotated by -patch_angle
            line = affinity.affine_transform(line, [1.0, 0.0, 0.0, 1.0, patch_w / 2.0, patch_h / 2.0])
            line = affinity.scale(line, xfact=canvas_w / patch_w, yfact=canvas_h / patch_h, origin=(0, 0))
            for piece in shapely.get_parts(line):
                if piece.geom_type == "LineString" and not piece.is_empty:
                    mask = NuScenesMapExplorer.mask_for_lines(piece, mask)
    return mask


def map_targets(nusc_map, global_from_bev: np.ndarray, grid: BevGrid) -> np.ndarray:
    """(len(MAP_CLASSES), H, W) uint8 in {0, 1}, indexed [class, iy, ix] on ``grid`` (MAP_CLASSES order).

    global_from_bev: (4, 4) float64, the ego pose of the sample's LIDAR_TOP key frame.
    """
    patch_box, angle = map_patch(global_from_bev, grid)
    canvas = grid.shape
    polygon_layers = [MAP_LAYERS[c][0] for c in POLYGON_CLASSES]
    polygons = nusc_map.get_map_mask(patch_box, angle, polygon_layers, canvas_size=canvas)  # 4 h w
    by_class = dict(zip(POLYGON_CLASSES, polygons))
    by_class["divider"] = divider_mask(nusc_map, patch_box, angle, canvas)
    return np.stack([by_class[c] for c in MAP_CLASSES]).astype(np.uint8).clip(0, 1)
