"""A tiny hand-made nuScenes-format root for the data tests (and tests that the devkit reads it).

Two scenes of two key frames, three cameras of the real n008 rig at 160x90, one map with a
divider that leaves and re-enters a 32 m patch (the shapely-2 crash case), boxes that the
loader must keep or drop (unmapped category, zero points, out of range). Every image has a
bright disc at the projection of MARKER_CAM (a point in the camera's own frame).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ego3rt.geometry.rig_file import load_rig
from ego3rt.geometry.transforms import make_transform, matrix_from_yaw, quaternion_from_matrix

VERSION = "v1.0-handmade"
LOCATION = "singapore-onenorth"
CAMERAS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_BACK")
IMAGE_WH = (160, 90)
MARKER_CAM = (1.5, 0.6, 10.0)
MARKER_RADIUS = 3.0
SPLITS = {"hm_train": ["scene-h0"], "hm_val": ["scene-h1"]}
OVERRIDES = [
    f"data.version={VERSION}", "data.train_split=hm_train", "data.val_split=hm_val",
    f"data.cameras=[{', '.join(CAMERAS)}]", "data.resize_hw=[90, 160]", "data.pad_divisor=32",
    "grid.half_extent=16.0", "grid.det_resolution=0.8", "grid.seg_resolution=0.4",
]
# (category, BEV (x, y, z) at the scene's first key frame, (w, l, h), yaw, attribute, lidar pts, radar pts, kept)
OBJECTS = [
    ("vehicle.car", (12.0, 1.5, 0.8), (1.9, 4.5, 1.6), 0.3, "vehicle.moving", 20, 2, True),
    ("human.pedestrian.adult", (6.0, -3.0, 0.9), (0.6, 0.7, 1.8), -1.0, "pedestrian.standing", 5, 0, True),
    ("movable_object.barrier", (-8.0, 2.0, 0.5), (2.0, 0.5, 1.0), 1.57, None, 0, 3, True),
    ("vehicle.car", (3.0, 8.0, 0.8), (1.8, 4.2, 1.5), 2.5, "vehicle.parked", 9, 0, True),
    ("animal", (5.0, 5.0, 0.3), (0.4, 0.8, 0.5), 0.0, None, 4, 0, False),
    ("vehicle.car", (14.0, -6.0, 0.8), (1.9, 4.5, 1.6), 0.0, "vehicle.parked", 0, 0, False),
    ("vehicle.car", (30.0, 0.0, 0.8), (1.9, 4.5, 1.6), 0.0, "vehicle.parked", 10, 0, False),
]
SINGLE = 2  # the barrier is annotated in the first key frame only: its velocity is NaN


def pose(x: float, y: float, yaw_deg: float, z: float = 0.0) -> torch.Tensor:
    return make_transform(matrix_from_yaw(torch.tensor(math.radians(yaw_deg), dtype=torch.float64)),
                          torch.tensor([x, y, z], dtype=torch.float64))


def record_of(transform: torch.Tensor) -> dict:
    return {"translation": transform[:3, 3].tolist(), "rotation": quaternion_from_matrix(transform[:3, :3]).tolist()}


def lidar_pose(scene: int, k: int) -> torch.Tensor:
    """global_from_ego of key frame k of a scene: moving and turning."""
    return pose(600.0 + 40 * scene + 5.0 * k, 1200.0 + 2.0 * k, 30.0 + 2.0 * k)


def camera_pose(scene: int, k: int) -> torch.Tensor:
    """The cameras fire 10 ms later: a slightly different ego pose."""
    return lidar_pose(scene, k) @ pose(0.2, -0.1, 0.5, 0.01)


def bev_map_features() -> dict:
    """Map geometry in the BEV frame of scene 0's first key frame: polygons as (x0, y0, x1, y1), lines as node lists."""
    return {
        "drivable_area": [(-30, -5, 30, 5), (10, 5, 20, 12)],
        "ped_crossing": [(8, -5, 11, 5)],
        "walkway": [(-30, 5, 30, 8)],
        "carpark_area": [(-12, -12, -4, -6)],
        # Leaves the 32 m patch at y = 16 and comes back: clipped into two pieces.
        "road_divider": [[(-10, 0), (-10, 25), (10, 25), (10, -1)]],
        "lane_divider": [[(-30, 2.5), (30, 2.5)]],
    }


