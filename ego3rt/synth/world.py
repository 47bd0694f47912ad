"""The deterministic world of a SynthConfig: town, ground raster, scenes, sensor poses and timing.

Every random draw comes from its own ``numpy.random.default_rng([seed, stream, ...])``, so any
scene, image or sweep can be rebuilt alone (the tests re-render single cameras this way).
Agents are frozen at their sample's LIDAR_TOP time, when their annotations are taken; each
camera sees them from the ego pose at its own timestamp (rig offsets), as the devkit projects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ego3rt.geometry.rig_file import RigSpec, SensorCalibration, load_rig
from ego3rt.synth.agents import Agents
from ego3rt.synth.config import SynthConfig
from ego3rt.synth.ground import Ground, build_ground
from ego3rt.synth.raycast import Boxes
from ego3rt.synth.shadows import building_shadow_raster, shadow_polygons
from ego3rt.synth.paint import (BARRIER, BRAKING, BUILDING, CAR, CONE, CONSTRUCTION, CYCLE, DRIVING, OFF, PARKED,
                                PEDESTRIAN, RIDER, TRAILER, TRUCK, BUS)
from ego3rt.synth.render import Solids
from ego3rt.synth.town import Town, build_town
from ego3rt.synth.traffic import KEY_FRAME_PERIOD, SceneSpec, build_scene
from ego3rt.classes import ATTRIBUTE_INDEX, DETECTION_CLASSES

FIRST_TIMESTAMP_US = 1533151603547590  # 2018-08-01, like nuScenes' n008 logs
SCENE_SPACING_US = 100_000_000
STREAM_TOWN, STREAM_GROUND, STREAM_SCENE, STREAM_IMAGE, STREAM_LIDAR, STREAM_SKY = range(6)


def rng_for(cfg: SynthConfig, *stream: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, *stream])


def transform(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """(4, 4) global_from_ego of a pose on the ground."""
    out = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:3, 3] = [x, y, z]
    return out


def calibration_matrix(cal: SensorCalibration) -> np.ndarray:
    """(4, 4) float64 ego_from_sensor (cached: worker processes then need no torch)."""
    key = (cal.translation, cal.rotation)
    if key not in _CALIBRATIONS:
        _CALIBRATIONS[key] = cal.ego_from_sensor().numpy()
    return _CALIBRATIONS[key]


_CALIBRATIONS: dict[tuple, np.ndarray] = {}


STYLE_OF_CLASS = {"car": CAR, "truck": TRUCK, "bus": BUS, "trailer": TRAILER, "construction_vehicle": CONSTRUCTION,
                  "pedestrian": PEDESTRIAN, "traffic_cone": CONE, "barrier": BARRIER}
# light state of an attribute: tail lights dim when parked, on when moving, braking when stopped
STATE_OF_ATTRIBUTE = {"vehicle.moving": DRIVING, "vehicle.stopped": BRAKING, "vehicle.parked": PARKED,
                      "cycle.with_rider": DRIVING, "cycle.without_rider": PARKED}


def _styles(agents: Agents) -> tuple[np.ndarray, np.ndarray]:
    """(M,) surface styles and (M,) light states of the agents (ego3rt.synth.paint)."""
    with_rider = ATTRIBUTE_INDEX["cycle.with_rider"]
    names = {i: name for name, i in ATTRIBUTE_INDEX.items()}
    styles, states = [], []
    for name, attr in zip(agents.class_names(), agents.attribute):
        if name in ("bicycle", "motorcycle"):
            styles.append(RIDER if attr == with_rider else CYCLE)
        else:
            styles.append(STYLE_OF_CLASS[name])
        states.append(STATE_OF_ATTRIBUTE.get(names.get(int(attr), ""), OFF))
    return np.array(styles, dtype=np.int64), np.array(states, dtype=np.int64)


@dataclass
class SynthWorld:
    cfg: SynthConfig
    _shadow_cache: tuple[int, np.ndarray] | None = field(default=None, repr=False)

    @cached_property
    def rig(self) -> RigSpec:
        return load_rig(self.cfg.rig or None).resized(*self.cfg.image_size)

    @cached_property
    def town(self) -> Town:
        return build_town(rng_for(self.cfg, STREAM_TOWN), self.cfg.blocks)

    @cached_property
    def ground(self) -> Ground:
        return build_ground(self.town, rng_for(self.cfg, STREAM_GROUND))

    @cached_property
    def building_colours(self) -> np.ndarray:
        rng = rng_for(self.cfg, STREAM_TOWN, 1)
        tone = rng.uniform(0.45, 0.8, (len(self.town.buildings), 1))
        tint = rng.normal(0.0, 0.06, (len(self.town.buildings), 3))
        return np.clip(tone * np.array([1.0, 0.95, 0.88]) + tint, 0, 1).astype(np.float32)

    def prepare(self) -> None:
        """Build everything shared by the scenes (before forking workers)."""
        _ = self.ground, self.building_colours, self._scenes
        for cal in self.rig.cameras + (self.rig.lidar,):
            calibration_matrix(cal)

    def scene(self, index: int) -> SceneSpec:
        return self._scenes[index]

    @cached_property
    def _scenes(self) -> list[SceneSpec]:
        return [build_scene(self.town, rng_for(self.cfg, STREAM_SCENE, i), self.cfg.samples_per_scene, self.cfg.agent_density)
                for i in range(self.cfg.scenes)]

    def sun(self, scene: int) -> np.ndarray:
        rng = rng_for(self.cfg, STREAM_SKY, scene)
        azimuth, elevation = rng.uniform(-math.pi, math.pi), rng.uniform(math.radians(30), math.radians(65))
        return np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])

    def scene_name(self, index: int) -> str:
        return self.cfg.scene_name(index)

    def lidar_timestamp(self, scene: int, sample: int) -> int:
        return FIRST_TIMESTAMP_US + scene * SCENE_SPACING_US + int(round(sample * KEY_FRAME_PERIOD * 1e6))

    def sensor_time(self, sample: int, offset_us: int) -> float:
        """Scene time (s) of a sensor firing offset_us after the sample's LIDAR_TOP sweep."""
        return sample * KEY_FRAME_PERIOD + offset_us * 1e-6

    def ego_pose(self, scene: int, time: float) -> np.ndarray:
        """(4, 4) global_from_ego at scene time (s)."""
        return transform(*self.scene(scene).ego.pose(time))

    def solids(self, scene: int, sample: int) -> Solids:
        """Agents (at the sample's LIDAR_TOP time) and buildings, as ray-castable boxes."""
        spec = self.scene(scene)
        b = self.town.buildings
        buildings = np.concatenate([b, np.zeros((len(b), 1))], -1)  # cx cy cz l w h yaw=0
        boxes = np.concatenate([spec.agents.boxes_at(sample * KEY_FRAME_PERIOD), buildings])
        all_boxes = Boxes.from_boxes(boxes)
        sun = self.sun(scene)
        agents = Boxes(all_boxes.centre[: len(spec.agents)], all_boxes.half[: len(spec.agents)], all_boxes.rotation[: len(spec.agents)])
        styles, states = _styles(spec.agents)
        return Solids(
            boxes=all_boxes,
            colour=np.concatenate([spec.agents.colour, self.building_colours]).astype(np.float32),
            style=np.concatenate([styles, np.full(len(b), BUILDING)]),
            state=np.concatenate([states, np.full(len(b), OFF)]),
            num_agents=len(spec.agents),
            ground=self.ground,
            sun=sun,
            building_shadows=self._building_shadows(scene),
            agent_shadows=tuple(shadow_polygons(agents, sun)) if len(spec.agents) else (),
        )

    def _building_shadows(self, scene: int) -> np.ndarray:
        """The buildings' shadow raster of a scene's sun (the last scene's is kept)."""
        if self._shadow_cache is None or self._shadow_cache[0] != scene:
            b = self.town.buildings
            boxes = Boxes.from_boxes(np.concatenate([b, np.zeros((len(b), 1))], -1))
            self._shadow_cache = (scene, building_shadow_raster(self.ground, boxes, self.sun(scene)))
        return self._shadow_cache[1]

    def class_counts(self, scene: int) -> dict[str, int]:
        names = self.scene(scene).agents.class_names()
        return {name: names.count(name) for name in DETECTION_CLASSES}
