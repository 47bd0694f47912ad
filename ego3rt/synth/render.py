"""Camera images by casting one ray per pixel centre, and the instance-id buffer beside them.

Pixel (u, v) (column, row) casts the ray through its centre (u + 0.5, v + 0.5), in the pixel
convention of :mod:`ego3rt.geometry`; the ray's direction in the camera frame is
K^-1 [u + 0.5, v + 0.5, 1]. Surfaces: the ground (colour and texture by map layer, markings),
the agents' boxes (a colour per instance, details by class, shading by face normal), the
buildings (facades with windows) and the sky; a little haze and sensor noise on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ego3rt.synth.ground import Ground
from ego3rt.synth.raycast import GROUND, NOTHING, Boxes, Hits, Window, cast

BUILDING, VEHICLE, PEDESTRIAN, RIDER, CYCLE, CONE, BARRIER = range(7)  # surface styles


@dataclass(frozen=True)
class Solids:
    """Everything rays can hit at one instant: agents' boxes first (indices 0..num_agents-1), then buildings."""

    boxes: Boxes
    colour: np.ndarray  # (K, 3) float32
    style: np.ndarray  # (K,) int
    num_agents: int
    ground: Ground
    sun: np.ndarray  # (3,) unit vector towards the sun


def camera_rays(intrinsic: np.ndarray, global_from_cam: np.ndarray, size_wh: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """origin (3,) and unit directions (H, W, 3) in the global frame of every pixel centre."""
    w, h = size_wh
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    pix = np.stack([u, v, np.ones_like(u)], -1)  # h w 3
    d_cam = pix @ np.linalg.inv(intrinsic).T
    d = d_cam @ global_from_cam[:3, :3].T
    return global_from_cam[:3, 3].copy(), d / np.linalg.norm(d, axis=-1, keepdims=True)


def camera_windows(boxes: Boxes, intrinsic: np.ndarray, cam_from_global: np.ndarray, size_wh: tuple[int, int],
                   max_distance: float = 250.0) -> list[Window | None]:
    """Per box the pixel rectangle its projected corners span (all pixels if it reaches behind the camera)."""
    w, h = size_wh
    corners = boxes.corners() @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]  # k 8 3
    out: list[Window | None] = []
    for c in corners:
        z = c[:, 2]
        if (z <= 0.05).all() or np.linalg.norm(c, axis=-1).min() > max_distance:
            out.append(None)
            continue
        if (z <= 0.05).any():
            out.append((slice(0, h), slice(0, w)))
            continue
        uv = c[:, :2] / z[:, None] @ intrinsic[:2, :2].T + intrinsic[:2, 2]
        u0, v0 = np.floor(uv.min(0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(0)).astype(int) + 1
        u0, u1, v0, v1 = max(u0, 0), min(u1, w), max(v0, 0), min(v1, h)
        out.append((slice(v0, v1), slice(u0, u1)) if u0 < u1 and v0 < v1 else None)
    return out


def _sky(dirs: np.ndarray) -> np.ndarray:
    up = np.clip(dirs[..., 2:3], 0.0, 1.0)
    horizon, zenith = np.array([0.78, 0.84, 0.90]), np.array([0.32, 0.52, 0.85])
    return horizon + (zenith - horizon) * np.sqrt(up)


def _box_details(solids: Solids, hits: Hits, colour: np.ndarray) -> np.ndarray:
    """Glass, wheels, heads, stripes and windows from each hit's box-local position."""
    is_box = hits.index >= 0
    k = np.where(is_box, hits.index, 0)
    style = np.where(is_box, solids.style[k], -1)
    half = solids.boxes.half[k]  # r c 3
    rel = hits.local / np.maximum(half, 1e-6)  # r c 3 in [-1, 1]
    side = np.abs(hits.normal[..., 2]) < 0.5
    glass = (style == VEHICLE) & side & (rel[..., 2] > 0.25) & (rel[..., 2] < 0.8)
    wheel = (style == VEHICLE) & side & (rel[..., 2] < -0.55) & (np.abs(np.abs(rel[..., 0]) - 0.6) < 0.2)
    colour = np.where(glass[..., None], np.array([0.12, 0.15, 0.19]), colour)
    colour = np.where(wheel[..., None], np.array([0.05, 0.05, 0.05]), colour)
    person = (style == PEDESTRIAN) | (style == RIDER)
    colour = np.where((person & (rel[..., 2] > 0.75))[..., None], np.array([0.80, 0.62, 0.50]), colour)
    colour = np.where(((style == PEDESTRIAN) & (rel[..., 2] < -0.1))[..., None], np.array([0.15, 0.15, 0.18]), colour)
    colour = np.where(((style == CYCLE) | (style == RIDER))[..., None] & (rel[..., 2] < -0.3)[..., None], np.array([0.08, 0.08, 0.08]), colour)
    stripe = ((style == CONE) & (np.abs(rel[..., 2] - 0.2) < 0.15)) | ((style == BARRIER) & (np.floor(rel[..., 1] * 3) % 2 == 0))
    colour = np.where(stripe[..., None], np.array([0.90, 0.10, 0.08]), colour)
    facade_u = np.where(np.abs(hits.normal[..., 0]) > 0.5, hits.local[..., 1], hits.local[..., 0])
    z = hits.local[..., 2] + half[..., 2]
    window = (style == BUILDING) & side & (z > 2.0) & (facade_u % 3.2 > 1.0) & (facade_u % 3.2 < 2.4) & (z % 3.4 > 1.1) & (z % 3.4 < 2.5)
    return np.where(window[..., None], np.array([0.20, 0.26, 0.32]), colour)


def shade(solids: Solids, origin: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
    """RGB float (R, C, 3) in [0, 1] of every ray's hit."""
    is_box = hits.index >= 0
    k = np.where(is_box, hits.index, 0)
    colour = np.where(is_box[..., None], solids.colour[k], 0.0)
    colour = _box_details(solids, hits, colour)
    is_ground = hits.index == GROUND
    if is_ground.any():
        xy = origin[:2] + hits.t[is_ground][:, None] * dirs[is_ground][:, :2]
        colour[is_ground] = solids.ground.colour(xy)[0]
    light = 0.45 + 0.55 * np.clip(hits.normal @ solids.sun, 0.0, 1.0)
    light = np.where(is_ground, 0.45 + 0.55 * solids.sun[2], light)
    rgb = colour * light[..., None]
    haze = 1.0 - np.exp(-np.where(np.isfinite(hits.t), hits.t, 0.0) / 400.0)
    rgb = rgb * (1 - haze[..., None]) + _sky(dirs) * haze[..., None]
    return np.where((hits.index == NOTHING)[..., None], _sky(dirs), rgb)


def render_camera(solids: Solids, intrinsic: np.ndarray, global_from_cam: np.ndarray, size_wh: tuple[int, int],
                  rng: np.random.Generator, noise: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One camera image.

    intrinsic: (3, 3); global_from_cam: (4, 4) (OpenCV camera axes); size_wh: (W, H).
    returns rgb (H, W, 3) uint8, ids (H, W) int32 (the agent each pixel shows, -1 for none),
    coverage (num_agents,) the pixels each agent would cover without occluders.
    """
    origin, dirs = camera_rays(intrinsic, global_from_cam, size_wh)
    cam_from_global = np.linalg.inv(global_from_cam)
    hits = cast(origin, dirs, solids.boxes, camera_windows(solids.boxes, intrinsic, cam_from_global, size_wh))
    rgb = shade(solids, origin, dirs, hits)
    if noise > 0:
        rgb = rgb + rng.normal(0.0, noise, rgb.shape)
    ids = np.where((hits.index >= 0) & (hits.index < solids.num_agents), hits.index, -1).astype(np.int32)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8), ids, hits.coverage[: solids.num_agents]
