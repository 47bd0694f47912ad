"""Class, attribute and map-layer vocabularies, in one place (detection order = the devkit's)."""

from __future__ import annotations

# nuscenes.eval.detection.constants.DETECTION_NAMES, same order: label i is DETECTION_CLASSES[i].
DETECTION_CLASSES = (
    "car", "truck", "bus", "trailer", "construction_vehicle",
    "pedestrian", "motorcycle", "bicycle", "traffic_cone", "barrier",
)

# nuScenes visibility.json: (token, level), the level being the share of the object visible in the 6 images
VISIBILITY_LEVELS = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))

# nuscenes.eval.detection.constants.ATTRIBUTE_NAMES, same order; -1 means "no attribute".
ATTRIBUTES = (
    "pedestrian.moving", "pedestrian.sitting_lying_down", "pedestrian.standing",
    "cycle.with_rider", "cycle.without_rider",
    "vehicle.moving", "vehicle.parked", "vehicle.stopped",
)

# CenterPoint task groups of the authors' config, each with its circle-NMS radii (metres).
TASK_GROUPS = (
    ("car",),
    ("truck", "construction_vehicle"),
    ("bus", "trailer"),
    ("pedestrian",),
    ("motorcycle", "bicycle"),
    ("barrier", "traffic_cone"),
)
NMS_RADII = ((2.0,), (2.5, 5.5), (1.5, 5.0), (0.7,), (1.5, 0.8), (1.2, 0.8))

# BEV map segmentation classes (paper, Sec. 4) and the nuScenes map layers each is drawn from.
MAP_CLASSES = ("drivable_area", "ped_crossing", "walkway", "carpark_area", "divider")
MAP_LAYERS = {
    "drivable_area": ("drivable_area",),
    "ped_crossing": ("ped_crossing",),
    "walkway": ("walkway",),
    "carpark_area": ("carpark_area",),
    "divider": ("road_divider", "lane_divider"),
}

CLASS_INDEX = {name: i for i, name in enumerate(DETECTION_CLASSES)}
ATTRIBUTE_INDEX = {name: i for i, name in enumerate(ATTRIBUTES)}
