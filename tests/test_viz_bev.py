"""BEV pictures: sizes, not blank, and known boxes / map cells land at the expected pixel (+x up, +y left)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from matplotlib.image import imread

from ego3rt.classes import MAP_CLASSES
from ego3rt.geometry.grid import BevGrid
from ego3rt.viz.bev import draw_bev_boxes, draw_map, render_bev, setup_bev_axes
from ego3rt.viz.style import MAP_COLOURS, class_colour, figure_pixels, new_figure

GRID = BevGrid.square(20.0, 0.5)


def expected_pixel(ax, figure_size: tuple[int, int], x: float, y: float) -> tuple[float, float]:
    """(row, col) of BEV point (x, y) from the axes' box alone: x grows up, y grows to the left."""
    width, height = figure_size
    box = ax.get_position()
    col = (box.x0 + (GRID.y_max - y) / (GRID.y_max - GRID.y_min) * box.width) * width
    row = (1 - (box.y0 + (x - GRID.x_min) / (GRID.x_max - GRID.x_min) * box.height)) * height
    return row, col


def centroid_of_colour(pixels: np.ndarray, rgb: np.ndarray, tol: float = 12) -> tuple[float, float, int]:
    close = np.abs(pixels.astype(float) - rgb * 255).max(-1) < tol
    rows, cols = np.nonzero(close)
    return rows.mean(), cols.mean(), int(close.sum())


@pytest.mark.parametrize("x, y", [(12.0, 6.0), (-8.0, 10.0), (5.0, -14.0)])
def test_known_box_lands_at_expected_pixel(x: float, y: float) -> None:
    figure = new_figure(400, 400)
    ax = figure.add_axes((0.1, 0.1, 0.8, 0.8))
    setup_bev_axes(ax, GRID)
    box = torch.tensor([[x, y, 0.0, 4.0, 2.0, 1.5, 0.3, 0.0, 0.0]])
    draw_bev_boxes(ax, box, torch.tensor([2]))
    pixels = figure_pixels(figure)
    fill = 0.65 * np.ones(3) + 0.35 * np.asarray(class_colour(2))  # the translucent fill over white
    row, col, count = centroid_of_colour(pixels, fill)
    assert count > 20
    want_row, want_col = expected_pixel(ax, (400, 400), x, y)
    assert abs(row - want_row) < 1.5 and abs(col - want_col) < 1.5


def test_heading_line_points_forward_up() -> None:
    """A yaw-0 box's heading line runs from the centre towards +x, i.e. upwards in the picture."""
    figure = new_figure(400, 400)
    ax = figure.add_axes((0.1, 0.1, 0.8, 0.8))
    setup_bev_axes(ax, GRID)
    draw_bev_boxes(ax, torch.tensor([[0.0, 0.0, 0.0, 8.0, 0.4, 1.0, 0.0]]), torch.tensor([0]))
    line = ax.lines[-1].get_xydata()  # (horizontal = y, vertical = x)
    np.testing.assert_allclose(line, [[0.0, 0.0], [0.0, 4.0]], atol=1e-6)


def test_map_cell_lands_at_expected_pixel() -> None:
    """A map cell at [iy, ix] shows at the BEV point of its centre (the raster is not transposed wrongly)."""
    probabilities = np.zeros((len(MAP_CLASSES), *GRID.shape))
    iy, ix = 60, 20  # centre x = -20 + 20.5 * 0.5 = -9.75 (behind), y = -20 + 60.5 * 0.5 = 10.25 (left)
    probabilities[MAP_CLASSES.index("drivable_area"), iy - 2:iy + 3, ix - 2:ix + 3] = 1.0
    figure = new_figure(400, 400)
    ax = figure.add_axes((0.1, 0.1, 0.8, 0.8))
    draw_map(ax, probabilities, GRID)
    pixels = figure_pixels(figure)
    paint = 0.15 * np.ones(3) + 0.85 * np.asarray(MAP_COLOURS["drivable_area"])
    row, col, count = centroid_of_colour(pixels, paint, tol=6)
    assert count > 20
    x, y = GRID.metric_from_pixel(torch.tensor([ix + 0.5, iy + 0.5])).tolist()
    want_row, want_col = expected_pixel(ax, (400, 400), x, y)
    assert want_col < 200 and want_row > 200  # left of and below the centre: +y left, -x down
    assert abs(row - want_row) < 1.5 and abs(col - want_col) < 1.5


def test_render_bev_writes_picture(tmp_path) -> None:
    seg = BevGrid.square(20.0, 0.25)
    probabilities = torch.zeros(len(MAP_CLASSES), *seg.shape)
    probabilities[0, :, 60:100] = 0.9
    boxes = torch.tensor([[10.0, 3.0, 0.0, 4.0, 2.0, 1.5, 0.5, 0.0, 0.0], [-6.0, -5.0, 0.0, 0.8, 0.8, 1.8, 0.0, 0.0, 0.0]])
    path = render_bev(tmp_path / "bev.png", GRID, map_probabilities=probabilities, map_grid=seg, boxes=boxes,
                      labels=torch.tensor([0, 5]), gt_boxes=boxes + 0.3, gt_labels=torch.tensor([0, 5]), size_px=(640, 480))
    image = imread(path)
    assert image.shape[:2] == (480, 640)
    assert image[..., :3].std() > 0.05  # not blank
    # Both classes' fills are present.
    for label in (0, 5):
        fill = 0.65 + 0.35 * np.asarray(class_colour(label))
        assert (np.abs(image[..., :3] - fill).max(-1) < 0.05).sum() > 5
