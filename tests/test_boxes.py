"""The yaw and size-order convention against the devkit's Box."""

from __future__ import annotations

import math

import numpy as np
import torch
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.utils.data_classes import Box
from pyquaternion import Quaternion

from ego3rt.geometry.boxes import L, W, YAW, box_corners, boxes_from_nuscenes, lwh_from_wlh, nuscenes_from_boxes
from ego3rt.geometry.nuscenes_poses import global_from_bev, transform_from_record
from ego3rt.geometry.transforms import rigid_inverse

EGO_POSE = {"translation": [411.3, 1180.9, 0.0], "rotation": Quaternion(axis=[0, 0, 1], angle=2.1).elements.tolist()}
# A long thin box (a bus): l = 11 m along its heading, w = 2.9 m across, h = 3.5 m; heading 0.4 rad in global.
ANNOTATION = {
    "translation": [420.0, 1175.0, 1.9],
    "size": [2.9, 11.0, 3.5],  # nuScenes (w, l, h)
    "rotation": Quaternion(axis=[0, 0, 1], angle=0.4).elements.tolist(),
    "velocity": [3.0, -1.0],
}


def devkit_box_in_bev() -> Box:
    """The devkit's way of moving an annotation into the ego frame (NuScenes.get_sample_data)."""
    box = Box(ANNOTATION["translation"], ANNOTATION["size"], Quaternion(ANNOTATION["rotation"]),
              velocity=(*ANNOTATION["velocity"], 0.0))
    box.translate(-np.array(EGO_POSE["translation"]))
    box.rotate(Quaternion(EGO_POSE["rotation"]).inverse)
    return box


def ours() -> torch.Tensor:
    bev_from_global = rigid_inverse(transform_from_record(EGO_POSE))
    return boxes_from_nuscenes(
        torch.tensor([ANNOTATION["translation"]], dtype=torch.float64),
        torch.tensor([ANNOTATION["size"]], dtype=torch.float64),
        torch.tensor([ANNOTATION["rotation"]], dtype=torch.float64),
        torch.tensor([ANNOTATION["velocity"]], dtype=torch.float64),
        bev_from_global,
    )


def test_box_lands_in_bev_with_devkit_heading_and_extent():
    box, mine = devkit_box_in_bev(), ours()[0]
    np.testing.assert_allclose(mine[:3].numpy(), box.center, atol=1e-9)
    assert math.isclose(float(mine[YAW]), quaternion_yaw(box.orientation), abs_tol=1e-9)
    assert math.isclose(float(mine[YAW]), 0.4 - 2.1, abs_tol=1e-9)  # yaw differences add up about +z
    # Length is along the heading: the box's extent along its yaw direction is l = size[1].
    assert float(mine[L]) == 11.0 and float(mine[W]) == 2.9
    np.testing.assert_allclose(mine[7:9].numpy(), box.velocity[:2], atol=1e-9)
    np.testing.assert_allclose(box_corners(mine[None])[0].numpy(), box.corners().T, atol=1e-9)


def test_corners_extent_along_heading_is_length():
    box = torch.tensor([[0.0, 0.0, 1.0, 4.0, 2.0, 1.5, math.pi / 2, 0.0, 0.0]], dtype=torch.float64)
    corners = box_corners(box)[0]
    # Heading +y: the 4 m length spans y, the 2 m width spans x.
    assert math.isclose(float(corners[:, 1].max() - corners[:, 1].min()), 4.0, abs_tol=1e-9)
    assert math.isclose(float(corners[:, 0].max() - corners[:, 0].min()), 2.0, abs_tol=1e-9)
    assert (corners[:4, 1] > 0).all()  # corners 0-3 are the front face, as in the devkit


def test_nuscenes_round_trip():
    mine = ours()
    back = nuscenes_from_boxes(mine, global_from_bev(EGO_POSE))
    np.testing.assert_allclose(back["translation"][0].numpy(), ANNOTATION["translation"], atol=1e-9)
    np.testing.assert_allclose(back["size"][0].numpy(), ANNOTATION["size"], atol=1e-12)
    q = Quaternion(back["rotation"][0].numpy())
    assert Quaternion.absolute_distance(q, Quaternion(ANNOTATION["rotation"])) < 1e-9
    np.testing.assert_allclose(back["velocity"][0].numpy(), ANNOTATION["velocity"], atol=1e-9)
    assert lwh_from_wlh(torch.tensor([1.0, 2.0, 3.0])).tolist() == [2.0, 1.0, 3.0]
