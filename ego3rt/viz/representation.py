"""The 3D representation itself: the imaginary eyes' features on their polar grid and in BEV.

Two colourings of the C-dimensional eye features:

- channel mean: one number per eye, shown with a colour map (for features whose channel mean is ~0
  everywhere, e.g. straight out of a LayerNorm, the mean of their absolute values, and the
  title says so);
- PCA: the first three principal components of the features (over all eyes of the sample),
  each min-max scaled to [0, 1] and shown as RGB. The BEV panel projects the resampled
  features on the same components, so both panels share one colour scale.

The polar panel has the ray angle (theta, degrees from +x towards +y) along its width and the
ring radius (rho, metres) up its height; the BEV panel uses the driving view of
:mod:`ego3rt.viz.bev` (+x up, +y left) with the ground-truth boxes outlined.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.axes import Axes
from torch import Tensor

from ego3rt.geometry.grid import BevGrid, PolarGrid, polar_to_bev
from ego3rt.viz.bev import draw_bev_boxes, draw_bev_image, draw_ego
from ego3rt.viz.style import house_style, new_figure, save_figure


def channel_mean(features: Tensor) -> Tensor:
    """(C, ...) -> (...) mean over channels."""
    return features.mean(dim=0)


def pca_basis(features: Tensor, components: int = 3) -> tuple[Tensor, Tensor]:
    """Principal axes of C-dim features over all positions.

    features: (C, ...). returns mean (C,) and basis (C, components), columns ordered by variance.
    """
    x = features.detach().double().flatten(1).T  # p c
    if x.shape[1] < components:
        raise ValueError(f"features: expected at least {components} channels for PCA, got {x.shape[1]}")
    mean = x.mean(0)
    _, _, v = torch.linalg.svd(x - mean, full_matrices=False)  # v: c c, rows are principal axes
    basis = v[:components].T
    # Fix each axis' sign so that the largest loading is positive (the colouring is deterministic).
    signs = torch.sign(basis.gather(0, basis.abs().argmax(0, keepdim=True)))
    return mean, basis * torch.where(signs == 0, torch.ones_like(signs), signs)


def pca_colours(features: Tensor, mean: Tensor, basis: Tensor, lo: Tensor | None = None,
                hi: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Project (C, ...) features on ``basis`` and scale each component to [0, 1].

    returns rgb (..., 3) and the per-component range (lo, hi) used (pass them on to colour other features alike).
    """
    x = features.detach().double().movedim(0, -1)  # ... c
    scores = (x - mean) @ basis  # ... 3
    flat = scores.reshape(-1, basis.shape[1])
    lo = flat.amin(0) if lo is None else lo
    hi = flat.amax(0) if hi is None else hi
    rgb = ((scores - lo) / (hi - lo).clamp(min=1e-12)).clamp(0, 1)
    return rgb.float(), lo, hi


def draw_polar_image(ax: Axes, image: np.ndarray, polar_grid: PolarGrid, title: str, **imshow_kwargs) -> None:
    """Show (R, S[, 3]) indexed [ring, ray]: rays along the width (theta), rings up the height (rho)."""
    half_ring, half_ray = polar_grid.ring_spacing / 2, math.degrees(polar_grid.ray_spacing) / 2
    last_ray = math.degrees(polar_grid.ray_spacing * (polar_grid.rays - 1))
    ax.imshow(image, origin="lower", aspect="auto", interpolation="nearest",
              extent=(-half_ray, last_ray + half_ray, polar_grid.ring_spacing - half_ring, polar_grid.rho_max + half_ring),
              **imshow_kwargs)
    ax.set_xlabel("ray angle theta (deg, from +x towards +y)")
    ax.set_ylabel("ring radius rho (m)")
    ax.set_title(title, fontsize=9)


