"""Camera pictures: projections agree with the devkit, near-plane clipping, boxes behind a camera are not drawn."""

from __future__ import annotations

import math

import numpy as np
import torch
from matplotlib.image import imread
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import view_points
from pyquaternion import Quaternion

from ego3rt.geometry.boxes import box_corners
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.rig_file import load_rig
from ego3rt.geometry.transforms import make_transform, rigid_inverse, transform_points
from ego3rt.viz.camera import BOX_EDGES, camera_layout, clip_segments, draw_camera, project_box_edges, render_cameras
from ego3rt.viz.style import class_colour, figure_pixels, new_figure

K = torch.tensor([[200.0, 0.0, 160.0], [0.0, 200.0, 90.0], [0.0, 0.0, 1.0]])
# A camera at the ego origin looking along +x (forward): cam z = ego x, cam x = -ego y, cam y = -ego z.
EGO_FROM_CAM = make_transform(torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), torch.zeros(3))
CAM_FROM_EGO = rigid_inverse(EGO_FROM_CAM)


def real_rig(rig_file) -> tuple[CameraRig, list[str]]:
    """The n008 cameras as a one-sample CameraRig (ego frame = BEV frame here) and their names."""
    spec = load_rig(rig_file)
    intrinsics = torch.tensor([c.intrinsic for c in spec.cameras], dtype=torch.float32)[None]
    ego_from_cam = torch.stack([c.ego_from_sensor() for c in spec.cameras]).float()[None]
    w, h = spec.image_size_wh
    valid = torch.ones(1, len(spec.cameras), dtype=torch.bool)
    return CameraRig(intrinsics, ego_from_cam, (h, w), valid), [c.channel for c in spec.cameras]


def test_projection_matches_devkit_view_points(rig_file) -> None:
    """Every corner of a box in front of a real nuScenes camera lands where view_points puts it."""
    cameras, names = real_rig(rig_file)
    front = names.index("CAM_FRONT")
    intrinsics = cameras.intrinsics[0, front].double()
    cam_from_ego = rigid_inverse(cameras.ego_from_cam[0, front].double())
    box = torch.tensor([[15.0, 1.5, 0.8, 4.5, 1.9, 1.6, 0.4, 0.0, 0.0]], dtype=torch.float64)
    segments, keep = project_box_edges(box, intrinsics, cam_from_ego)
    assert keep.all()
    # The devkit's Box in the camera frame, projected with view_points (normalize=True).
    centre_cam = transform_points(cam_from_ego, box[:, :3])[0]
    ego_rotation = Quaternion(axis=[0, 0, 1], angle=float(box[0, 6]))
    cam_rotation = Quaternion(matrix=cam_from_ego[:3, :3].numpy(), atol=1e-6) * ego_rotation
    devkit_box = Box(centre_cam.numpy(), [1.9, 4.5, 1.6], cam_rotation)
    devkit_pixels = view_points(devkit_box.corners(), intrinsics.numpy(), normalize=True)[:2].T  # 8 2
    ours = np.zeros((8, 2))
    for e, (a, b) in enumerate(BOX_EDGES):
        ours[a], ours[b] = segments[0, e, 0].numpy(), segments[0, e, 1].numpy()
    np.testing.assert_allclose(ours, devkit_pixels, atol=1e-3)
    # What is drawn is those segments, in pixel coordinates of the image axes.
    figure = new_figure(400, 225)
    ax = figure.add_axes((0, 0, 1, 1))
    h, w = cameras.image_size
    draw_camera(ax, None, (h, w), intrinsics.float(), cameras.ego_from_cam[0, front], box.float(), torch.tensor([0]))
    drawn = ax.collections[0].get_segments()
    assert len(ax.collections) == 1 and len(drawn) == 12
    for segment, (a, b) in zip(drawn, BOX_EDGES):
        np.testing.assert_allclose(segment, devkit_pixels[[a, b]], atol=1e-2)


