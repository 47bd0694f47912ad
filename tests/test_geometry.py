"""Geometry conventions checked against the nuScenes devkit's own functions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from nuscenes.utils.geometry_utils import view_points
from pyquaternion import Quaternion

from ego3rt.geometry import CameraRig, compose, make_transform, matrix_from_quaternion, quaternion_from_matrix, rigid_inverse
from ego3rt.geometry.grid import BevGrid, PolarGrid, warp_bev
from ego3rt.geometry.nuscenes_poses import bev_from_sensor
from ego3rt.geometry.rig_file import load_rig
from ego3rt.geometry.transforms import check_rigid, transform_points

torch.set_default_dtype(torch.float32)


def random_quaternions(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def rig_tensors(rig_file) -> CameraRig:
    rig = load_rig(rig_file)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float64)[None]
    ego_from_cam = torch.stack([c.ego_from_sensor() for c in rig.cameras])[None]
    w, h = rig.image_size_wh
    return CameraRig(k, ego_from_cam, (h, w), torch.ones(1, len(rig.cameras), dtype=torch.bool))


def test_quaternion_matrix_matches_pyquaternion_and_round_trips():
    q = random_quaternions(64)
    rot = matrix_from_quaternion(q)
    for qi, ri in zip(q, rot):
        np.testing.assert_allclose(ri.numpy(), Quaternion(qi.numpy()).rotation_matrix, atol=1e-12)
    back = quaternion_from_matrix(rot)
    canonical = torch.where(q[:, :1] < 0, -q, q)
    torch.testing.assert_close(back, canonical, atol=1e-10, rtol=0)


def test_quaternion_from_matrix_near_180_degrees():
    # w ~ 0: the branch that reads the quaternion off the diagonal's other entries.
    q = torch.tensor([[1e-9, 1.0, 0.0, 0.0], [0.0, 0.0, 0.6, 0.8], [0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    back = quaternion_from_matrix(matrix_from_quaternion(q))
    torch.testing.assert_close(matrix_from_quaternion(back), matrix_from_quaternion(q), atol=1e-12, rtol=0)


def test_rigid_inverse_composes_to_identity():
    q = random_quaternions(8, seed=1)
    t = torch.randn(8, 3, dtype=torch.float64)
    a_from_b = make_transform(q, t)
    b_from_a = rigid_inverse(a_from_b)
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    torch.testing.assert_close(a_from_b @ b_from_a, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(compose(b_from_a, a_from_b), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(b_from_a, torch.linalg.inv(a_from_b), atol=1e-12, rtol=0)


def test_check_rigid_rejects_bad_matrices():
    good = make_transform(random_quaternions(1), torch.zeros(1, 3, dtype=torch.float64))
    check_rigid(good, "x")
    scaled = good.clone()
    scaled[..., :3, :3] *= 2
    with pytest.raises(ValueError, match="ego_from_cam.*not a proper rotation"):
        check_rigid(scaled, "ego_from_cam")
    nan = good.clone()
    nan[0, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        check_rigid(nan, "ego_from_cam")


def test_projection_equals_devkit_view_points(rig_file):
    cameras = rig_tensors(rig_file)
    g = torch.Generator().manual_seed(0)
    points = torch.rand(1, 500, 3, generator=g, dtype=torch.float64) * torch.tensor([80.0, 80.0, 4.0], dtype=torch.float64)
    points -= torch.tensor([40.0, 40.0, 1.0], dtype=torch.float64)
    pixels, depth, in_image = cameras.project(points)
    rig = load_rig(rig_file)
    w, h = rig.image_size_wh
    assert in_image.any(dim=1).float().mean() > 0.5  # the rig covers most directions
    for n, cam in enumerate(rig.cameras):
        # The devkit way: ego -> camera with pyquaternion, then view_points.
        p = points[0].numpy().T - np.asarray(cam.translation)[:, None]
        p = Quaternion(cam.rotation).inverse.rotation_matrix @ p
        uv = view_points(p, np.asarray(cam.intrinsic), normalize=True)[:2].T
        front = p[2] > 1e-5
        np.testing.assert_allclose(depth[0, n].numpy(), p[2], atol=1e-9)
        np.testing.assert_allclose(pixels[0, n].numpy()[front], uv[front], atol=1e-6, rtol=0)
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        np.testing.assert_array_equal(in_image[0, n].numpy(), inside)


def test_resize_crop_then_project_equals_project_then_resize_crop(rig_file):
    cameras = rig_tensors(rig_file)
    points = torch.tensor([[[10.0, 1.0, 1.0], [-8.0, 3.0, 0.5], [2.0, -9.0, 2.0], [0.5, 6.0, 0.0]]], dtype=torch.float64)
    pixels, depth, _ = cameras.project(points)
    sx, sy = 1500 / 1600, 0.5
    left, top = 12.0, 30.0
    changed = cameras.resized(sx, sy, (450, 1500)).cropped(left, top, (400, 1400)).padded((416, 1408))
    new_pixels, new_depth, new_in = changed.project(points)
    expected = pixels * torch.tensor([sx, sy], dtype=torch.float64) - torch.tensor([left, top], dtype=torch.float64)
    front = depth > 1e-5
    torch.testing.assert_close(new_pixels[front], expected[front], atol=1e-9, rtol=0)
    torch.testing.assert_close(new_depth, depth)
    inside = front & (expected[..., 0] >= 0) & (expected[..., 0] < 1408) & (expected[..., 1] >= 0) & (expected[..., 1] < 416)
    assert torch.equal(new_in, inside)


def test_camera_rig_stack_pads_with_invalid_cameras(rig_file):
    six = rig_tensors(rig_file)
    two = CameraRig(six.intrinsics[:, :2], six.ego_from_cam[:, :2], six.image_size, six.valid[:, :2])
    both = CameraRig.stack([two, six])
    assert both.valid.tolist() == [[True, True, False, False, False, False], [True] * 6]
    torch.testing.assert_close(both.ego_from_cam[0, 2:], torch.eye(4, dtype=torch.float64).expand(4, 4, 4))
    _, _, in_image = both.project(torch.tensor([[[10.0, 0.0, 1.0]], [[10.0, 0.0, 1.0]]], dtype=torch.float64))
    assert not in_image[0, 2:].any()
    both.validate()
    with pytest.raises(ValueError, match="zero valid cameras"):
        CameraRig(two.intrinsics, two.ego_from_cam, two.image_size, torch.zeros(1, 2, dtype=torch.bool)).validate()


def test_bev_from_sensor_composes_through_global_like_the_devkit():
    g = torch.Generator().manual_seed(3)
    q = random_quaternions(3, seed=3)
    t = torch.randn(3, 3, generator=g, dtype=torch.float64) * 10
    calib = {"rotation": q[0].tolist(), "translation": t[0].tolist()}
    cam_pose = {"rotation": q[1].tolist(), "translation": t[1].tolist()}
    lidar_pose = {"rotation": q[2].tolist(), "translation": t[2].tolist()}
    bev_from_cam = bev_from_sensor(calib, cam_pose, lidar_pose)
    point_cam = np.array([1.0, -2.0, 7.0])
    # Step by step with pyquaternion, as nuScenes' tutorials move lidar points into a camera.
    p = Quaternion(calib["rotation"]).rotation_matrix @ point_cam + np.array(calib["translation"])
    p = Quaternion(cam_pose["rotation"]).rotation_matrix @ p + np.array(cam_pose["translation"])
    p = Quaternion(lidar_pose["rotation"]).inverse.rotation_matrix @ (p - np.array(lidar_pose["translation"]))
    got = transform_points(bev_from_cam, torch.tensor(point_cam)[None])[0]
    np.testing.assert_allclose(got.numpy(), p, atol=1e-9)


def test_bev_grid_orientation_and_centres():
    grid = BevGrid.square(48.0, 0.6)
    assert grid.shape == (160, 160)
    centres = grid.cell_centres()
    torch.testing.assert_close(centres[0, 0], torch.tensor([-47.7, -47.7]))
    # Column index grows with x (forward), row index with y (left).
    assert centres[0, 1, 0] > centres[0, 0, 0] and centres[1, 0, 1] > centres[0, 0, 1]
    xy = torch.tensor([[12.3, -4.5]])
    torch.testing.assert_close(grid.metric_from_pixel(grid.pixel_from_metric(xy)), xy)
    colrow = grid.pixel_from_metric(xy).floor().long()[0]
    assert (centres[colrow[1], colrow[0]] - xy[0]).abs().max() <= 0.3 + 1e-6


def test_polar_grid_matches_official_formula():
    polar = PolarGrid(rings=80, rays=256)
    radii, angles = polar.radii(), polar.angles()
    assert math.isclose(float(radii[0]), math.sqrt(2) * 48 / 80, rel_tol=1e-6)
    assert math.isclose(float(radii[-1]), math.sqrt(2) * 48, rel_tol=1e-6)
    assert float(angles[64]) == pytest.approx(math.pi / 2)  # ray S/4 points to +y (left)
    eyes = polar.eye_positions()
    assert eyes[0, 64, 1] > 0 and abs(float(eyes[0, 64, 0])) < 1e-6
    assert torch.allclose(eyes[..., 2], torch.tensor(0.8))


def test_warp_bev_identity_and_translation():
    grid = BevGrid.square(4.0, 1.0)
    features = torch.arange(64, dtype=torch.float32).reshape(1, 1, 8, 8)
    identity = torch.eye(3)[None]
    torch.testing.assert_close(warp_bev(features, identity, grid), features)
    shift = torch.eye(3)[None].clone()
    shift[0, 0, 2] = 1.0  # aug point p reads the original at p + 1 m in x: one column to the right
    out = warp_bev(features, shift, grid)
    torch.testing.assert_close(out[..., :, :-1], features[..., :, 1:])
    assert (out[..., :, -1] == 0).all()
