"""Camera views with 3D boxes projected, every edge clipped at the near plane before projecting.

A box edge is a 3D segment in the camera frame (OpenCV: z forward). The part with
z < near is cut away *before* the perspective division, so an edge that passes behind
the camera is drawn up to where it leaves the view instead of wrapping around through
infinity; a box entirely behind the camera draws nothing.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from torch import Tensor

from ego3rt.geometry.boxes import box_corners
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.transforms import rigid_inverse, transform_points
from ego3rt.viz.style import GT_COLOUR, class_colour, house_style, new_figure, save_figure

# The 12 edges between corners in devkit order: front face 0-3, back face 4-7, then the four sides.
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))
FRONT_EDGES = 4  # the first four edges outline the front face (+l/2), drawn thicker
NEAR = 0.1  # metres: the clipping plane z = NEAR in camera coordinates

# nuScenes cameras in the usual 2 x 3 mosaic (front row, back row seen as if turning round).
NUSCENES_LAYOUT = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))


def clip_segments(start: Tensor, end: Tensor, near: float = NEAR) -> tuple[Tensor, Tensor, Tensor]:
    """Clip camera-frame segments to the half-space z >= near.

    start, end: (..., 3). returns (start', end', keep (...)): keep is False where both ends are
    behind the plane; otherwise the end behind the plane is moved along the segment onto z = near.
    """
    if start.shape != end.shape or start.shape[-1] != 3:
        raise ValueError(f"start, end: expected equal shapes (..., 3), got {tuple(start.shape)} and {tuple(end.shape)}")
    z0, z1 = start[..., 2:3], end[..., 2:3]
    keep = (z0[..., 0] >= near) | (z1[..., 0] >= near)
    # t where the segment meets z = near; only used where exactly one end is behind.
    t = ((near - z0) / torch.where((z1 - z0).abs() > 0, z1 - z0, torch.ones_like(z0))).clamp(0, 1)
    crossing = start + t * (end - start)
    start = torch.where(z0 < near, crossing, start)
    end = torch.where(z1 < near, crossing, end)
    return start, end, keep


def project_box_edges(boxes: Tensor, intrinsics: Tensor, cam_from_ego: Tensor,
                      near: float = NEAR) -> tuple[Tensor, Tensor]:
    """Pixel segments of every box edge in one camera.

    boxes: (K, 9 or 7) in the ego/BEV frame; intrinsics: (3, 3); cam_from_ego: (4, 4).
    returns segments (K, 12, 2, 2) as [edge, end, (u, v)] and keep (K, 12) bool (False: behind the camera).
    """
    if intrinsics.shape != (3, 3) or cam_from_ego.shape != (4, 4):
        raise ValueError(f"intrinsics, cam_from_ego: expected (3, 3) and (4, 4), "
                         f"got {tuple(intrinsics.shape)}, {tuple(cam_from_ego.shape)}")
    corners_cam = transform_points(cam_from_ego.double(), box_corners(boxes.double()))  # k 8 3
    edges = torch.tensor(BOX_EDGES)
    start, end, keep = clip_segments(corners_cam[:, edges[:, 0]], corners_cam[:, edges[:, 1]], near)  # k 12 3
    ends = torch.stack([start, end], dim=2)  # k 12 2 3
    uvw = ends @ intrinsics.double().T
    pixels = uvw[..., :2] / uvw[..., 2:3].clamp(min=near * 1e-3)
    return pixels.float(), keep


def draw_camera_boxes(ax: Axes, boxes: Tensor, labels: Tensor | None, intrinsics: Tensor, cam_from_ego: Tensor,
                      ground_truth: bool = False, linewidth: float = 1.0) -> int:
    """Draw projected boxes on an image axes (pixels, v down) as one LineCollection of every kept edge
    (front-face edges twice as wide). Returns how many boxes drew any edge."""
    boxes = torch.as_tensor(boxes).detach().float().cpu()
    if len(boxes) == 0:
        return 0
    segments, keep = project_box_edges(boxes, intrinsics.detach().cpu(), cam_from_ego.detach().cpu())  # k 12 2 2, k 12
    if not keep.any():
        return 0
    if ground_truth or labels is None:
        colours = np.tile(np.asarray(GT_COLOUR), (len(boxes), 1))
    else:
        colours = np.asarray([class_colour(int(label)) for label in labels])  # k 3
    front = torch.arange(len(BOX_EDGES)) < FRONT_EDGES  # 12
    widths = torch.where(front, 2.0 * linewidth, linewidth).expand_as(keep)  # k 12
    box_of_edge = torch.arange(len(boxes))[:, None].expand_as(keep)  # k 12
    ax.add_collection(LineCollection(segments[keep].numpy(), colors=colours[box_of_edge[keep].numpy()],
                                     linewidths=widths[keep].numpy(), linestyles="--" if ground_truth else "-",
                                     capstyle="butt"))
    return int(keep.any(dim=1).sum())


def draw_camera(ax: Axes, image: np.ndarray | None, image_size: tuple[int, int], intrinsics: Tensor, ego_from_cam: Tensor,
                boxes: Tensor | None = None, labels: Tensor | None = None, gt_boxes: Tensor | None = None,
                title: str | None = None) -> None:
    """One camera: the image (H, W, 3) in [0, 1] (or None: grey) with boxes clipped to the picture.

    image_size (H, W): the part of the image shown (e.g. without its padding), from the top left.
    """
    h, w = image_size
    if image is not None:
        image = image[:h, :w]
    ax.imshow(np.full((h, w, 3), 0.5) if image is None else np.clip(image, 0, 1), extent=(0, w, h, 0),
              interpolation="bilinear")
    cam_from_ego = rigid_inverse(ego_from_cam.detach().cpu().double())
    if gt_boxes is not None:
        draw_camera_boxes(ax, gt_boxes, None, intrinsics, cam_from_ego, ground_truth=True)
    if boxes is not None:
        draw_camera_boxes(ax, boxes, labels, intrinsics, cam_from_ego)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)


def camera_layout(names: list[str]) -> list[list[int | None]]:
    """Rows of camera indices: the nuScenes 2 x 3 mosaic when the names allow it, else rows of 3."""
    if set(names) <= {n for row in NUSCENES_LAYOUT for n in row} and len(names) > 1:
        rows = [[names.index(n) if n in names else None for n in row] for row in NUSCENES_LAYOUT]
        return [row for row in rows if any(i is not None for i in row)]
    cols = min(3, len(names))
    return [[i if i < len(names) else None for i in range(r * cols, (r + 1) * cols)] for r in range(math.ceil(len(names) / cols))]


@house_style
def render_cameras(path: str | Path, cameras: CameraRig, sample: int, *, images: Tensor | None = None,
                   names: list[str] | None = None, boxes: Tensor | None = None, labels: Tensor | None = None,
                   gt_boxes: Tensor | None = None, tile_width_px: int = 480,
                   content_hw: tuple[int, int] | None = None) -> Path:
    """Write every valid camera of batch element ``sample`` with projected boxes.

    images: (N, 3, H, W) in [0, 1] (already un-normalised) or None; boxes / gt_boxes (K, 9) in the BEV frame;
    content_hw: the (H, W) to show from the top left (default: the rig's whole, possibly padded, image).
    """
    n = cameras.num_cameras
    names = list(names) if names is not None else [f"camera {i}" for i in range(n)]
    if len(names) != n:
        raise ValueError(f"names: expected {n} camera names, got {len(names)}")
    valid = cameras.valid[sample].tolist()
    layout = camera_layout([nm for nm, ok in zip(names, valid) if ok])
    index = [i for i, ok in enumerate(valid) if ok]
    h, w = content_hw or cameras.image_size
    tile_h = round(tile_width_px * h / w)
    rows, cols = len(layout), max(len(r) for r in layout)
    figure = new_figure(cols * tile_width_px, rows * (tile_h + 24))
    for r, row in enumerate(layout):
        for c, slot in enumerate(row):
            if slot is None:
                continue
            i = index[slot]
            ax = figure.add_axes((c / cols, 1 - (r + 1) / rows, 1 / cols, tile_h / (tile_h + 24) / rows))
            image = None if images is None else images[i].detach().float().cpu().permute(1, 2, 0).numpy()
            draw_camera(ax, image, (h, w), cameras.intrinsics[sample, i], cameras.ego_from_cam[sample, i],
                        boxes, labels, gt_boxes, title=names[i])
    return save_figure(figure, path)