def test_clip_segments_against_slow_reference() -> None:
    """The clipped end lies on z = near and on the segment; kept segments equal the visible part."""
    torch.manual_seed(0)
    start, end = torch.randn(200, 3) * 5, torch.randn(200, 3) * 5
    near = 0.5
    a, b, keep = clip_segments(start, end, near)
    t = torch.linspace(0, 1, 20001)[:, None, None]
    samples = start + t * (end - start)  # t 200 3
    visible = samples[..., 2] >= near
    assert torch.equal(keep, visible.any(0) | (start[:, 2] >= near) | (end[:, 2] >= near))
    for i in torch.nonzero(keep).flatten().tolist():
        inside = samples[visible[:, i], i]
        # The visible part is one interval (z is linear along the segment): its ends are the clipped ends.
        assert torch.allclose(inside[0], a[i], atol=5e-3) and torch.allclose(inside[-1], b[i], atol=5e-3)
        assert a[i, 2] >= near - 1e-5 and b[i, 2] >= near - 1e-5


def camera_picture(boxes: torch.Tensor | None) -> np.ndarray:
    figure = new_figure(320, 180)
    ax = figure.add_axes((0, 0, 1, 1))
    draw_camera(ax, np.ones((180, 320, 3)), (180, 320), K, EGO_FROM_CAM, boxes, torch.tensor([0]))
    return figure_pixels(figure)


def test_box_behind_camera_is_not_drawn() -> None:
    behind = torch.tensor([[-10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0, 0.0, 0.0]])
    _, keep = project_box_edges(behind, K, CAM_FROM_EGO)
    assert not keep.any()
    empty = camera_picture(None)
    assert np.array_equal(camera_picture(behind), empty)
    in_front = behind * torch.tensor([-1.0, 1, 1, 1, 1, 1, 1, 1, 1])
    assert (np.abs(camera_picture(in_front).astype(int) - empty).max(-1) > 30).sum() > 50


def test_box_straddling_camera_is_clipped_not_wrapped() -> None:
    """A long box from behind to in front draws only edges on the visible side, all finite, none mirrored."""
    straddling = torch.tensor([[2.0, 0.0, 0.0, 10.0, 2.0, 1.5, 0.0, 0.0, 0.0]])  # x from -3 m to 7 m
    segments, keep = project_box_edges(straddling, K, CAM_FROM_EGO)
    assert keep[0, :4].all() and not keep[0, 4:8].any() and keep[0, 8:].all()  # front face, no back face, sides
    assert torch.isfinite(segments[keep]).all()
    # Corners left of the camera (+y) must stay left in the image (u < cx); wrapped projections would flip.
    corners = box_corners(straddling)[0]
    for e in range(8, 12):
        a, _ = BOX_EDGES[e]
        side = math.copysign(1.0, float(corners[a, 1]))
        assert ((segments[0, e, :, 0] - K[0, 2]) * side < 0).all()


def test_render_cameras_writes_mosaic(rig_file, tmp_path) -> None:
    cameras, names = real_rig(rig_file)
    h, w = cameras.image_size
    cameras = cameras.resized(160 / w, 90 / h, (90, 160))
    boxes = torch.tensor([[12.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0, 0.0, 0.0], [-12.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0, 0.0, 0.0]])
    images = torch.full((cameras.num_cameras, 3, 90, 160), 0.8)
    path = render_cameras(tmp_path / "cams.png", cameras, 0, images=images, names=names, boxes=boxes,
                          labels=torch.tensor([1, 1]), gt_boxes=boxes, tile_width_px=160)
    picture = imread(path)
    rows = len(camera_layout(names))
    assert picture.shape[:2] == (rows * (90 + 24), 3 * 160)
    colour = np.asarray(class_colour(1))
    assert (np.abs(picture[..., :3] - colour).max(-1) < 0.1).sum() > 10
