"""The paper's overlap / non-overlap breakdown: in how many cameras a box centre appears.

A box belongs to the **non-overlap** region when its centre projects into exactly one camera
image and to the **overlap** region when it projects into two or more (centres seen by no camera
belong to neither). The cameras are the sample's own, from the devkit's calibration: every
camera sample_data with its calibrated_sensor and its own ego pose, composed into the BEV frame
exactly as the devkit does (:func:`ego3rt.geometry.nuscenes_poses.bev_from_sensor`), and
projected with :meth:`ego3rt.geometry.CameraRig.project` (depth > 1e-5, inside the image).

The breakdown filters ground truth **and** predictions by the region of their own centre and runs
the devkit's matching and metrics on each pair of subsets (region-restricted evaluation). A
prediction whose centre falls across the border from its ground truth therefore counts as a false
positive in one region and the ground truth as missed in the other.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.nuscenes_poses import bev_from_sensor, global_from_bev
from ego3rt.geometry.transforms import rigid_inverse, transform_points

REGIONS = ("non_overlap", "overlap")


class SampleCameras:
    """The cameras of each sample of a NuScenes database, cached, as one-camera CameraRigs."""

    def __init__(self, nusc) -> None:
        self.nusc = nusc
        self._cache: dict[str, tuple[Tensor, list[CameraRig]]] = {}

    def __call__(self, sample_token: str) -> tuple[Tensor, list[CameraRig]]:
        """(bev_from_global (4, 4) float64, one CameraRig (B=1, N=1) per camera of the sample)."""
        if sample_token not in self._cache:
            self._cache[sample_token] = self._load(sample_token)
        return self._cache[sample_token]

    def _load(self, sample_token: str) -> tuple[Tensor, list[CameraRig]]:
        nusc = self.nusc
        sample = nusc.get("sample", sample_token)
        lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        lidar_pose = nusc.get("ego_pose", lidar["ego_pose_token"])
        rigs = []
        for token in sample["data"].values():
            sd = nusc.get("sample_data", token)
            calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
            if nusc.get("sensor", calib["sensor_token"])["modality"] != "camera":
                continue
            ego_from_cam = bev_from_sensor(calib, nusc.get("ego_pose", sd["ego_pose_token"]), lidar_pose)
            rigs.append(CameraRig(
                intrinsics=torch.tensor(calib["camera_intrinsic"], dtype=torch.float64)[None, None],
                ego_from_cam=ego_from_cam[None, None],
                image_size=(int(sd["height"]), int(sd["width"])),
                valid=torch.ones(1, 1, dtype=torch.bool),
            ))
        return rigid_inverse(global_from_bev(lidar_pose)), rigs


def cameras_seeing(centres_global: Tensor, bev_from_global: Tensor, rigs: Sequence[CameraRig]) -> Tensor:
    """How many cameras see each point.

    centres_global: (P, 3) float64 points in the global frame; bev_from_global: (4, 4);
    rigs: one-camera rigs in the BEV frame. returns (P,) int64 counts.
    """
    points = transform_points(bev_from_global, centres_global)[None]  # 1 p 3
    count = torch.zeros(centres_global.shape[0], dtype=torch.long)
    for rig in rigs:
        count += rig.project(points)[2][0, 0].long()
    return count


def region_of_count(count: Tensor) -> list[str | None]:
    """(P,) camera counts -> "non_overlap" (1), "overlap" (>= 2) or None (0)."""
    return [None if c == 0 else REGIONS[int(c >= 2)] for c in count.tolist()]


def split_by_region(eval_boxes, cameras: SampleCameras) -> dict[str, object]:
    """Split devkit EvalBoxes by the region of each box centre; every sample token is kept in each part.

    returns {"non_overlap": EvalBoxes, "overlap": EvalBoxes}.
    """
    from nuscenes.eval.common.data_classes import EvalBoxes

    parts = {region: EvalBoxes() for region in REGIONS}
    for token in eval_boxes.sample_tokens:
        boxes = eval_boxes[token]
        regions: list[str | None] = []
        if boxes:
            bev_from_global, rigs = cameras(token)
            centres = torch.tensor([b.translation for b in boxes], dtype=torch.float64)
            regions = region_of_count(cameras_seeing(centres, bev_from_global, rigs))
        for region in REGIONS:
            parts[region].add_boxes(token, [b for b, r in zip(boxes, regions) if r == region])
    return parts