@house_style
def render_representation(path: str | Path, polar: Tensor, polar_grid: PolarGrid | None, bev_grid: BevGrid, *,
                          gt_boxes: Tensor | None = None, pca: bool = True, size_px: tuple[int, int] | None = None,
                          bev: Tensor | None = None) -> Path:
    """Write the eyes of one sample: channel mean (and PCA colouring), on their grid and resampled to BEV.

    polar: (C, R, S) eye features of one sample; gt_boxes: (K, 9) in the BEV frame.
    bev: (C, H, W) the features on ``bev_grid`` (default: :func:`polar_to_bev` of ``polar``); pass the
    model's own resampling for eyes that are not on a polar grid (``polar_grid=None``).
    """
    if polar.ndim != 3 or (polar_grid is not None and tuple(polar.shape[1:]) != polar_grid.shape):
        expected = "(C, R, S)" if polar_grid is None else f"(C, {polar_grid.rings}, {polar_grid.rays})"
        raise ValueError(f"polar: expected {expected}, got {tuple(polar.shape)}")
    polar = polar.detach().float().cpu()
    if bev is None:
        if polar_grid is None:
            raise ValueError("bev: required when polar_grid is None")
        bev = polar_to_bev(polar[None], polar_grid, bev_grid)[0]  # c h w
    bev = bev.detach().float().cpu()
    if tuple(bev.shape) != (polar.shape[0], *bev_grid.shape):
        raise ValueError(f"bev: expected ({polar.shape[0]}, {bev_grid.shape[0]}, {bev_grid.shape[1]}), got {tuple(bev.shape)}")
    reach = polar_grid.rho_max if polar_grid is not None else float("inf")
    outside = bev_grid.cell_centres().norm(dim=-1) > reach  # h w: beyond the last ring
    rows = 2 if pca else 1
    figure = new_figure(*(size_px or (1100, 480 * rows)))

    mean_polar, mean_bev, statistic = channel_mean(polar), channel_mean(bev), "channel mean"
    if float(mean_polar.std()) <= 1e-4 * float(polar.std()):  # layer-normalised features: the mean is ~0 everywhere
        mean_polar, mean_bev, statistic = channel_mean(polar.abs()), channel_mean(bev.abs()), "channel mean of |feature|"
    lo, hi = float(mean_polar.min()), float(mean_polar.max())
    panels = [(mean_polar.numpy(), np.ma.masked_array(mean_bev.numpy(), outside.numpy()), statistic,
               dict(cmap="viridis", vmin=lo, vmax=hi))]
    if pca:
        mean, basis = pca_basis(polar)
        rgb_polar, c_lo, c_hi = pca_colours(polar, mean, basis)
        rgb_bev, _, _ = pca_colours(bev, mean, basis, c_lo, c_hi)
        rgb_bev[outside] = 1.0
        panels.append((rgb_polar.numpy(), rgb_bev.numpy(), "PCA (first 3 components as RGB)", {}))

    for r, (image_polar, image_bev, name, kwargs) in enumerate(panels):
        top = 1 - r / rows
        bottom, height = top - 0.86 / rows, 0.76 / rows
        ax_polar = figure.add_axes((0.07, bottom, 0.43, height))
        if polar_grid is not None:
            draw_polar_image(ax_polar, image_polar, polar_grid, f"eyes on the polar grid: {name}", **kwargs)
        else:
            ax_polar.imshow(image_polar, origin="lower", aspect="auto", interpolation="nearest", **kwargs)
            ax_polar.set_xlabel("eye grid axis 2 (column)")
            ax_polar.set_ylabel("eye grid axis 1 (row)")
            ax_polar.set_title(f"eyes on their grid: {name}", fontsize=9)
        ax_bev = figure.add_axes((0.62, bottom, 0.36, height))
        draw_bev_image(ax_bev, image_bev, bev_grid, **kwargs)
        ax_bev.set_title(f"resampled to BEV: {name}", fontsize=9)
        draw_ego(ax_bev, bev_grid, ring_step=20.0)
        if gt_boxes is not None:
            draw_bev_boxes(ax_bev, gt_boxes, ground_truth=True, linewidth=0.8, colour=(1.0, 0.3, 0.3))
        if "cmap" in kwargs:
            figure.colorbar(ax_polar.images[0], cax=figure.add_axes((0.51, bottom, 0.012, height)))
    return save_figure(figure, path)
