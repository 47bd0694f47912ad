"""Every coordinate convention of ego3rt, drawn once.

Frames (all right-handed, metres)::

    global                  the map frame of nuScenes (x east, y north, z up).

    ego (= BEV frame)       x forward, y left, z up; z = 0 on the ground.
                                    x
                                    ^
                                    |   yaw > 0 turns +x towards +y
                              y <---+        (counter-clockwise seen from above)
                                  (z up, out of the page)
                            The BEV frame of this project is the ego frame at the
                            timestamp of the sample's LIDAR_TOP key frame.

    lidar (LIDAR_TOP)       nuScenes' roof lidar: yawed about -90 deg from ego, so its
                            +y axis points forward and +x to the right.

    camera (OpenCV)         x right, y down, z forward (the optical axis).
                                  z (forward)
                                 /
                                +---> x (right)
                                |
                                v y (down)

    image pixels            u right, v down, continuous: pixel (i, j) covers
                            [i, i+1) x [j, j+1), its centre is (i + 0.5, j + 0.5).
                            [u, v, 1]^T ~ K @ p_cam.  This is the convention of
                            ``grid_sample(align_corners=False)``: u_norm = 2 u / W - 1.

Transforms are 4x4 homogeneous matrices named ``a_from_b``: they map points
expressed in frame b to frame a, so chains read right to left::

    bev_from_cam = bev_from_global @ global_from_ego_cam @ ego_cam_from_cam

Rotations are quaternions (w, x, y, z), as nuScenes stores them.

Boxes (see :mod:`ego3rt.geometry.boxes`)::

    nuScenes size order:  (w, l, h)   = (width, length, height)
    ego3rt box order:     (x, y, z, l, w, h, yaw, vx, vy)
                           l is the extent along the heading (the box's own +x axis),
                           w across it (the box's +y axis), h along +z; (x, y, z) is
                           the box centre; yaw is the heading about +z from +x to +y.

BEV tensors (see :mod:`ego3rt.geometry.grid`) are indexed ``[..., iy, ix]``:
columns ix increase along +x (forward), rows iy along +y (left), and cell
(iy, ix) has its centre at (x_min + (ix + 0.5) res, y_min + (iy + 0.5) res).
This is also the orientation of ``NuScenesMap.get_map_mask`` with
``patch_angle = ego yaw in degrees``.

Imaginary eyes live on a polar grid (see :mod:`ego3rt.geometry.grid`), tensors
indexed ``[..., i, c]``: ring i = 0..R-1 at radius rho_i = (i + 1) / R * rho_max,
ray c = 0..S-1 at angle theta_c = 2 pi c / S measured from +x towards +y.
"""

from ego3rt.geometry.transforms import (
    compose,
    make_transform,
    quaternion_from_matrix,
    matrix_from_quaternion,
    rigid_inverse,
    transform_points,
    check_rigid,
)
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.grid import BevGrid, PolarGrid

__all__ = [
    "BevGrid",
    "CameraRig",
    "PolarGrid",
    "check_rigid",
    "compose",
    "make_transform",
    "matrix_from_quaternion",
    "quaternion_from_matrix",
    "rigid_inverse",
    "transform_points",
]
