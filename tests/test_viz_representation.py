"""The 3D-representation picture: PCA against a numpy reference, orientation of both panels, picture size."""

from __future__ import annotations

import math

import numpy as np
import torch
from matplotlib.image import imread

from ego3rt.geometry.grid import BevGrid, PolarGrid
from ego3rt.viz.representation import channel_mean, draw_polar_image, pca_basis, pca_colours, render_representation
from ego3rt.viz.bev import draw_bev_image
from ego3rt.viz.style import figure_pixels, new_figure

POLAR = PolarGrid(rings=8, rays=32, rho_max=math.sqrt(2) * 16.0, height=0.8)
BEV = BevGrid.square(16.0, 1.0)


def test_pca_basis_matches_numpy_eigenvectors() -> None:
    torch.manual_seed(0)
    mixing = torch.randn(6, 6)
    features = (torch.randn(500, 6) * torch.tensor([5.0, 3.0, 2.0, 0.5, 0.2, 0.1])) @ mixing  # p c
    mean, basis = pca_basis(features.T.reshape(6, 20, 25))
    values, vectors = np.linalg.eigh(np.cov(features.double().numpy().T))
    reference = vectors[:, ::-1][:, :3]  # largest variance first
    np.testing.assert_allclose(np.abs((basis.numpy() * reference).sum(0)), 1.0, atol=1e-6)
    np.testing.assert_allclose(mean.numpy(), features.double().mean(0).numpy(), atol=1e-9)
    rgb, lo, hi = pca_colours(features.T, mean, basis)
    assert rgb.shape == (500, 3) and float(rgb.min()) == 0.0 and float(rgb.max()) == 1.0


def left_bright_features() -> torch.Tensor:
    """(4, R, S) features whose channel mean is 1 on rays pointing left (theta near +90 deg), else 0."""
    theta = POLAR.angles()
    left = ((theta - math.pi / 2).abs() < math.radians(30)).float()  # s
    return left[None, None, :].expand(4, POLAR.rings, POLAR.rays).clone()


def test_left_pointing_eyes_show_left_in_both_panels() -> None:
    features = left_bright_features()
    mean = channel_mean(features)
    figure = new_figure(600, 300)
    ax_polar = figure.add_axes((0.05, 0.1, 0.4, 0.8))
    draw_polar_image(ax_polar, mean.numpy(), POLAR, "mean", cmap="gray", vmin=0, vmax=1)
    from ego3rt.geometry.grid import polar_to_bev

    bev = channel_mean(polar_to_bev(features[None], POLAR, BEV)[0])
    ax_bev = figure.add_axes((0.55, 0.1, 0.4, 0.8))
    draw_bev_image(ax_bev, bev.numpy(), BEV, cmap="gray", vmin=0, vmax=1)
    pixels = figure_pixels(figure).astype(float).mean(-1)
    # Polar panel: the bright columns sit at theta = 90 deg of the 0..360 deg width.
    box = ax_polar.get_position()
    x0, x1 = round(box.x0 * 600) + 2, round(box.x1 * 600) - 2
    cols = x0 + np.nonzero(pixels[150, x0:x1] > 200)[0]
    centre_deg = (cols.mean() / 600 - box.x0) / box.width * 360 - math.degrees(POLAR.ray_spacing) / 2
    assert abs(centre_deg - 90) < 8
    # BEV panel (+y left): the bright wedge is left of the ego (left half), at mid height (x ~ 0).
    box = ax_bev.get_position()
    left = pixels[30:270, round((box.x0 + 0.05 * box.width) * 600):round((box.x0 + 0.45 * box.width) * 600)]
    right = pixels[30:270, round((box.x0 + 0.55 * box.width) * 600):round((box.x0 + 0.95 * box.width) * 600)]
    assert left.mean() > 60 and right.mean() < 5


def test_render_representation_writes_picture(tmp_path) -> None:
    torch.manual_seed(0)
    features = left_bright_features() + 0.1 * torch.randn(4, POLAR.rings, POLAR.rays)
    boxes = torch.tensor([[5.0, 5.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    path = render_representation(tmp_path / "rep.png", features, POLAR, BEV, gt_boxes=boxes, size_px=(800, 600))
    image = imread(path)
    assert image.shape[:2] == (600, 800) and image[..., :3].std() > 0.1
    only_mean = render_representation(tmp_path / "mean.png", features, POLAR, BEV, pca=False, size_px=(800, 300))
    assert imread(only_mean).shape[:2] == (300, 800)
