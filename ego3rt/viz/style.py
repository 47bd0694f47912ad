"""Headless figures of an exact pixel size, and the colours every picture shares.

Figures are built on matplotlib's Agg canvas directly (no pyplot, no display), so a
picture saved with :func:`save_figure` is exactly ``width_px x height_px`` pixels.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import matplotlib.style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from nuscenes.eval.detection.constants import DETECTION_COLORS

from ego3rt.classes import DETECTION_CLASSES, MAP_CLASSES

DPI = 100

# Class colours of the devkit's own renderings (matplotlib's tab10), indexed by label.
CLASS_COLOURS: tuple[tuple[float, float, float], ...] = tuple(to_rgb(DETECTION_COLORS[name]) for name in DETECTION_CLASSES)

# Map classes, painted in this order (later ones on top), pale enough for boxes to stay visible.
MAP_COLOURS: dict[str, tuple[float, float, float]] = {
    "drivable_area": to_rgb("#a6c8e8"),
    "carpark_area": to_rgb("#f3d49b"),
    "walkway": to_rgb("#b9e0a5"),
    "ped_crossing": to_rgb("#e8a6d9"),
    "divider": to_rgb("#6e6e6e"),
}
MAP_PAINT_ORDER = ("drivable_area", "carpark_area", "walkway", "ped_crossing", "divider")
assert set(MAP_PAINT_ORDER) == set(MAP_CLASSES)

GT_COLOUR = (0.0, 0.0, 0.0)
EGO_COLOUR = (0.2, 0.2, 0.2)


F = TypeVar("F", bound=Callable)


def house_style(render: F) -> F:
    """Run ``render`` under matplotlib's default style, whatever others changed globally
    (the devkit's map API switches every later plot to seaborn-whitegrid on import)."""

    @functools.wraps(render)
    def wrapper(*args, **kwargs):
        with matplotlib.style.context("default"):
            return render(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def class_colour(label: int) -> tuple[float, float, float]:
    """RGB in [0, 1] of detection label ``label`` (an index into DETECTION_CLASSES)."""
    if not 0 <= int(label) < len(CLASS_COLOURS):
        raise ValueError(f"label: expected 0..{len(CLASS_COLOURS) - 1}, got {label}")
    return CLASS_COLOURS[int(label)]


def new_figure(width_px: int, height_px: int) -> Figure:
    """A blank white figure of exactly width_px x height_px pixels on an Agg canvas."""
    if width_px <= 0 or height_px <= 0:
        raise ValueError(f"width_px, height_px: expected positive sizes, got {width_px} x {height_px}")
    figure = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, facecolor="white")
    FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Figure, path: str | Path) -> Path:
    """Write ``figure`` as a PNG of its exact pixel size; creates the parent folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=DPI, facecolor=figure.get_facecolor())
    return path


def figure_pixels(figure: Figure) -> np.ndarray:
    """(H, W, 3) uint8 RGB of the rendered figure (what :func:`save_figure` would write)."""
    canvas = figure.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def composite_map(probabilities: np.ndarray, alpha: float = 0.85) -> np.ndarray:
    """Paint map-class probabilities over white.

    probabilities: (5, H, W) in [0, 1], channels in MAP_CLASSES order.
    returns (H, W, 3) float RGB in [0, 1].
    """
    if probabilities.ndim != 3 or probabilities.shape[0] != len(MAP_CLASSES):
        raise ValueError(f"probabilities: expected ({len(MAP_CLASSES)}, H, W), got {tuple(probabilities.shape)}")
    rgb = np.ones((*probabilities.shape[1:], 3))
    for name in MAP_PAINT_ORDER:
        weight = alpha * np.clip(probabilities[MAP_CLASSES.index(name)], 0.0, 1.0)[..., None]
        rgb = rgb * (1 - weight) + np.asarray(MAP_COLOURS[name]) * weight
    return rgb