def write_map(root: Path) -> None:
    global_from_bev = lidar_pose(0, 0)
    layers = {name: [] for name in ("polygon", "line", "node", "drivable_area", "road_segment", "road_block", "lane",
                                     "ped_crossing", "walkway", "stop_line", "carpark_area", "road_divider",
                                     "lane_divider", "traffic_light", "lane_connector")}
    count = [0]

    def token() -> str:
        count[0] += 1
        return f"m{count[0]:04d}"

    def node(x: float, y: float) -> str:
        g = global_from_bev @ torch.tensor([x, y, 0.0, 1.0], dtype=torch.float64)
        t = token()
        layers["node"].append({"token": t, "x": float(g[0]), "y": float(g[1])})
        return t

    def polygon(rect) -> str:
        x0, y0, x1, y1 = rect
        t = token()
        layers["polygon"].append({"token": t, "exterior_node_tokens": [node(x0, y0), node(x1, y0), node(x1, y1), node(x0, y1)], "holes": []})
        return t

    features = bev_map_features()
    layers["drivable_area"].append({"token": token(), "polygon_tokens": [polygon(r) for r in features["drivable_area"]]})
    for name in ("ped_crossing", "walkway", "carpark_area"):
        for rect in features[name]:
            layers[name].append({"token": token(), "polygon_token": polygon(rect)})
    for name in ("road_divider", "lane_divider"):
        for points in features[name]:
            line = token()
            layers["line"].append({"token": line, "node_tokens": [node(*p) for p in points]})
            layers[name].append({"token": token(), "line_token": line})
    data = {"version": "1.3", "canvas_edge": [1585.6, 2025.0], "arcline_path_3": {}, "connectivity": {}, **layers}
    (root / "maps" / "expansion").mkdir(parents=True, exist_ok=True)
    (root / "maps" / "expansion" / f"{LOCATION}.json").write_text(json.dumps(data))


def write_lidar(path: Path, seed: int) -> None:
    """A nuScenes .pcd.bin (x, y, z, intensity, ring float32) of ground returns around the sensor (lidar frame)."""
    g = np.random.default_rng(seed)
    xy = g.uniform(-30.0, 30.0, size=(3000, 2))
    rows = np.column_stack([xy, np.full(len(xy), -1.8), g.uniform(0, 100, len(xy)), g.integers(0, 32, len(xy))])
    path.parent.mkdir(parents=True, exist_ok=True)
    rows.astype(np.float32).tofile(path)


