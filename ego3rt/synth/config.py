"""Settings of the synthetic world (``ego3rt synth``), loaded from ``ego3rt/configs/synth/*.yaml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

# nuscenes.utils.splits: the scenes of the built-in mini_train / mini_val splits.
MINI_TRAIN = ("scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094", "scene-1100")
MINI_VAL = ("scene-0103", "scene-0916")
MAP_LOCATIONS = ("singapore-onenorth", "singapore-hollandvillage", "singapore-queenstown", "boston-seaport")


@dataclass(frozen=True)
class SynthConfig:
    """One synthetic nuScenes-format dataset.

    scenes x samples_per_scene key frames at 2 Hz; the last ``val_scenes`` scenes form the
    ``val_split``, the others the ``train_split`` (both written to ``<version>/splits.json``).
    ``image_size`` is (W, H); the rig's intrinsics are scaled to it. ``rig`` is a rig JSON path
    or "" for the bundled nuScenes n008 rig. ``blocks`` is the town's (columns, rows) of blocks.
    Traffic drives on the right, whatever ``map_location`` says. ``scene_names: mini`` names the
    scenes after the devkit's hard-coded mini_train / mini_val lists (at most 8 + 2 scenes, with a
    version ending in "mini"), so that the built-in ``mini_train`` / ``mini_val`` splits work too.
    """

    scenes: int = 2
    samples_per_scene: int = 4
    image_size: tuple[int, int] = (200, 112)
    seed: int = 0
    rig: str = ""
    version: str = "v1.0-synth"
    map_location: str = "boston-seaport"
    train_split: str = "synth_train"
    val_split: str = "synth_val"
    val_scenes: int = 1
    scene_names: Literal["synth", "mini"] = "synth"
    blocks: tuple[int, int] = (3, 3)
    agent_density: float = 1.0
    lidar_beams: int = 32
    lidar_azimuth_steps: int = 1084
    lidar_max_range: float = 70.0
    image_noise: float = 0.012
    jpeg_quality: int = 92
    workers: int = 1  # processes writing scenes in parallel (forked; the bytes do not depend on it)

    def __post_init__(self) -> None:
        positive = ("scenes", "samples_per_scene", "lidar_beams", "lidar_azimuth_steps", "jpeg_quality", "workers")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {self.seed}")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ValueError(f"image_size: expected (W, H) of at least 8 pixels each, got {self.image_size}")
        if not 0 <= self.val_scenes < self.scenes:
            raise ValueError(f"val_scenes: expected 0 .. scenes - 1 (= {self.scenes - 1}), got {self.val_scenes}")
        if min(self.blocks) < 2:
            raise ValueError(f"blocks: expected at least (2, 2) town blocks, got {self.blocks}")
        if self.map_location not in MAP_LOCATIONS:
            raise ValueError(f"map_location: expected one of {', '.join(MAP_LOCATIONS)}, got {self.map_location!r}")
        if not self.version or "/" in self.version:
            raise ValueError(f"version: expected a folder name such as 'v1.0-synth', got {self.version!r}")
        if self.train_split == self.val_split:
            raise ValueError("train_split, val_split: expected two different split names")
        if self.scene_names == "mini":
            if not self.version.endswith("mini"):
                raise ValueError(f"version: expected a name ending in 'mini' (e.g. v1.0-mini) with scene_names: mini, got {self.version!r}")
            if self.scenes - self.val_scenes > len(MINI_TRAIN) or self.val_scenes > len(MINI_VAL):
                raise ValueError(f"scenes, val_scenes: scene_names: mini allows at most {len(MINI_TRAIN)} train and {len(MINI_VAL)} val scenes")
        if self.agent_density <= 0 or self.lidar_max_range <= 0 or self.image_noise < 0:
            raise ValueError("agent_density, lidar_max_range: expected > 0; image_noise: expected >= 0")
        if self.jpeg_quality > 100:
            raise ValueError(f"jpeg_quality: expected 1 .. 100, got {self.jpeg_quality}")

    def scene_name(self, index: int) -> str:
        """Name of scene ``index``: synth-0000, ... or the devkit's mini scene names."""
        if self.scene_names == "mini":
            train = self.scenes - self.val_scenes
            return MINI_TRAIN[index] if index < train else MINI_VAL[index - train]
        return f"synth-{index:04d}"

    @property
    def split_scene_indices(self) -> dict[str, list[int]]:
        """split name -> indices of its scenes."""
        n_train = self.scenes - self.val_scenes
        return {self.train_split: list(range(n_train)), self.val_split: list(range(n_train, self.scenes))}


def load_synth_config(preset: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> SynthConfig:
    """SynthConfig from a preset name (``tiny``, ``demo``) or YAML path, plus dotted ``key=value`` overrides."""
    from ego3rt.config import load_config

    return load_config(SynthConfig, preset, overrides, folder="synth")
