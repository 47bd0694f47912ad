"""A 32-beam 360-degree roof lidar from the same ray caster: points (N, 5) x, y, z, intensity, ring.

Beams span -30.67 .. +10.67 deg of elevation (as nuScenes' HDL-32E); column c looks at
azimuth 2 pi c / A in the lidar frame (from its +x towards +y). Points are in the lidar frame.
"""

from __future__ import annotations

import math

import numpy as np

from ego3rt.synth.ground import LIDAR_INTENSITY
from ego3rt.synth.raycast import GROUND, Boxes, Window, cast
from ego3rt.synth.render import BUILDING, Solids

ELEVATION_DEG = (-30.67, 10.67)
BOX_INTENSITY = np.array([25, 45, 15, 15, 30, 80, 70, 45, 45, 45, 45], dtype=np.float32)  # per surface style (synth.paint)
AZIMUTH_MARGIN = math.radians(3.0)  # the lidar's small tilt bends each column's world azimuth


def lidar_directions(beams: int, azimuths: int) -> np.ndarray:
    """(beams, azimuths, 3) unit directions in the lidar frame."""
    elevation = np.radians(np.linspace(*ELEVATION_DEG, beams))
    azimuth = 2 * np.pi * np.arange(azimuths) / azimuths
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)


def lidar_windows(boxes: Boxes, global_from_lidar: np.ndarray, azimuths: int, max_range: float) -> list[Window | None]:
    """Per box the azimuth columns (all beams) that can see it."""
    origin = global_from_lidar[:3, 3]
    yaw = math.atan2(global_from_lidar[1, 0], global_from_lidar[0, 0])
    step = 2 * np.pi / azimuths
    corners = boxes.corners()[..., :2] - origin[:2]  # k 8 2
    out: list[Window | None] = []
    for k, c in enumerate(corners):
        centre = boxes.centre[k, :2] - origin[:2]
        radius = float(np.linalg.norm(boxes.half[k, :2]))
        if np.linalg.norm(centre) - radius > max_range:
            out.append(None)
            continue
        if np.linalg.norm(centre) < radius + 0.5:
            out.append((slice(None), slice(None)))
            continue
        a_centre = math.atan2(centre[1], centre[0]) - yaw
        delta = np.angle(np.exp(1j * (np.arctan2(c[:, 1], c[:, 0]) - yaw - a_centre)))
        lo = int(np.floor((a_centre + delta.min() - AZIMUTH_MARGIN) / step))
        hi = int(np.ceil((a_centre + delta.max() + AZIMUTH_MARGIN) / step))
        out.append((slice(None), np.arange(lo, hi + 1) % azimuths))
    return out


def scan(solids: Solids, global_from_lidar: np.ndarray, beams: int, azimuths: int, max_range: float,
         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One sweep. Returns points (N, 5) float32 in the lidar frame and hits per agent (num_agents,)."""
    d_lidar = lidar_directions(beams, azimuths)
    dirs = d_lidar @ global_from_lidar[:3, :3].T
    origin = global_from_lidar[:3, 3]
    windows = lidar_windows(solids.boxes, global_from_lidar, azimuths, max_range)
    hits = cast(origin, dirs, solids.boxes, windows, max_t=max_range)
    valid = np.isfinite(hits.t) & (hits.t > 1.0)
    t = hits.t[valid] + rng.normal(0.0, 0.01, int(valid.sum()))
    xyz = d_lidar[valid] * t[:, None]
    index = hits.index[valid]
    cos_incidence = np.abs((hits.normal[valid] * dirs[valid]).sum(-1))
    intensity = np.empty(len(index), dtype=np.float32)
    on_ground = index == GROUND
    if on_ground.any():
        xy = origin[:2] + hits.t[valid][on_ground][:, None] * dirs[valid][on_ground][:, :2]
        intensity[on_ground] = LIDAR_INTENSITY[solids.ground.lookup(xy)]
    boxes = ~on_ground
    style = np.where(boxes, solids.style[np.where(boxes, index, 0)], BUILDING)
    intensity[boxes] = BOX_INTENSITY[style[boxes]]
    intensity = np.clip(intensity * (0.4 + 0.6 * cos_incidence), 0, 255)
    ring = np.broadcast_to(np.arange(beams)[:, None], valid.shape)[valid]
    points = np.concatenate([xyz, intensity[:, None], ring[:, None]], -1).astype(np.float32)
    agent_hits = index[(index >= 0) & (index < solids.num_agents)]
    return points, np.bincount(agent_hits, minlength=solids.num_agents)[: solids.num_agents]
