"""Unit quaternions and rotation matrices on torch, batched over leading dimensions.

Quaternions are (w, x, y, z) and represent the rotation ``R = quat_to_matrix(q)`` acting on
column vectors. Every function accepts float32 and float64 and returns the input dtype.
"""

import torch
from torch import Tensor


def quat_normalize(q: Tensor) -> Tensor:
    """Scale quaternions to unit norm and choose the representative with w >= 0.

    Args:
        q: [..., 4] quaternions (w, x, y, z), any non-zero norm.

    Returns:
        [..., 4] unit quaternions with non-negative w.
    """
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices of unit quaternions.

    Args:
        q: [..., 4] quaternions (w, x, y, z); normalised here.

    Returns:
        [..., 3, 3] rotation matrices.
    """
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit quaternions (w >= 0) of rotation matrices, stable for every rotation angle.

    Uses the largest of the four candidate denominators (Shepperd's method) per matrix.

    Args:
        R: [..., 3, 3] rotation matrices.

    Returns:
        [..., 4] unit quaternions (w, x, y, z) with w >= 0.
    """
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidates, each exact when its leading component is the largest.
    cand_w = torch.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                          m[..., 1, 0] - m[..., 0, 1]], dim=-1)
    cand_x = torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                          m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], dim=-1)
    cand_y = torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                          1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], dim=-1)
    cand_z = torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                          m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], dim=-1)
    cands = torch.stack([cand_w, cand_x, cand_y, cand_z], dim=-2)  # [..., 4, 4]
    lead = torch.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                        1 - m00 - m11 + m22], dim=-1)
    best = lead.argmax(dim=-1)
    idx = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(cands, -2, idx).squeeze(-2)
    return quat_normalize(q)


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (the rotation b followed by a).

    Args:
        a: [..., 4] quaternions (w, x, y, z).
        b: [..., 4] quaternions (w, x, y, z), broadcastable with ``a``.

    Returns:
        [..., 4] product quaternions.
    """
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_slerp(q0: Tensor, q1: Tensor, alpha: Tensor) -> Tensor:
    """Spherical linear interpolation along the shorter arc.

    Args:
        q0: [..., 4] unit quaternions (w, x, y, z) at alpha = 0.
        q1: [..., 4] unit quaternions at alpha = 1.
        alpha: [...] interpolation parameters, usually in [0, 1].

    Returns:
        [..., 4] unit quaternions.
    """
    dot = (q0 * q1).sum(-1)
    q1 = torch.where(dot[..., None] < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.arccos(dot)
    sin_theta = torch.sin(theta)
    small = sin_theta < 1e-6
    safe_sin = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    w0 = torch.where(small, 1 - alpha, torch.sin((1 - alpha) * theta) / safe_sin)
    w1 = torch.where(small, alpha, torch.sin(alpha * theta) / safe_sin)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / torch.linalg.norm(q, dim=-1, keepdim=True)
