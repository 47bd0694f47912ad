"""Bird's-eye-view pictures: map classes in colour, boxes with headings, ego car and range rings.

Drawn in the usual driving view: +x (forward) points UP and +y (left) points LEFT.
A BEV point (x, y) is plotted at axes coordinates (horizontal = y, vertical = x) with
the horizontal axis inverted::

            +x (forward, up)
                 ^
                 |
    +y (left) <--+-- ego         so the picture's column grows towards -y
                                 and its row grows towards -x.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon
from torch import Tensor

from ego3rt.classes import DETECTION_CLASSES, MAP_CLASSES
from ego3rt.geometry.boxes import box_corners
from ego3rt.geometry.grid import BevGrid
from ego3rt.viz.style import (
    EGO_COLOUR, GT_COLOUR, MAP_COLOURS, class_colour, composite_map, house_style, new_figure, save_figure,
)

FOOTPRINT = [0, 1, 5, 4]  # top-face corners in devkit order: front-left, front-right, back-right, back-left
EGO_SIZE = (4.08, 1.73)  # length, width (m) of the nuScenes Renault Zoe, for the ego marker


def setup_bev_axes(ax: Axes, grid: BevGrid, title: str | None = None) -> None:
    """Limits, aspect and labels of a BEV axes in the driving view (+x up, +y left)."""
    ax.set_xlim(grid.y_max, grid.y_min)  # inverted: +y to the left
    ax.set_ylim(grid.x_min, grid.x_max)  # +x up
    ax.set_aspect("equal")
    ax.set_xlabel("y (m), +y = left  <-")
    ax.set_ylabel("x (m), +x = forward  ^")
    if title:
        ax.set_title(title, fontsize=9)


def draw_bev_image(ax: Axes, image: np.ndarray, grid: BevGrid, **imshow_kwargs) -> None:
    """Show a BEV raster indexed [iy, ix] (rows +y, columns +x) in the driving view.

    image: (H, W) or (H, W, 3) on ``grid``.
    """
    h, w = grid.shape
    if image.shape[:2] != (h, w):
        raise ValueError(f"image: expected ({h}, {w}[, 3]) for the grid, got {tuple(image.shape)}")
    # Transposed, the raster is [ix, iy]: row ix at x, column iy at y; origin="lower" puts x_min at the bottom.
    transposed = np.swapaxes(image, 0, 1)
    ax.imshow(transposed, extent=(grid.y_min, grid.y_max, grid.x_min, grid.x_max), origin="lower",
              interpolation="nearest", **imshow_kwargs)
    setup_bev_axes(ax, grid)


def draw_map(ax: Axes, probabilities: Tensor | np.ndarray, grid: BevGrid, threshold: float | None = None) -> None:
    """Map classes in colour. probabilities: (5, H, W) in [0, 1] (sigmoid of logits, or a 0/1 mask)."""
    p = torch.as_tensor(probabilities).detach().float().cpu().numpy()
    if threshold is not None:
        p = (p >= threshold).astype(np.float64)
    draw_bev_image(ax, composite_map(p), grid)


def draw_bev_boxes(ax: Axes, boxes: Tensor, labels: Tensor | None = None, ground_truth: bool = False,
                   linewidth: float = 1.2, colour: tuple[float, float, float] | None = None) -> None:
    """Box footprints with a heading line from the centre to the front edge.

    boxes: (K, 9 or 7) ego3rt boxes in the BEV frame; labels: (K,) class indices (None: all black).
    Predictions are filled in their class colour; ground truth (``ground_truth=True``) is a black outline.
    ``colour`` overrides the colour of every box.
    """
    boxes = torch.as_tensor(boxes).detach().float().cpu()
    if boxes.ndim != 2 or boxes.shape[-1] not in (7, 9):
        raise ValueError(f"boxes: expected (K, 9) or (K, 7), got {tuple(boxes.shape)}")
    if len(boxes) == 0:
        return
    corners = box_corners(boxes)[:, :, :2].numpy()  # k 8 2 (x, y)
    centres = boxes[:, :2].numpy()
    fixed = colour
    for k in range(len(boxes)):
        colour = fixed or (GT_COLOUR if ground_truth or labels is None else class_colour(int(labels[k])))
        footprint = corners[k, FOOTPRINT][:, ::-1]  # 4 2 as (y, x): the axes' (horizontal, vertical)
        ax.add_patch(Polygon(footprint, closed=True, edgecolor=colour, linewidth=linewidth,
                             facecolor="none" if ground_truth else (*colour, 0.35),
                             linestyle="--" if ground_truth else "-", zorder=4 if ground_truth else 3))
        front = corners[k, [0, 1]].mean(0)
        ax.plot([centres[k, 1], front[1]], [centres[k, 0], front[0]], color=colour, linewidth=linewidth,
                zorder=4 if ground_truth else 3)


def draw_ego(ax: Axes, grid: BevGrid, ring_step: float = 10.0) -> None:
    """The ego car at the origin (heading +x) and range rings every ``ring_step`` metres."""
    length, width = EGO_SIZE
    ego = torch.tensor([[0.0, 0.0, 0.0, length, width, 1.5, 0.0]])
    corners = box_corners(ego)[0, FOOTPRINT, :2].numpy()
    ax.add_patch(Polygon(corners[:, ::-1], closed=True, facecolor=EGO_COLOUR, edgecolor=EGO_COLOUR, zorder=5))
    ax.plot([0, 0], [0, length / 2], color="white", linewidth=1.0, zorder=6)
    reach = max(abs(grid.x_min), abs(grid.x_max), abs(grid.y_min), abs(grid.y_max))
    for radius in np.arange(ring_step, reach + 1e-6, ring_step):
        ax.add_patch(Circle((0, 0), radius, fill=False, edgecolor=(0.4, 0.4, 0.4), linewidth=0.6,
                            linestyle=":", zorder=2))
        ax.text(0, radius, f"{radius:g} m", fontsize=6, color=(0.3, 0.3, 0.3), ha="center", va="bottom", zorder=2)


def bev_legend(ax: Axes, labels: list[int], with_gt: bool, with_map: bool) -> None:
    """Legend entries for the classes present, the ground-truth outline and the map classes."""
    handles = [Patch(facecolor=(*class_colour(i), 0.35), edgecolor=class_colour(i), label=DETECTION_CLASSES[i])
               for i in sorted(set(labels))]
    if with_gt:
        handles.append(Line2D([], [], color=GT_COLOUR, linestyle="--", label="ground truth"))
    if with_map:
        handles += [Patch(color=MAP_COLOURS[name], label=name) for name in MAP_CLASSES]
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)


@house_style
def render_bev(path: str | Path, grid: BevGrid, *, map_probabilities: Tensor | None = None, map_grid: BevGrid | None = None,
               boxes: Tensor | None = None, labels: Tensor | None = None, gt_boxes: Tensor | None = None,
               gt_labels: Tensor | None = None, title: str = "BEV", map_threshold: float | None = None,
               size_px: tuple[int, int] = (900, 700)) -> Path:
    """Write the BEV picture (the paper's qualitative figure) to ``path``.

    map_probabilities: (5, Hs, Ws) in [0, 1] on ``map_grid`` (default ``grid``);
    boxes / gt_boxes: (K, 9) in the BEV frame with labels (K,). size_px: (width, height).
    """
    figure = new_figure(*size_px)
    ax = figure.add_axes((0.08, 0.08, 0.62, 0.84))
    if map_probabilities is not None:
        draw_map(ax, map_probabilities, map_grid or grid, threshold=map_threshold)
    setup_bev_axes(ax, grid, title)
    draw_ego(ax, grid)
    if gt_boxes is not None:
        draw_bev_boxes(ax, gt_boxes, gt_labels, ground_truth=True)
    if boxes is not None:
        draw_bev_boxes(ax, boxes, labels)
    present = [] if labels is None else [int(i) for i in torch.as_tensor(labels).flatten()]
    bev_legend(ax, present, with_gt=gt_boxes is not None, with_map=map_probabilities is not None)
    return save_figure(figure, path)
