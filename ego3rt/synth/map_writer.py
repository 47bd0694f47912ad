"""The town as a nuScenes map expansion file (``maps/expansion/<location>.json``, version "1.3").

Every layer the devkit loads is present. Polygons are the town's rectangles; each road or lane
divider is one straight two-node line (so ``get_map_mask`` never clips one into pieces).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from ego3rt.synth.ground import divider_lines
from ego3rt.synth.town import CROSSING_GAP, Rect, Town

CANVAS_EDGE = {
    "singapore-onenorth": [1585.6, 2025.0],
    "singapore-hollandvillage": [2808.3, 2922.9],
    "singapore-queenstown": [3228.6, 3687.1],
    "boston-seaport": [2979.5, 2118.1],
}


class _MapBuilder:
    def __init__(self, salt: str) -> None:
        self.salt = salt
        self.count = 0
        self.layers: dict[str, list[dict[str, Any]]] = {name: [] for name in (
            "polygon", "line", "node", "drivable_area", "road_segment", "road_block", "lane", "ped_crossing",
            "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider", "traffic_light", "lane_connector")}

    def token(self) -> str:
        self.count += 1
        return hashlib.md5(f"{self.salt}/map/{self.count}".encode()).hexdigest()

    def node(self, x: float, y: float) -> str:
        token = self.token()
        self.layers["node"].append({"token": token, "x": round(float(x), 4), "y": round(float(y), 4)})
        return token

    def polygon(self, rect: Rect) -> str:
        x0, y0, x1, y1 = rect
        nodes = [self.node(x, y) for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        token = self.token()
        self.layers["polygon"].append({"token": token, "exterior_node_tokens": nodes, "holes": []})
        return token

    def line(self, p0: np.ndarray, p1: np.ndarray) -> str:
        token = self.token()
        self.layers["line"].append({"token": token, "node_tokens": [self.node(*p0), self.node(*p1)]})
        return token

    def record(self, layer: str, **fields: Any) -> str:
        token = self.token()
        self.layers[layer].append({"token": token, **fields})
        return token


def map_expansion(town: Town, location: str, salt: str) -> dict[str, Any]:
    """The map expansion JSON object of ``town``."""
    m = _MapBuilder(salt)
    road_polys = [m.polygon(road.rect()) for road in town.roads] + [m.polygon(r) for r in town.carparks]
    drivable = m.record("drivable_area", polygon_tokens=road_polys)
    for rect in town.intersections:
        m.record("road_segment", polygon_token=m.polygon(rect), is_intersection=True, drivable_area_token=drivable)
    for seg in town.segments:
        road = town.roads[seg.road]
        segment = m.record("road_segment", polygon_token=m.polygon(town.segment_rect(seg)), is_intersection=False,
                           drivable_area_token=drivable)
        for direction in (1, -1):
            side = np.sign(road.lane_offset(direction, 0))
            half = sorted((road.centre, road.centre + side * road.half_width))
            m.record("road_block", polygon_token=m.polygon(road.rect_between(seg.s0, seg.s1, *half)),
                     from_edge_line_token=None, to_edge_line_token=None, road_segment_token=segment)
            for lane in range(road.lanes):
                off = road.lane_offset(direction, lane)
                m.record("lane", polygon_token=m.polygon(road.rect_between(seg.s0, seg.s1, road.centre + off - 1.75, road.centre + off + 1.75)),
                         lane_type="CAR", from_edge_line_token=None, to_edge_line_token=None,
                         left_lane_divider_segments=[], right_lane_divider_segments=[])
    for rect, axis in town.crossings:
        crossing = m.record("ped_crossing", polygon_token=m.polygon(rect), road_segment_token=None)
        x0, y0, x1, y1 = rect  # a 0.5 m stop line just before the crossing, across the whole road
        stop = (x0, y0 - CROSSING_GAP, x1, y0) if axis == 1 else (x0 - CROSSING_GAP, y0, x0, y1)
        m.record("stop_line", polygon_token=m.polygon(stop), stop_line_type="PED_CROSSING",
                 ped_crossing_tokens=[crossing], traffic_light_tokens=[], road_block_token=None)
    for rect in town.walkways:
        m.record("walkway", polygon_token=m.polygon(rect))
    for rect in town.carparks:
        m.record("carpark_area", polygon_token=m.polygon(rect), orientation=0.0, road_block_token=None)
    road_div, lane_div = divider_lines(town)
    for p0, p1 in road_div:
        m.record("road_divider", line_token=m.line(p0, p1), road_segment_token=None)
    for p0, p1 in lane_div:
        m.record("lane_divider", line_token=m.line(p0, p1), lane_divider_segments=[])
    return {"version": "1.3", "canvas_edge": CANVAS_EDGE[location], **m.layers, "arcline_path_3": {}, "connectivity": {}}
