"""A trained model's heads reading a mirrored BEV, their outputs mapped back to the unmirrored frame.

The BEV mirrors of training (:mod:`ego3rt.train.augment`, the authors' scheme) flip the BEV features
while the images stay as they are. Whether the heads have learned to read such a BEV is measured by
running the view transform once, the BEV encoder and heads on the mirrored BEV, and mapping their
outputs back (``benchmarks/bench_mirrors.py`` scores each pass with the devkit):

- mirror "x" (x -> -x, the columns of a BEV tensor): the sub-cell offset dx becomes 1 - dx, yaw
  becomes pi - yaw (sin kept, cos negated), vx becomes -vx;
- mirror "y" (y -> -y, the rows): the same for dy, sin yaw and vy;
- heatmaps, heights, sizes, attributes and the map logits are only flipped back.

On a grid symmetric about the ego (x_min = -x_max, y_min = -y_max) a metric mirror is a flip of the
cells; :class:`MirroredPass` refuses other grids. Channel names: ``ego3rt.postprocess.box_coder``.
"""

from __future__ import annotations

from dataclasses import replace

from torch import Tensor, nn

from ego3rt.geometry.grid import BevGrid

# mirror -> the BEV tensor dims it flips ([..., iy, ix]: x along the last dim, y along the one before)
MIRROR_DIMS = {"none": (), "x": (-1,), "y": (-2,)}


def check_symmetric(grid: BevGrid, name: str) -> None:
    """ValueError unless ``grid`` is symmetric about the ego, as a mirror by cell flips needs."""
    if abs(grid.x_min + grid.x_max) > 1e-9 or abs(grid.y_min + grid.y_max) > 1e-9:
        raise ValueError(f"{name}: expected a grid symmetric about the ego (x_min = -x_max, y_min = -y_max) "
                         f"to mirror it, got x [{grid.x_min}, {grid.x_max}], y [{grid.y_min}, {grid.y_max}]")


def unmirror_task(task: dict[str, Tensor], mirror: str) -> dict[str, Tensor]:
    """One task group's head outputs (B, c, H, W) read from a BEV mirrored by ``mirror`` -> the same in the
    unmirrored frame. Needs reg (dx, dy), rot (sin, cos) and vel (vx, vy); other maps are only flipped."""
    dims = MIRROR_DIMS[mirror]
    out = {name: x.flip(dims) if dims else x for name, x in task.items()}
    if mirror == "none":
        return out
    axis = 0 if mirror == "x" else 1  # reg and vel: the mirrored component
    reg, rot, vel = out["reg"].clone(), out["rot"].clone(), out["vel"].clone()
    reg[:, axis] = 1.0 - reg[:, axis]
    vel[:, axis] = -vel[:, axis]
    rot[:, 1 - axis] = -rot[:, 1 - axis]  # x: cos (yaw -> pi - yaw); y: sin (yaw -> -yaw)
    out.update(reg=reg, rot=rot, vel=vel)
    return out


class MirroredPass(nn.Module):
    """An :class:`ego3rt.model.ego3rt.Ego3RT` whose det and seg outputs come from its heads reading the
    BEV mirrored by ``mirror`` ("none", "x" or "y"), mapped back; the same call and output as the model."""

    def __init__(self, model: nn.Module, mirror: str) -> None:
        super().__init__()
        if mirror not in MIRROR_DIMS:
            raise ValueError(f"mirror: expected one of {', '.join(MIRROR_DIMS)}, got {mirror!r}")
        check_symmetric(model.det_grid, "grid.det")
        check_symmetric(model.seg_grid, "grid.seg")
        self.model, self.mirror = model, mirror

    def forward(self, images: Tensor, cameras, bev_from_aug: Tensor | None = None, check: bool = True):
        if bev_from_aug is not None:
            raise ValueError("MirroredPass: expected bev_from_aug None (it mirrors an unaugmented BEV)")
        out = self.model(images, cameras, check=check)
        if self.mirror == "none":
            return out
        dims = MIRROR_DIMS[self.mirror]
        encoded = self.model.bev_encoder(out.bev.flip(dims))  # b c h w
        det = []
        if self.model.det_head is not None:
            det = [unmirror_task({k: v.float() for k, v in task.items()}, self.mirror) for task in self.model.det_head(encoded)]
        seg = self.model.seg_head(encoded).float().flip(dims) if self.model.seg_head is not None else None
        return replace(out, det=det, seg=seg)
