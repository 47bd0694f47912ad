"""Tracing the eyes back into the cameras: reference points and the visibility set.

An eye is visible in a camera of its own sample when it projects with depth > 1e-5 inside the
(padded) image (``CameraRig.project``). An eye visible in no camera attends to every valid camera
of its sample (official behaviour); padding cameras are never attended.
"""

from __future__ import annotations

from torch import Tensor

from ego3rt.geometry.camera_rig import CameraRig

# Reference points far outside the image are clamped here (unit coordinates): they still read zeros,
# and the offsets added to them stay finite.
OUTSIDE = 2.0


def trace_back(eyes: Tensor, cameras: CameraRig) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """eyes (Q, 3) ego-frame positions, or (Q, Z, 3): each eye at Z heights.

    returns reference (B, N, Q, 2) unit image coordinates (u / W, v / H of the padded image), or
    (B, N, Q, Z, 2); visible (B, N, Q) bool (at any of its heights), attend (B, N, Q) bool (visible,
    or every valid camera for eyes seen nowhere); depth (B, N, Q) or (B, N, Q, Z) each eye's camera z
    in metres (negative behind the camera).
    """
    b = cameras.batch_size
    points = eyes.reshape(-1, 3)[None].expand(b, -1, -1).to(cameras.intrinsics.dtype)
    pixels, depth, visible = cameras.project(points)  # b n (q z) 2, b n (q z), b n (q z)
    h, w = cameras.image_size
    reference = pixels / pixels.new_tensor([w, h])
    reference = reference.clamp(-OUTSIDE, 1 + OUTSIDE).nan_to_num(-OUTSIDE)
    if eyes.dim() == 3:
        reference = reference.unflatten(2, eyes.shape[:2])  # b n q z 2
        depth = depth.unflatten(2, eyes.shape[:2])  # b n q z
        visible = visible.unflatten(2, eyes.shape[:2]).any(-1)  # b n q
    seen_nowhere = ~visible.any(dim=1, keepdim=True)  # b 1 q
    attend = visible | (seen_nowhere & cameras.valid[:, :, None])
    return reference, visible, attend, depth
