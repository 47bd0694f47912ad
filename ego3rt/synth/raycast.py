"""Vectorised ray casting against the ground plane z = 0 and oriented boxes; nearest hit wins.

Rays come as a 2-D grid (rows, cols) sharing one origin (a camera's pixels, a lidar's beams x
azimuths). Each box is tested only on a window of that grid (the caller's cull: the box's
projected rectangle in an image, its azimuth range for a lidar), one numpy slab test per box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GROUND, NOTHING = -2, -1  # hit indices that are not boxes
Window = tuple[slice, "slice | np.ndarray"]


@dataclass(frozen=True)
class Boxes:
    """K oriented boxes: centre (K, 3), half extents (K, 3) along the box axes, world_from_box (K, 3, 3)."""

    centre: np.ndarray
    half: np.ndarray
    rotation: np.ndarray

    @staticmethod
    def from_boxes(boxes: np.ndarray) -> "Boxes":
        """From (K, 7) (x, y, z, l, w, h, yaw) boxes (yaw about +z)."""
        c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
        rot = np.zeros((len(boxes), 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        return Boxes(boxes[:, :3].astype(np.float64), boxes[:, 3:6].astype(np.float64) / 2, rot)

    def __len__(self) -> int:
        return len(self.centre)

    def corners(self) -> np.ndarray:
        """(K, 8, 3) world corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = signs[None] * self.half[:, None]  # k 8 3
        return local @ self.rotation.transpose(0, 2, 1) + self.centre[:, None]


@dataclass
class Hits:
    """Per ray: distance t (inf: nothing), index (box k, GROUND or NOTHING), world normal, box-local hit point."""

    t: np.ndarray  # (R, C)
    index: np.ndarray  # (R, C) int64
    normal: np.ndarray  # (R, C, 3)
    local: np.ndarray  # (R, C, 3) hit point in its box's frame (zeros elsewhere)
    coverage: np.ndarray  # (K,) rays hitting each box, occluded or not


def cast(origin: np.ndarray, dirs: np.ndarray, boxes: Boxes, windows: list[Window | None], max_t: float = np.inf) -> Hits:
    """Nearest hits of rays origin + t dirs (t > 0) with the ground and the boxes.

    origin: (3,); dirs: (R, C, 3) unit directions; windows: per box the part of the ray grid to
    test, or None to skip the box.
    """
    rows, cols = dirs.shape[:2]
    dirs = dirs.astype(np.float32)
    dz = dirs[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dz < -1e-9, np.float32(-origin[2]) / dz, np.float32(np.inf))
    t_ground = np.where(t_ground <= max_t, t_ground, np.float32(np.inf)).astype(np.float32)
    hits = Hits(
        t=t_ground,
        index=np.where(np.isfinite(t_ground), GROUND, NOTHING).astype(np.int64),
        normal=np.broadcast_to(np.array([0.0, 0.0, 1.0], dtype=np.float32), (rows, cols, 3)).copy(),
        local=np.zeros((rows, cols, 3), dtype=np.float32),
        coverage=np.zeros(len(boxes), dtype=np.int64),
    )
    all_rows, all_cols = np.arange(rows), np.arange(cols)
    for k, window in enumerate(windows):
        if window is None:
            continue
        r_idx, c_idx = window
        d = dirs[r_idx][:, c_idx]  # n m 3
        rot = boxes.rotation[k].astype(np.float32)
        o_local = ((origin - boxes.centre[k]) @ boxes.rotation[k]).astype(np.float32)  # 3
        t_enter = t_exit = None
        d_local, near = [], []
        for j in range(3):  # slab test, one box axis at a time (n m arrays, no small trailing axis)
            dj = d[..., 0] * rot[0, j] + d[..., 1] * rot[1, j] + d[..., 2] * rot[2, j]
            dj = np.where(np.abs(dj) < 1e-12, np.float32(1e-12), dj)
            inv = np.float32(1.0) / dj
            t1 = (-boxes.half[k, j] - o_local[j]) * inv
            t2 = (boxes.half[k, j] - o_local[j]) * inv
            t_n, t_f = np.minimum(t1, t2), np.maximum(t1, t2)
            t_enter = t_n if t_enter is None else np.maximum(t_enter, t_n)
            t_exit = t_f if t_exit is None else np.minimum(t_exit, t_f)
            d_local.append(dj)
            near.append(t_n)
        hit = (t_enter <= t_exit) & (t_enter > 1e-6) & (t_enter <= max_t)
        hits.coverage[k] = int(np.count_nonzero(hit))
        closer = hit & (t_enter < hits.t[r_idx][:, c_idx])
        if not closer.any():
            continue
        rr, cc = np.nonzero(closer)
        r_abs, c_abs = all_rows[r_idx][rr], all_cols[c_idx][cc]
        t_sel = t_enter[rr, cc]
        near_sel = np.stack([n[rr, cc] for n in near], -1)  # p 3
        d_sel = np.stack([dl[rr, cc] for dl in d_local], -1)  # p 3
        axis = near_sel.argmax(-1)  # p: the face entered
        sign = -np.sign(np.take_along_axis(d_sel, axis[:, None], -1)[:, 0])
        hits.t[r_abs, c_abs] = t_sel
        hits.index[r_abs, c_abs] = k
        hits.normal[r_abs, c_abs] = rot[:, axis].T * sign[:, None]
        hits.local[r_abs, c_abs] = o_local + t_sel[:, None] * d_sel
    return hits
