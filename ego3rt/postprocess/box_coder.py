"""CenterPoint box coding: an ego3rt box <-> its centre cell and a 10-number code, as pure functions.

The code of a box whose centre lies in cell (iy, ix) of a :class:`BevGrid` is::

    (dx, dy, z, log l, log w, log h, sin yaw, cos yaw, vx, vy)

with (dx, dy) in [0, 1) the sub-cell offset of the centre in cells: the continuous pixel
position of the centre is (ix + dx, iy + dy) (cell ix spans [ix, ix + 1), see
:meth:`BevGrid.pixel_from_metric`). The head maps hold the same numbers per cell:
``reg`` = (dx, dy), ``height`` = z, ``dim`` = log (l, w, h), ``rot`` = (sin, cos),
``vel`` = (vx, vy). ``decode(*encode(boxes))`` gives the boxes back (yaw wrapped to
(-pi, pi]).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ego3rt.geometry.boxes import BOX_DIM, H, L, VX, VY, YAW, Z
from ego3rt.geometry.grid import BevGrid

CODE_DIM = 10
# head map name -> its channels in the code, in code order
HEAD_CHANNELS = {"reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}


def _check_boxes(boxes: Tensor) -> None:
    if boxes.dim() != 2 or boxes.shape[1] != BOX_DIM:
        raise ValueError(f"boxes: expected (M, {BOX_DIM}), got {tuple(boxes.shape)}")


def centre_cells(boxes: Tensor, grid: BevGrid) -> tuple[Tensor, Tensor]:
    """Cells holding the box centres.

    boxes: (M, 9). returns cells (M, 2) long (ix, iy) and inside (M,) bool (centre in the grid).
    Cells of boxes outside the grid are clamped into it (only meaningful where ``inside``).
    """
    _check_boxes(boxes)
    h, w = grid.shape
    colrow = grid.pixel_from_metric(boxes[:, :2])  # m 2
    cells = torch.floor(colrow).long()
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
    cells = torch.stack([cells[:, 0].clamp(0, w - 1), cells[:, 1].clamp(0, h - 1)], -1)
    return cells, inside


def encode(boxes: Tensor, grid: BevGrid) -> tuple[Tensor, Tensor, Tensor]:
    """Boxes -> (cells (M, 2) long (ix, iy), code (M, 10), inside (M,) bool).

    boxes: (M, 9) in the BEV frame; NaN velocities stay NaN in the code (the loss masks them).
    """
    cells, inside = centre_cells(boxes, grid)
    offset = grid.pixel_from_metric(boxes[:, :2]) - cells.to(boxes.dtype)  # m 2, in [0, 1) where inside
    code = torch.cat(
        [
            offset,
            boxes[:, Z : Z + 1],
            torch.log(boxes[:, L : H + 1]),
            torch.sin(boxes[:, YAW : YAW + 1]),
            torch.cos(boxes[:, YAW : YAW + 1]),
            boxes[:, VX : VY + 1],
        ],
        dim=-1,
    )
    return cells, code, inside


def decode(cells: Tensor, code: Tensor, grid: BevGrid) -> Tensor:
    """(cells (..., 2) (ix, iy), code (..., 10)) -> boxes (..., 9) in the BEV frame."""
    if code.shape[-1] != CODE_DIM or cells.shape[-1] != 2 or cells.shape[:-1] != code.shape[:-1]:
        raise ValueError(f"cells, code: expected (..., 2) and (..., {CODE_DIM}), got {tuple(cells.shape)}, {tuple(code.shape)}")
    xy = grid.metric_from_pixel(cells.to(code.dtype) + code[..., 0:2])
    yaw = torch.atan2(code[..., 6], code[..., 7])
    return torch.cat([xy, code[..., 2:3], torch.exp(code[..., 3:6]), yaw[..., None], code[..., 8:10]], dim=-1)


def code_maps(head: dict[str, Tensor]) -> Tensor:
    """Concatenate a task head's regression maps in code order: -> (B, 10, H, W)."""
    maps = []
    for name, channels in HEAD_CHANNELS.items():
        if name not in head or head[name].dim() != 4 or head[name].shape[1] != channels:
            got = tuple(head[name].shape) if name in head else "missing"
            raise ValueError(f"head['{name}']: expected (B, {channels}, H, W), got {got}")
        maps.append(head[name])
    return torch.cat(maps, dim=1)


def gather_cells(maps: Tensor, flat_index: Tensor) -> Tensor:
    """Read per-cell vectors: maps (B, C, H, W), flat_index (B, K) = iy * W + ix -> (B, K, C)."""
    b, c = maps.shape[:2]
    flat = maps.reshape(b, c, -1)  # b c (h w)
    return torch.gather(flat, 2, flat_index[:, None, :].expand(-1, c, -1)).transpose(1, 2)


def paint_code(cells: Tensor, code: Tensor, grid: BevGrid) -> dict[str, Tensor]:
    """Inverse of reading :func:`code_maps` at ``cells``: head maps (1, C, H, W) holding ``code`` there.

    Used by tests and by anyone who needs ideal head outputs; zeros elsewhere.
    """
    h, w = grid.shape
    dense = code.new_zeros(CODE_DIM, h, w)
    dense[:, cells[:, 1], cells[:, 0]] = code.T
    out, start = {}, 0
    for name, channels in HEAD_CHANNELS.items():
        out[name] = dense[None, start : start + channels]
        start += channels
    return out