def write_image(path: Path, intrinsic: torch.Tensor) -> None:
    """Grey image with an anti-aliased white disc centred on the projection of MARKER_CAM (pixel centres at i + 0.5)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    uvw = intrinsic @ torch.tensor(MARKER_CAM, dtype=torch.float64)
    u, v = float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])
    w, h = IMAGE_WH
    sub = 8  # coverage from 8 x 8 samples per pixel
    jj, ii = np.meshgrid((np.arange(w * sub) + 0.5) / sub, (np.arange(h * sub) + 0.5) / sub)
    inside = ((jj - u) ** 2 + (ii - v) ** 2) <= MARKER_RADIUS ** 2
    coverage = inside.reshape(h, sub, w, sub).mean(axis=(1, 3))
    grey = np.round(60 + 190 * coverage).astype(np.uint8)
    Image.fromarray(np.repeat(grey[..., None], 3, axis=-1)).save(path, format="PNG")


def make_world(root: Path) -> Path:
    """Write the hand-made root; returns it."""
    root = Path(root)
    tables: dict[str, list] = {name: [] for name in (
        "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
        "scene", "sample", "sample_data", "sample_annotation", "map")}
    rig = load_rig(None).resized(*IMAGE_WH)
    cams = {c.channel: c for c in rig.cameras}
    for i, name in enumerate(sorted({o[0] for o in OBJECTS})):
        tables["category"].append({"token": f"cat-{name}", "name": name, "description": "", "index": i})
    for name in ("vehicle.moving", "vehicle.parked", "pedestrian.standing"):
        tables["attribute"].append({"token": f"attr-{name}", "name": name, "description": ""})
    for i, level in enumerate(("v0-40", "v40-60", "v60-80", "v80-100")):
        tables["visibility"].append({"token": str(i + 1), "level": level, "description": ""})
    for channel in (*CAMERAS, "LIDAR_TOP"):
        camera = channel != "LIDAR_TOP"
        tables["sensor"].append({"token": f"sensor-{channel}", "channel": channel, "modality": "camera" if camera else "lidar"})
        calib = cams[channel] if camera else rig.lidar
        tables["calibrated_sensor"].append({
            "token": f"calib-{channel}", "sensor_token": f"sensor-{channel}", "translation": list(calib.translation),
            "rotation": list(calib.rotation), "camera_intrinsic": [list(r) for r in calib.intrinsic] if camera else []})
    tables["log"].append({"token": "log-0", "logfile": "handmade", "vehicle": "n008", "date_captured": "2026-12-13", "location": LOCATION})
    tables["map"].append({"token": "map-0", "log_tokens": ["log-0"], "category": "semantic_prior", "filename": "maps/handmade.png"})
    (root / "maps").mkdir(parents=True, exist_ok=True)
    Image.new("L", (4, 4)).save(root / "maps" / "handmade.png")
    for scene in range(2):
        samples = [f"s{scene}{k}" for k in range(2)]
        tables["scene"].append({"token": f"scene-{scene}", "name": f"scene-h{scene}", "description": "", "log_token": "log-0",
                                "nbr_samples": 2, "first_sample_token": samples[0], "last_sample_token": samples[-1]})
        bev0 = lidar_pose(scene, 0)
        for k, token in enumerate(samples):
            stamp = 1_700_000_000_000_000 + scene * 100_000_000 + k * 500_000
            tables["sample"].append({"token": token, "timestamp": stamp, "scene_token": f"scene-{scene}",
                                     "prev": samples[k - 1] if k else "", "next": samples[k + 1] if k + 1 < len(samples) else ""})
            for channel in (*CAMERAS, "LIDAR_TOP"):
                camera = channel != "LIDAR_TOP"
                ego = camera_pose(scene, k) if camera else lidar_pose(scene, k)
                sd, ep = f"sd-{token}-{channel}", f"ep-{token}-{channel}"
                tables["ego_pose"].append({"token": ep, "timestamp": stamp + (10_000 if camera else 0), **record_of(ego)})
                filename = f"samples/{channel}/{token}.{'jpg' if camera else 'pcd.bin'}"
                tables["sample_data"].append({
                    "token": sd, "sample_token": token, "ego_pose_token": ep, "calibrated_sensor_token": f"calib-{channel}",
                    "timestamp": stamp + (10_000 if camera else 0), "fileformat": "jpg" if camera else "pcd",
                    "is_key_frame": True, "height": IMAGE_WH[1] if camera else 0, "width": IMAGE_WH[0] if camera else 0,
                    "filename": filename, "prev": "", "next": ""})
                if camera:
                    write_image(root / filename, torch.tensor(cams[channel].intrinsic, dtype=torch.float64))
                else:
                    write_lidar(root / filename, seed=scene * 100 + k)
            for o, (category, xyz, wlh, yaw, attribute, lidar, radar, _) in enumerate(OBJECTS):
                if o == SINGLE and k > 0:
                    continue
                moving = attribute == "vehicle.moving"
                forward = 1.0 * k if moving else 0.0  # 1 m along the heading per key frame (2 m/s)
                local = pose(xyz[0] + forward * math.cos(yaw), xyz[1] + forward * math.sin(yaw), math.degrees(yaw), xyz[2])
                ann = {"token": f"ann-{token}-{o}", "sample_token": token, "instance_token": f"inst-{scene}-{o}",
                       "visibility_token": "4", "attribute_tokens": [f"attr-{attribute}"] if attribute else [],
                       "size": list(wlh), "prev": f"ann-{samples[k - 1]}-{o}" if k else "",
                       "next": f"ann-{samples[k + 1]}-{o}" if k + 1 < len(samples) and o != SINGLE else "",
                       "num_lidar_pts": lidar, "num_radar_pts": radar, **record_of(bev0 @ local)}
                tables["sample_annotation"].append(ann)
        for o, obj in enumerate(OBJECTS):
            last = samples[0] if o == SINGLE else samples[-1]
            tables["instance"].append({"token": f"inst-{scene}-{o}", "category_token": f"cat-{obj[0]}", "nbr_annotations": 1 + (o != SINGLE),
                                       "first_annotation_token": f"ann-{samples[0]}-{o}", "last_annotation_token": f"ann-{last}-{o}"})
    folder = root / VERSION
    folder.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.items():
        (folder / f"{name}.json").write_text(json.dumps(rows))
    (folder / "splits.json").write_text(json.dumps(SPLITS))
    write_map(root)
    return root


def handmade_config(root: Path, *extra: str):
    from ego3rt.config import load_run_config

    return load_run_config(None, [f"data.dataroot={root}", f"data.cache_dir={root / 'cache'}", *OVERRIDES, *extra])


def test_devkit_reads_the_handmade_world(tmp_path: Path) -> None:
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.nuscenes import NuScenes

    root = make_world(tmp_path)
    nusc = NuScenes(VERSION, str(root), verbose=False)
    assert len(nusc.sample) == 4 and len(nusc.sample[0]["anns"]) == len(OBJECTS)
    assert len(nusc.get("sample", "s01")["anns"]) == len(OBJECTS) - 1
    assert np.allclose(np.linalg.norm(nusc.box_velocity("ann-s00-0")[:2]), 2.0, atol=1e-6)  # 1 m per 0.5 s
    assert np.allclose(nusc.box_velocity("ann-s00-1")[:2], 0.0)
    assert np.isnan(nusc.box_velocity(f"ann-s00-{SINGLE}")).all()
    NuScenesMap(str(root), LOCATION)
