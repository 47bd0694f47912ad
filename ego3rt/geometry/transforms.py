"""Rigid transforms and quaternions in batched torch (conventions: :mod:`ego3rt.geometry`)."""

from __future__ import annotations

import torch
from torch import Tensor


def matrix_from_quaternion(q: Tensor) -> Tensor:
    """Rotation matrices from quaternions (w, x, y, z).

    q: (..., 4), need not be normalised (it is normalised here).
    returns: (..., 3, 3)
    """
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def quaternion_from_matrix(rotation: Tensor) -> Tensor:
    """Quaternions (w, x, y, z) with w >= 0 from rotation matrices.

    rotation: (..., 3, 3) proper rotations.
    returns: (..., 4), unit norm.

    Shepperd's method: pick the largest of (w, x, y, z) from the diagonal to stay
    numerically stable, then read the other three off the off-diagonal terms.
    """
    m = rotation
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    candidates = torch.stack(
        [
            torch.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # ... 4 4: row k is 4 q_k q (one of them, k = argmax |q_k|, is well conditioned)
    diag = torch.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = diag.argmax(dim=-1, keepdim=True)  # ... 1
    q = torch.gather(candidates, -2, best[..., None].expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def make_transform(rotation: Tensor, translation: Tensor) -> Tensor:
    """4x4 transforms from rotations (..., 3, 3) or quaternions (..., 4) and translations (..., 3)."""
    if rotation.shape[-1] == 4 and rotation.dim() == translation.dim():
        rotation = matrix_from_quaternion(rotation)
    out = torch.zeros(*rotation.shape[:-2], 4, 4, dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1
    return out


def rigid_inverse(a_from_b: Tensor) -> Tensor:
    """b_from_a for rigid a_from_b (..., 4, 4), using R^T instead of a general inverse."""
    rotation_t = a_from_b[..., :3, :3].transpose(-1, -2)
    return make_transform(rotation_t, -(rotation_t @ a_from_b[..., :3, 3:]).squeeze(-1))


def compose(*transforms: Tensor) -> Tensor:
    """compose(a_from_b, b_from_c, c_from_d) = a_from_d (batched matmul, right to left)."""
    out = transforms[0]
    for t in transforms[1:]:
        out = out @ t
    return out


def transform_points(a_from_b: Tensor, points_b: Tensor) -> Tensor:
    """Apply a_from_b (..., 4, 4) to points (..., P, 3); returns (..., P, 3)."""
    return points_b @ a_from_b[..., :3, :3].transpose(-1, -2) + a_from_b[..., None, :3, 3]


def check_rigid(a_from_b: Tensor, name: str, atol: float = 1e-4) -> None:
    """Raise ValueError naming ``name`` unless a_from_b (..., 4, 4) is a finite proper rigid transform."""
    if a_from_b.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got {tuple(a_from_b.shape)}")
    if not torch.isfinite(a_from_b).all():
        raise ValueError(f"{name}: contains NaN or inf")
    r = a_from_b[..., :3, :3].double()
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    orth_err = (r @ r.transpose(-1, -2) - eye).abs().amax() if r.numel() else torch.tensor(0.0)
    if orth_err > atol or (r.numel() and (torch.linalg.det(r) < 0).any()):
        raise ValueError(f"{name}: rotation part is not a proper rotation (|R R^T - I| = {float(orth_err):.2e})")
    bottom = a_from_b[..., 3, :].double()
    expected = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=bottom.dtype, device=bottom.device)
    if bottom.numel() and (bottom - expected).abs().amax() > atol:
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1]")


def yaw_from_matrix(rotation: Tensor) -> Tensor:
    """Heading about +z (from +x towards +y) of the rotated x axis; rotation (..., 3, 3) -> (...)."""
    return torch.atan2(rotation[..., 1, 0], rotation[..., 0, 0])


def matrix_from_yaw(yaw: Tensor) -> Tensor:
    """Rotations about +z by yaw (...,) -> (..., 3, 3)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(*yaw.shape, 3, 3)
