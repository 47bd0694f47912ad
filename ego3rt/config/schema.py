"""The run configuration: one frozen dataclass per concern, composed into :class:`Config`.

Sections live beside the code that uses them (``ego3rt/<package>/config.py``); the BEV
and polar grids are derived from :class:`GridConfig` alone, so no grid number is repeated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ego3rt.data.config import DataConfig
from ego3rt.geometry.grid import BevGrid
from ego3rt.model.config import ModelConfig
from ego3rt.train.config import EvalConfig, TrainConfig


@dataclass(frozen=True)
class GridConfig:
    """The BEV range and the two output resolutions (paper: [-48, 48] m, 0.6 m det, 0.2 m seg).

    ours: [-51, 51] m. The devkit scores vehicles up to 50 m from the ego (pedestrians and cycles
    40 m, cones and barriers 30 m); a [-48, 48] m grid cannot detect the vehicles 48-50 m ahead,
    behind or to the sides, which caps the car AP of perfect predictions at ~0.98.
    """

    half_extent: float = 51.0
    det_resolution: float = 0.6
    seg_resolution: float = 0.2

    def __post_init__(self) -> None:
        BevGrid.square(self.half_extent, self.det_resolution)  # raises on a bad grid
        BevGrid.square(self.half_extent, self.seg_resolution)

    @property
    def det(self) -> BevGrid:
        """The grid of the BEV features and detection heatmaps (170 x 170 by default)."""
        return BevGrid.square(self.half_extent, self.det_resolution)

    @property
    def seg(self) -> BevGrid:
        """The grid of the map-segmentation targets and outputs (510 x 510 by default)."""
        return BevGrid.square(self.half_extent, self.seg_resolution)

    @property
    def rho_max(self) -> float:
        """Radius of the outermost ring of eyes: the BEV corners, sqrt(2) * half_extent."""
        return math.sqrt(2) * self.half_extent


@dataclass(frozen=True)
class Config:
    grid: GridConfig = field(default_factory=GridConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        lss, half = self.model.lss, self.grid.half_extent
        if self.model.view_transform == "lss" and lss.depth_max < half:
            raise ValueError(f"model.lss.depth_max: expected the depth range [{lss.depth_min:g}, {lss.depth_max:g}] m "
                             f"to reach the edges of the BEV grid [-{half:g}, {half:g}] m (depth_max >= {half:g}), got {lss.depth_max:g}")
