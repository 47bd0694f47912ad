"""The devkit's map queries, restricted to the records near the patch: the same masks, in time independent of the map's size.

``NuScenesMapExplorer._get_layer_polygon`` / ``_get_layer_line`` intersect the patch with *every*
record of a layer, for every sample: on a real map thousands of shapely intersections per
sample, most of them far away. :func:`spatially_indexed` replaces the two methods on one map's
explorer with copies of the devkit's code that first ask a shapely ``STRtree`` of the records'
geometries which ones have an envelope meeting the patch. A record whose envelope misses the
patch's has an empty intersection, which the devkit skips too, so the geometries returned (in
the devkit's record order), and every mask drawn from them, are the devkit's own (tested against
an unpatched map on many poses).
"""

from __future__ import annotations

import types
from typing import Any

import numpy as np


def _layer_tree(nusc_map: Any, layer_name: str) -> tuple[list[tuple[int, Any]], Any]:
    """[(record number, geometry)] in the devkit's iteration order, and an STRtree over the geometries."""
    import shapely

    api = nusc_map
    items: list[tuple[int, Any]] = []
    for number, record in enumerate(getattr(api, layer_name)):
        if layer_name == "drivable_area":
            items.extend((number, api.extract_polygon(token)) for token in record["polygon_tokens"])
        elif "polygon_token" in record:
            items.append((number, api.extract_polygon(record["polygon_token"])))
        else:
            items.append((number, api.extract_line(record["line_token"])))
    tree = shapely.STRtree([geometry for _, geometry in items])
    return items, tree


def spatially_indexed(nusc_map: Any, layers: tuple[str, ...] = ()) -> Any:
    """``nusc_map`` with its explorer's per-layer queries spatially indexed.

    The trees of ``layers`` are built now (before a pool forks, so that its workers share them),
    those of other layers on first use.
    """
    explorer = nusc_map.explorer
    trees: dict[str, tuple[list[tuple[int, Any]], Any]] = {name: _layer_tree(nusc_map, name) for name in layers}

    def candidates(layer_name: str, patch: Any) -> list[tuple[int, Any]]:
        if layer_name not in trees:
            trees[layer_name] = _layer_tree(nusc_map, layer_name)
        items, tree = trees[layer_name]
        if not items:
            return []
        return [items[i] for i in np.sort(tree.query(patch))]  # envelopes meeting the patch's, in the devkit's order

    def _get_layer_polygon(self: Any, patch_box: tuple, patch_angle: float, layer_name: str) -> list:
        from shapely import affinity
        from shapely.geometry import MultiPolygon

        if layer_name not in self.map_api.non_geometric_polygon_layers:
            raise ValueError('{} is not a polygonal layer'.format(layer_name))
        patch_x, patch_y = patch_box[0], patch_box[1]
        patch = self.get_patch_coord(patch_box, patch_angle)
        polygon_list = []
        for _, polygon in candidates(layer_name, patch):
            if layer_name != "drivable_area" and not polygon.is_valid:  # as the devkit: checked outside drivable_area
                continue
            new_polygon = polygon.intersection(patch)
            if not new_polygon.is_empty:
                new_polygon = affinity.rotate(new_polygon, -patch_angle, origin=(patch_x, patch_y), use_radians=False)
                new_polygon = affinity.affine_transform(new_polygon, [1.0, 0.0, 0.0, 1.0, -patch_x, -patch_y])
                if new_polygon.geom_type == 'Polygon':
                    new_polygon = MultiPolygon([new_polygon])
                polygon_list.append(new_polygon)
        return polygon_list

    def _get_layer_line(self: Any, patch_box: tuple, patch_angle: float, layer_name: str) -> list | None:
        from shapely import affinity

        if layer_name not in self.map_api.non_geometric_line_layers:
            raise ValueError("{} is not a line layer".format(layer_name))
        if layer_name == 'traffic_light':
            return None
        patch_x, patch_y = patch_box[0], patch_box[1]
        patch = self.get_patch_coord(patch_box, patch_angle)
        line_list = []
        for _, line in candidates(layer_name, patch):
            if line.is_empty:  # lines without nodes
                continue
            new_line = line.intersection(patch)
            if not new_line.is_empty:
                new_line = affinity.rotate(new_line, -patch_angle, origin=(patch_x, patch_y), use_radians=False)
                new_line = affinity.affine_transform(new_line, [1.0, 0.0, 0.0, 1.0, -patch_x, -patch_y])
                line_list.append(new_line)
        return line_list

    explorer._get_layer_polygon = types.MethodType(_get_layer_polygon, explorer)
    explorer._get_layer_line = types.MethodType(_get_layer_line, explorer)
    return nusc_map
