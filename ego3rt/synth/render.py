"""Camera images by casting one ray per pixel centre, and the instance-id buffer beside them.

Pixel (u, v) (column, row) casts the ray through its centre (u + 0.5, v + 0.5), in the pixel
convention of :mod:`ego3rt.geometry`; the ray's direction in the camera frame is
K^-1 [u + 0.5, v + 0.5, 1]. Surfaces: the ground (colour and texture by map layer, markings),
the agents' boxes (a colour per instance, details by class and face, :mod:`ego3rt.synth.paint`;
shading by face normal), the buildings (facades with windows) and the sky; a little haze and
sensor noise on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ego3rt.synth.ground import Ground
from ego3rt.synth.paint import BUILDING, paint_agents, paint_buildings
from ego3rt.synth.raycast import GROUND, Boxes, Hits, Window, cast
from ego3rt.synth.shadows import SHADE, in_agent_shadows


@dataclass(frozen=True)
class Solids:
    """Everything rays can hit at one instant: agents' boxes first (indices 0..num_agents-1), then buildings."""

    boxes: Boxes
    colour: np.ndarray  # (K, 3) float32
    style: np.ndarray  # (K,) int: surface styles of ego3rt.synth.paint
    num_agents: int
    ground: Ground
    sun: np.ndarray  # (3,) unit vector towards the sun
    building_shadows: np.ndarray | None = None  # (rows, cols) bool on the ground raster's cells
    agent_shadows: tuple[np.ndarray, ...] = ()  # per agent its ground shadow polygon (P, 2)
    state: np.ndarray | None = None  # (K,) int light states of ego3rt.synth.paint (None: all OFF)

    def __post_init__(self) -> None:
        if self.state is None:
            object.__setattr__(self, "state", np.zeros(len(self.style), dtype=np.int64))


