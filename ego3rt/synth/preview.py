"""A preview PNG of a generated dataset, read back through the devkit: the camera images of one
sample and a top-down view (map layers, lidar points, annotated boxes) in the ego frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ego3rt.synth.agents import BASE_COLOUR

LAYOUT = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))
LAYER_COLOURS = {"drivable_area": (0.55, 0.55, 0.58), "carpark_area": (0.45, 0.45, 0.60), "walkway": (0.80, 0.75, 0.65),
                 "ped_crossing": (0.95, 0.95, 0.95), "road_divider": (0.95, 0.80, 0.10), "lane_divider": (1.0, 1.0, 1.0)}


def _top_down(nusc, nusc_map, sample: dict, ax, half: float = 50.0) -> None:
    from matplotlib.patches import Rectangle
    from nuscenes.eval.detection.utils import category_to_detection_name
    from nuscenes.utils.data_classes import LidarPointCloud
    from pyquaternion import Quaternion

    lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    pose = nusc.get("ego_pose", lidar["ego_pose_token"])
    yaw = Quaternion(pose["rotation"]).yaw_pitch_roll[0]
    layers = list(LAYER_COLOURS)
    res = 0.2
    masks = nusc_map.get_map_mask((pose["translation"][0], pose["translation"][1], 2 * half, 2 * half), np.degrees(yaw),
                                  layers, canvas_size=(int(2 * half / res), int(2 * half / res)))
    image = np.full(masks.shape[1:] + (3,), 0.30)
    for mask, name in zip(masks, layers):
        image[mask > 0] = LAYER_COLOURS[name]
    # mask rows increase towards ego-left (+y) and columns towards ego-forward (+x): plot x up, y left.
    ax.imshow(np.transpose(image, (1, 0, 2))[::-1, ::-1], extent=(half, -half, -half, half))
    cs = nusc.get("calibrated_sensor", lidar["calibrated_sensor_token"])
    cloud = LidarPointCloud.from_file(str(Path(nusc.dataroot) / lidar["filename"]))
    cloud.rotate(Quaternion(cs["rotation"]).rotation_matrix)
    cloud.translate(np.array(cs["translation"]))
    pts = cloud.points
    keep = (np.abs(pts[0]) < half) & (np.abs(pts[1]) < half)
    ax.scatter(pts[1, keep], pts[0, keep], s=0.05, c="k", alpha=0.4)
    for box in nusc.get_boxes(lidar["token"]):
        box.translate(-np.array(pose["translation"]))
        box.rotate(Quaternion(pose["rotation"]).inverse)
        corners = box.bottom_corners()[:2]
        if np.abs(corners).min() > half:
            continue
        name = category_to_detection_name(box.name)
        colour = BASE_COLOUR.get(name, (1, 0, 1))
        ring = corners[:, [0, 1, 2, 3, 0]]
        ax.plot(ring[1], ring[0], color=colour, lw=0.8)
        ax.plot([box.center[1], (corners[1, 0] + corners[1, 1]) / 2], [box.center[0], (corners[0, 0] + corners[0, 1]) / 2], color=colour, lw=0.6)
    ax.add_patch(Rectangle((-0.93, -1.0), 1.85, 4.1, color="c"))  # the ego
    ax.set_xlim(half, -half)
    ax.set_ylim(-half, half)
    ax.set_title("top-down (ego frame, x up): map, lidar, boxes", fontsize=8)
    ax.axis("off")


def write_preview(world, path: Path, sample_index: int = 0) -> Path:
    """Write the preview of sample ``sample_index`` of ``world`` (a :class:`~ego3rt.synth.World`) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.nuscenes import NuScenes
    from PIL import Image

    nusc = NuScenes(world.version, str(world.dataroot), verbose=False)
    sample = nusc.sample[sample_index]
    location = nusc.get("log", nusc.get("scene", sample["scene_token"])["log_token"])["location"]
    nusc_map = NuScenesMap(str(world.dataroot), location)
    cams = [c for c in sample["data"] if c != "LIDAR_TOP"]
    layout = LAYOUT if set(cams) == {c for row in LAYOUT for c in row} else (tuple(cams[: (len(cams) + 1) // 2]), tuple(cams[(len(cams) + 1) // 2:]))
    fig = plt.figure(figsize=(15, 5.2), dpi=130)
    grid = fig.add_gridspec(2, 4, width_ratios=(1, 1, 1, 1.1), wspace=0.02, hspace=0.06)
    for r, row in enumerate(layout):
        for c, channel in enumerate(row):
            ax = fig.add_subplot(grid[r, c])
            sd = nusc.get("sample_data", sample["data"][channel])
            with Image.open(Path(nusc.dataroot) / sd["filename"]) as image:
                ax.imshow(np.asarray(image))
            ax.set_title(channel, fontsize=8)
            ax.axis("off")
    _top_down(nusc, nusc_map, sample, fig.add_subplot(grid[:, 3]))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
