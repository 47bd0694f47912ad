"""Dataset statistics: where objects lie in BEV over a split (the paper's appendix heat map) and per-class counts.

Object centres are taken in each sample's BEV frame (the ego at its LIDAR_TOP key frame),
exactly as the evaluation measures distances, and only annotations that map to one of the
ten detection classes count (the devkit's ``category_to_detection_name``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.colors import LogNorm
from matplotlib.ticker import FormatStrFormatter, NullFormatter
from torch import Tensor

from ego3rt.classes import CLASS_INDEX, DETECTION_CLASSES
from ego3rt.geometry.grid import BevGrid
from ego3rt.geometry.nuscenes_poses import global_from_bev
from ego3rt.geometry.transforms import rigid_inverse, transform_points
from ego3rt.viz.bev import draw_bev_image, draw_ego
from ego3rt.viz.style import CLASS_COLOURS, house_style, new_figure, save_figure


def object_locations(nusc: Any, sample_tokens: list[str]) -> tuple[Tensor, Tensor]:
    """Centres of the annotated objects of ``sample_tokens`` in their samples' BEV frames.

    nusc: a devkit ``NuScenes``. returns xy (M, 2) float64 metres and labels (M,) int64 class indices.
    """
    from nuscenes.eval.detection.utils import category_to_detection_name

    xy, labels = [], []
    for token in sample_tokens:
        sample = nusc.get("sample", token)
        lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        bev_from_global = rigid_inverse(global_from_bev(nusc.get("ego_pose", lidar["ego_pose_token"])))
        centres, names = [], []
        for ann_token in sample["anns"]:
            ann = nusc.get("sample_annotation", ann_token)
            name = category_to_detection_name(ann["category_name"])
            if name is not None:
                centres.append(ann["translation"])
                names.append(CLASS_INDEX[name])
        if centres:
            xy.append(transform_points(bev_from_global, torch.tensor(centres, dtype=torch.float64))[:, :2])
            labels.append(torch.tensor(names, dtype=torch.int64))
    if not xy:
        return torch.zeros(0, 2, dtype=torch.float64), torch.zeros(0, dtype=torch.int64)
    return torch.cat(xy), torch.cat(labels)


def location_heatmap(xy: Tensor, grid: BevGrid) -> Tensor:
    """(M, 2) metric (x, y) -> (H, W) counts per BEV cell, indexed [iy, ix]; points outside the grid are dropped."""
    if xy.ndim != 2 or xy.shape[-1] != 2:
        raise ValueError(f"xy: expected (M, 2), got {tuple(xy.shape)}")
    h, w = grid.shape
    inside = grid.contains(xy)
    cells = grid.pixel_from_metric(xy[inside]).floor().long()  # m 2 (col, row)
    cells[:, 0].clamp_(0, w - 1)
    cells[:, 1].clamp_(0, h - 1)
    flat = cells[:, 1] * w + cells[:, 0]
    return torch.bincount(flat, minlength=h * w).reshape(h, w)


def class_counts(labels: Tensor) -> dict[str, int]:
    """(M,) class indices -> {class name: count} for every detection class, in devkit order."""
    counts = torch.bincount(labels.long(), minlength=len(DETECTION_CLASSES))
    return {name: int(counts[i]) for i, name in enumerate(DETECTION_CLASSES)}


@house_style
def render_stats(path: str | Path, heatmap: Tensor, counts: dict[str, int], grid: BevGrid, title: str = "objects",
                 size_px: tuple[int, int] = (1100, 500)) -> Path:
    """Write the heat map of object centres (log colour, driving view) beside the per-class counts.

    heatmap: (H, W) counts on ``grid``; counts: {class name: number}.
    """
    figure = new_figure(*size_px)
    ax_heat = figure.add_axes((0.06, 0.1, 0.42, 0.8))
    values = heatmap.detach().cpu().double().numpy()
    masked = np.ma.masked_less_equal(values, 0)
    vmax = max(float(values.max()), 1.0)
    draw_bev_image(ax_heat, masked, grid, cmap="inferno", norm=LogNorm(vmin=1.0, vmax=max(vmax, 1.0 + 1e-6)))
    ax_heat.set_facecolor((0.92, 0.92, 0.92))
    draw_ego(ax_heat, grid, ring_step=10.0)
    total = int(values.sum())
    ax_heat.set_title(f"{title}: object centres per {grid.resolution:g} m cell ({total} objects, log colour)", fontsize=9)
    bar = figure.colorbar(ax_heat.images[0], ax=ax_heat, fraction=0.04, pad=0.02, label="objects per cell")
    bar.ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    bar.ax.yaxis.set_minor_formatter(NullFormatter())

    ax_bar = figure.add_axes((0.71, 0.1, 0.26, 0.8))
    names = list(counts)
    colours = [CLASS_COLOURS[DETECTION_CLASSES.index(n)] if n in DETECTION_CLASSES else (0.5, 0.5, 0.5) for n in names]
    positions = np.arange(len(names))
    ax_bar.barh(positions, [counts[n] for n in names], color=colours)
    ax_bar.set_yticks(positions, names, fontsize=8)
    ax_bar.invert_yaxis()
    for y, n in zip(positions, names):
        ax_bar.text(counts[n], y, f" {counts[n]}", va="center", fontsize=7)
    ax_bar.set_xlim(0, 1.18 * max([*counts.values(), 1]))  # room for the numbers
    ax_bar.set_xlabel("annotations")
    ax_bar.set_title(f"{title}: per-class counts", fontsize=9)
    return save_figure(figure, path)
