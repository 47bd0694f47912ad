"""How well each task group's head reads the box code where it is trained: errors at the objects' centre cells.

    python -m ego3rt.eval.box_codes --checkpoint RUN --data DIR [--split SPLIT] [--within 20] [--out codes.json]

CenterPoint trains a box's code (offset, height, size, heading, velocity) at the cell of its centre
only. For every box of the split whose centre lies on the detection grid (the training targets of
:mod:`ego3rt.train.targets`, the evaluation's image geometry, no augmentation, ``eval.precision``),
this reads the head's code at that cell and compares it with the box's, per task group:

* ``yaw``: the mean heading error (rad, in [0, pi]), and ``yaw_constant`` the least mean error any
  single heading reaches on the same boxes (of 360 tried). A head whose ``yaw`` is not below
  ``yaw_constant`` has learned no heading, only where its class tends to point;
* ``axis``: the heading error with front and back taken as one (in [0, pi/2]);
* ``velocity`` (m/s, L2, the boxes with a velocity) and ``velocity_zero``, the error of predicting 0;
* ``offset``: the centre's sub-cell offset error (cells, L2);
* ``peak``: the share of centre cells that are the 3x3 maximum of the group's heatmap (decoding reads
  a box at each peak, so a peak one cell off decodes the neighbour cell's code).

``--within R`` keeps the boxes whose centre is within R metres of the ego.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from ego3rt.classes import TASK_GROUPS
from ego3rt.errors import UserError
from ego3rt.postprocess import box_coder
from ego3rt.train.loss_config import group_name

HEADINGS = 360
SIN, COS, VX, VY = 6, 7, 8, 9


def heading_error(pred: Tensor, target: Tensor) -> Tensor:
    """|wrapped difference| (rad, in [0, pi]) of two headings of the same shape."""
    return (pred - target + math.pi).remainder(2 * math.pi).sub(math.pi).abs()


def group_errors(code: Tensor, target: Tensor, valid: Tensor, peak: Tensor) -> dict:
    """code, target (K, 10) head and box codes at K centre cells; valid (K, 10) finite targets; peak (K,) bool."""
    yaw_pred, yaw = torch.atan2(code[:, SIN], code[:, COS]), torch.atan2(target[:, SIN], target[:, COS])
    err = heading_error(yaw_pred, yaw)
    headings = torch.linspace(-math.pi, math.pi, HEADINGS + 1, dtype=yaw.dtype)[:-1]
    constant = heading_error(headings[:, None], yaw[None]).mean(1).min()
    has_v = valid[:, VX] & valid[:, VY]
    v_err = (code[has_v, VX:VY + 1] - target[has_v, VX:VY + 1]).norm(dim=-1)
    return {"boxes": len(code), "yaw": float(err.mean()), "yaw_constant": float(constant),
            "axis": float(torch.minimum(err, math.pi - err).mean()),
            "velocity": float(v_err.mean()) if has_v.any() else None,
            "velocity_zero": float(target[has_v, VX:VY + 1].norm(dim=-1).mean()) if has_v.any() else None,
            "offset": float((code[:, :2] - target[:, :2]).norm(dim=-1).mean()), "peak": float(peak.float().mean())}


@torch.no_grad()
def box_code_errors(model, cfg, split: str, within: float = math.inf, batch_size: int = 2) -> dict[str, dict]:
    """One row of :func:`group_errors` per task group with boxes, for ``model`` (eval mode) on ``split``."""
    from ego3rt.data.batch import collate
    from ego3rt.data.dataset import NuScenesDataset
    from ego3rt.precision import autocast, autocast_dtype
    from ego3rt.train.targets import build_targets

    dataset = NuScenesDataset(cfg, split, train=False)
    device = next(model.parameters()).device
    dtype = autocast_dtype(cfg.eval.precision, device, "eval.precision")
    grid = cfg.grid.det
    width = grid.shape[1]
    kept: list[list[tuple[Tensor, ...]]] = [[] for _ in TASK_GROUPS]
    for start in range(0, len(dataset), batch_size):
        batch = collate([dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]).to(device)
        with autocast(device, dtype):
            out = model(batch.images, batch.cameras)
        targets = build_targets(batch.boxes, batch.labels, grid, cfg.train.loss)
        for t, (head, target) in enumerate(zip(out.det, targets)):
            code = box_coder.gather_cells(box_coder.code_maps(head).float(), target.index)  # b k 10
            heat = head["heatmap"].float().sigmoid().amax(1, keepdim=True)  # b 1 h w
            peak = box_coder.gather_cells(heat, target.index)[..., 0] >= box_coder.gather_cells(
                F.max_pool2d(heat, 3, 1, 1), target.index)[..., 0]  # b k
            cells = torch.stack([target.index % width, target.index // width], -1).float() + target.code[..., :2]
            near = grid.metric_from_pixel(cells).norm(dim=-1) < within
            mine = target.centre & target.mask & near
            if mine.any():
                kept[t].append(tuple(x[mine].cpu() for x in (code, target.code, target.code_valid, peak)))
    return {group_name(group): group_errors(*(torch.cat(x) for x in zip(*parts)))
            for group, parts in zip(TASK_GROUPS, kept) if parts}


def format_rows(rows: dict[str, dict]) -> str:
    def num(value):
        return "-" if value is None else f"{value:.3f}"

    lines = [f"{'task group':<28}{'boxes':>6}{'yaw':>8}{'const':>8}{'axis':>8}{'vel':>8}{'zero':>8}{'offset':>8}{'peak':>7}"]
    for name, r in rows.items():
        lines.append(f"{name:<28}{r['boxes']:>6}{num(r['yaw']):>8}{num(r['yaw_constant']):>8}{num(r['axis']):>8}"
                     f"{num(r['velocity']):>8}{num(r['velocity_zero']):>8}{num(r['offset']):>8}{r['peak']:>7.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from ego3rt.eval.probe_cli import probe_parser, run_probe

    parser = probe_parser("python -m ego3rt.eval.box_codes", __doc__, "checkpoint or run directory of a model with a detection head",
                          "nuScenes-format data root")
    parser.add_argument("--within", type=float, default=math.inf, help="only boxes within this many metres of the ego")
    args = parser.parse_args(argv)

    def check() -> None:
        if not args.within > 0:
            raise UserError(f"--within: expected a positive distance in metres, got {args.within}")

    def probe(model, cfg, state, split: str) -> dict:
        if model.det_head is None:
            raise UserError(f"--checkpoint {state['path']}: its model has no detection head (model.det_head is false)")
        rows = box_code_errors(model, cfg, split, args.within)
        if not rows:
            raise UserError(f"--split {split}: no box of its samples has its centre on the detection grid"
                            + (f" within {args.within:g} m" if math.isfinite(args.within) else ""))
        print(f"Box codes at the objects' centre cells, {split} ({args.data}); yaw, const, axis in rad, vel, zero in m/s, offset in cells")
        print(format_rows(rows))
        return {"split": split, "within_m": args.within if math.isfinite(args.within) else None, "groups": rows}

    return run_probe(args, probe, check)


if __name__ == "__main__":
    raise SystemExit(main())