def camera_rays(intrinsic: np.ndarray, global_from_cam: np.ndarray, size_wh: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """origin (3,) and unit directions (H, W, 3) float32 in the global frame of every pixel centre."""
    w, h = size_wh
    (fx, skew, cx), (_, fy, cy) = intrinsic[0], intrinsic[1]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64) + 0.5, np.arange(h, dtype=np.float64) + 0.5)
    y = (v - cy) / fy  # K^-1 [u, v, 1] for K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]
    x = (u - cx - skew * y) / fx
    d_cam = np.stack([x, y, np.ones_like(x)], -1)  # h w 3
    d = d_cam @ global_from_cam[:3, :3].T
    return global_from_cam[:3, 3].copy(), (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


NEAR = 0.05  # m: boxes are clipped to z > NEAR in front of a camera to find their pixel rectangle
_EDGES = np.array([(a, a | bit) for a in range(8) for bit in (1, 2, 4) if not a & bit])  # the 12 edges of Boxes.corners()


def camera_windows(boxes: Boxes, intrinsic: np.ndarray, cam_from_global: np.ndarray, size_wh: tuple[int, int],
                   max_distance: float = np.inf) -> list[Window | None]:
    """Per box the pixel rectangle its projected corners span (all pixels if it reaches behind the camera)."""
    w, h = size_wh
    corners = boxes.corners() @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]  # k 8 3
    out: list[Window | None] = []
    for c in corners:
        z = c[:, 2]
        if (z <= NEAR).all() or np.linalg.norm(c, axis=-1).min() > max_distance:
            out.append(None)
            continue
        if (z <= NEAR).any():  # keep the corners in front and where the edges cross the near plane
            a, b = c[_EDGES[:, 0]], c[_EDGES[:, 1]]
            crossing = (a[:, 2] - NEAR) * (b[:, 2] - NEAR) < 0
            f = (NEAR - a[crossing, 2]) / (b[crossing, 2] - a[crossing, 2])
            c = np.concatenate([c[z > NEAR], a[crossing] + f[:, None] * (b[crossing] - a[crossing])])
            z = np.maximum(c[:, 2], NEAR)
        uv = c[:, :2] / z[:, None] @ intrinsic[:2, :2].T + intrinsic[:2, 2]
        u0, v0 = np.floor(uv.min(0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(0)).astype(int) + 1
        u0, u1, v0, v1 = max(u0, 0), min(u1, w), max(v0, 0), min(v1, h)
        out.append((slice(v0, v1), slice(u0, u1)) if u0 < u1 and v0 < v1 else None)
    return out


def _sky(dirs: np.ndarray) -> np.ndarray:
    up = np.sqrt(np.clip(dirs[..., 2:3], 0.0, 1.0)).astype(np.float32)
    horizon, zenith = np.array([0.78, 0.84, 0.90], np.float32), np.array([0.32, 0.52, 0.85], np.float32)
    return horizon + (zenith - horizon) * up


def _box_colours(solids: Solids, k: np.ndarray, local: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) colours of P box hits and (P,) bool lamps (k: (P,) box indices; local: (P, 3) box-frame
    hit points; normal: (P, 3) world normals): agents painted by :func:`ego3rt.synth.paint.paint_agents`,
    buildings with windows."""
    colour = solids.colour[k]
    style = solids.style[k]
    half = solids.boxes.half[k].astype(np.float32)
    building = style == BUILDING
    out = np.empty_like(colour)
    lamps = np.zeros(len(k), dtype=bool)
    agent = ~building
    rel = local[agent] / np.maximum(half[agent], 1e-6)  # p 3 in [-1, 1]
    out[agent], lamps[agent] = paint_agents(colour[agent], style[agent], solids.state[k[agent]], rel)
    out[building] = paint_buildings(colour[building], local[building], half[building], normal[building])
    return out, lamps


def shade(solids: Solids, origin: np.ndarray, dirs: np.ndarray, hits: Hits) -> np.ndarray:
    """RGB float32 (R, C, 3) in [0, 1] of every ray's hit."""
    sky = _sky(dirs)
    rgb = sky.copy()
    ground = hits.index == GROUND
    if ground.any():
        t = hits.t[ground]
        xy = origin[:2] + t[:, None] * dirs[ground][:, :2]
        light = np.full(len(xy), 0.45 + 0.55 * solids.sun[2], dtype=np.float32)
        shadow = in_agent_shadows(xy, solids.agent_shadows)
        if solids.building_shadows is not None:
            shadow |= solids.ground.lookup_mask(xy, solids.building_shadows)
        light[shadow] *= SHADE
        rgb[ground] = solids.ground.colour(xy)[0] * light[:, None]
    box = hits.index >= 0
    if box.any():
        normal = hits.normal[box]
        light = 0.45 + 0.55 * np.clip(normal @ solids.sun.astype(np.float32), 0.0, 1.0)
        colour, lamps = _box_colours(solids, hits.index[box], hits.local[box], normal)
        light[lamps] = 1.0  # lamps shine whatever the sun does
        rgb[box] = colour * light[:, None]
    hit = ground | box
    haze = (1.0 - np.exp(-hits.t[hit] / 400.0)).astype(np.float32)[:, None]
    rgb[hit] = rgb[hit] * (1 - haze) + sky[hit] * haze
    return rgb


def render_camera(solids: Solids, intrinsic: np.ndarray, global_from_cam: np.ndarray, size_wh: tuple[int, int],
                  rng: np.random.Generator, noise: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One camera image.

    intrinsic: (3, 3); global_from_cam: (4, 4) (OpenCV camera axes); size_wh: (W, H).
    returns rgb (H, W, 3) uint8, ids (H, W) int32 (the agent each pixel shows, -1 for none),
    coverage (num_agents,) the pixels each agent would cover without occluders.
    """
    origin, dirs = camera_rays(intrinsic, global_from_cam, size_wh)
    cam_from_global = np.eye(4)
    cam_from_global[:3, :3] = global_from_cam[:3, :3].T
    cam_from_global[:3, 3] = -global_from_cam[:3, :3].T @ global_from_cam[:3, 3]
    hits = cast(origin, dirs, solids.boxes, camera_windows(solids.boxes, intrinsic, cam_from_global, size_wh))
    rgb = shade(solids, origin, dirs, hits)
    if noise > 0:
        rgb = rgb + np.float32(noise) * rng.standard_normal(rgb.shape, dtype=np.float32)
    ids = np.where((hits.index >= 0) & (hits.index < solids.num_agents), hits.index, -1).astype(np.int32)
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8), ids, hits.coverage[: solids.num_agents]
