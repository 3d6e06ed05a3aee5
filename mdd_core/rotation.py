"""Rotation math: quaternions (w, x, y, z), rotation matrices, 6-D and Euler angles.

Conventions follow HumanML3D's ``common/quaternion.py`` (REFERENCE Appendix A.9):
quaternions are ``(w, x, y, z)``, ``qmul(q, r)`` is the Hamilton product ``q * r``,
``qrot(q, v)`` rotates ``v`` by ``q``, ``qinv`` negates the vector part (unit quaternions
only) and the 6-D representation is the first two matrix *columns* concatenated,
``[m00, m10, m20, m01, m11, m21]``.

Every function works on arrays of any leading shape (``(..., 4)``, ``(..., 3)``,
``(..., 3, 3)``, ``(..., 6)``) and broadcasts its two operands. The numpy functions keep
the input's float precision (float32 stays float32, float64 stays float64, anything else
becomes float64); the HumanML3D feature code casts to float32 where the reference does
(it runs these helpers in float32 torch), see ``representation.py``. The ``*_torch``
variants take and return ``torch.Tensor`` and are differentiable.

The quaternion formulas keep the reference's operation order, so a float32 evaluation
rounds as the reference does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = [
    "qmul", "qrot", "qinv", "qnormalize", "qbetween",
    "quaternion_to_matrix", "matrix_to_quaternion",
    "quaternion_to_cont6d", "matrix_to_cont6d", "cont6d_to_matrix", "cont6d_to_quaternion",
    "axis_angle_to_quaternion", "euler_to_quaternion", "quaternion_to_euler", "euler_to_matrix",
    "matrix_to_euler",
    "qmul_torch", "qrot_torch", "qinv_torch", "qnormalize_torch", "qbetween_torch",
    "quaternion_to_matrix_torch", "quaternion_to_cont6d_torch", "matrix_to_cont6d_torch",
    "cont6d_to_matrix_torch",
]  # fmt: skip


# --------------------------------------------------------------------------------------
# Backends: the formulas below are written once and run on numpy or torch.


class _Numpy:
    @staticmethod
    def stack(parts: list[Any]) -> np.ndarray:
        return np.stack(np.broadcast_arrays(*parts), axis=-1)

    @staticmethod
    def cat(parts: list[Any]) -> np.ndarray:
        shape = np.broadcast_shapes(*(p.shape[:-1] for p in parts))
        return np.concatenate([np.broadcast_to(p, shape + p.shape[-1:]) for p in parts], axis=-1)

    sqrt = staticmethod(np.sqrt)


class _Torch:
    @staticmethod
    def stack(parts: list[Any]) -> torch.Tensor:
        import torch

        return torch.stack(torch.broadcast_tensors(*parts), dim=-1)

    @staticmethod
    def cat(parts: list[Any]) -> torch.Tensor:
        import torch

        shape = torch.broadcast_shapes(*(p.shape[:-1] for p in parts))
        return torch.cat([p.expand(shape + p.shape[-1:]) for p in parts], dim=-1)

    @staticmethod
    def sqrt(x: torch.Tensor) -> torch.Tensor:
        return x.sqrt()


def _float(x: Any) -> np.ndarray:
    """``x`` as a float32 or float64 array (other dtypes become float64)."""
    a = np.asarray(x)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


def _check_last(x: Any, size: int, name: str) -> None:
    if x.shape[-1:] != (size,):
        raise ValueError(f"{name}: expected shape (..., {size}), got {tuple(x.shape)}")


def _cross(a: Any, b: Any, be: Any) -> Any:
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return be.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def _qmul(q: Any, r: Any, be: Any) -> Any:
    # The reference forms the outer product r_i * q_j and sums in this order.
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r0, r1, r2, r3 = r[..., 0], r[..., 1], r[..., 2], r[..., 3]
    w = r0 * q0 - r1 * q1 - r2 * q2 - r3 * q3
    x = r0 * q1 + r1 * q0 - r2 * q3 + r3 * q2
    y = r0 * q2 + r1 * q3 + r2 * q0 - r3 * q1
    z = r0 * q3 - r1 * q2 + r2 * q1 + r3 * q0
    return be.stack([w, x, y, z])


def _qrot(q: Any, v: Any, be: Any) -> Any:
    qvec = q[..., 1:]
    uv = _cross(qvec, v, be)
    uuv = _cross(qvec, uv, be)
    return v + 2 * (q[..., :1] * uv + uuv)


def _qinv(q: Any, be: Any) -> Any:
    return be.cat([q[..., :1], -q[..., 1:]])


def _qnormalize(q: Any, be: Any) -> Any:
    return q / be.sqrt((q * q).sum(-1))[..., None]


def _qbetween(v0: Any, v1: Any, be: Any) -> Any:
    v = _cross(v0, v1, be)
    w = be.sqrt((v0**2).sum(-1)[..., None] * (v1**2).sum(-1)[..., None]) + (v0 * v1).sum(-1)[..., None]
    return _qnormalize(be.cat([w, v]), be)


def _quaternion_to_matrix(q: Any, be: Any) -> Any:
    r, i, j, k = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    two_s = 2.0 / (q * q).sum(-1)
    m = be.stack([
        1 - two_s * (j * j + k * k), two_s * (i * j - k * r), two_s * (i * k + j * r),
        two_s * (i * j + k * r), 1 - two_s * (i * i + k * k), two_s * (j * k - i * r),
        two_s * (i * k - j * r), two_s * (j * k + i * r), 1 - two_s * (i * i + j * j),
    ])  # fmt: skip
    return m.reshape(m.shape[:-1] + (3, 3))


def _matrix_to_cont6d(m: Any, be: Any) -> Any:
    return be.cat([m[..., :, 0], m[..., :, 1]])


def _cont6d_to_matrix(d6: Any, be: Any) -> Any:
    # Gram-Schmidt as the reference: x from the first column, z = x × y_raw, y = z × x.
    x_raw, y_raw = d6[..., 0:3], d6[..., 3:6]
    x = x_raw / be.sqrt((x_raw * x_raw).sum(-1))[..., None]
    z = _cross(x, y_raw, be)
    z = z / be.sqrt((z * z).sum(-1))[..., None]
    y = _cross(z, x, be)
    return be.stack([x, y, z])  # columns x, y, z


# --------------------------------------------------------------------------------------
# numpy API


def qmul(q: Any, r: Any) -> np.ndarray:
    """Hamilton product ``q * r`` of quaternions ``(..., 4)``."""
    q, r = _float(q), _float(r)
    _check_last(q, 4, "q")
    _check_last(r, 4, "r")
    return _qmul(q, r, _Numpy)


def qrot(q: Any, v: Any) -> np.ndarray:
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``."""
    q, v = _float(q), _float(v)
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    return _qrot(q, v, _Numpy)


def qinv(q: Any) -> np.ndarray:
    """Inverse of unit quaternions (the conjugate)."""
    q = _float(q)
    _check_last(q, 4, "q")
    return _qinv(q, _Numpy)


def qnormalize(q: Any) -> np.ndarray:
    """Quaternions scaled to unit norm."""
    q = _float(q)
    _check_last(q, 4, "q")
    return _qnormalize(q, _Numpy)


def qbetween(v0: Any, v1: Any) -> np.ndarray:
    """The shortest-arc unit quaternion rotating direction ``v0`` onto ``v1`` (``(..., 3)``).

    ``normalize([|v0||v1| + v0·v1, v0 × v1])``; undefined for opposite vectors (the
    reference's formula, kept as is).
    """
    v0, v1 = _float(v0), _float(v1)
    _check_last(v0, 3, "v0")
    _check_last(v1, 3, "v1")
    return _qbetween(v0, v1, _Numpy)


def quaternion_to_matrix(q: Any) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions (need not be unit)."""
    q = _float(q)
    _check_last(q, 4, "q")
    return _quaternion_to_matrix(q, _Numpy)


def matrix_to_quaternion(m: Any) -> np.ndarray:
    """Unit quaternions with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Uses the numerically best of the four classic formulas per matrix (largest of
    ``w, x, y, z``), so it is accurate near 180° rotations too.
    """
    m = _float(m)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m: expected shape (..., 3, 3), got {m.shape}")
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 * (w², x², y², z²) from the diagonal; pick the largest to divide by.
    sq = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = np.argmax(sq, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(sq, best[..., None], -1)[..., 0], 1e-300))
    d21, d12 = m[..., 2, 1] - m[..., 1, 2], m[..., 2, 1] + m[..., 1, 2]
    d02, d20 = m[..., 0, 2] - m[..., 2, 0], m[..., 0, 2] + m[..., 2, 0]
    d10, d01 = m[..., 1, 0] - m[..., 0, 1], m[..., 1, 0] + m[..., 0, 1]
    candidates = np.stack([
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, d01 / s, d20 / s], -1),
        np.stack([d02 / s, d01 / s, s / 4, d12 / s], -1),
        np.stack([d10 / s, d20 / s, d12 / s, s / 4], -1),
    ], -2)  # fmt: skip
    q = np.take_along_axis(candidates, best[..., None, None], -2)[..., 0, :]
    q = np.where(q[..., :1] < 0, -q, q)
    return _qnormalize(q, _Numpy)


def quaternion_to_cont6d(q: Any) -> np.ndarray:
    """6-D representation ``(..., 6)``: the first two rotation-matrix columns."""
    return _matrix_to_cont6d(quaternion_to_matrix(q), _Numpy)


def matrix_to_cont6d(m: Any) -> np.ndarray:
    """6-D representation ``(..., 6)`` of rotation matrices: columns 0 and 1."""
    m = _float(m)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m: expected shape (..., 3, 3), got {m.shape}")
    return _matrix_to_cont6d(m, _Numpy)


def cont6d_to_matrix(d6: Any) -> np.ndarray:
    """Rotation matrices from 6-D vectors by Gram-Schmidt (as HumanML3D)."""
    d6 = _float(d6)
    _check_last(d6, 6, "d6")
    return _cont6d_to_matrix(d6, _Numpy)


def cont6d_to_quaternion(d6: Any) -> np.ndarray:
    """Unit quaternions (``w >= 0``) from 6-D vectors."""
    return matrix_to_quaternion(cont6d_to_matrix(d6))


def axis_angle_to_quaternion(axis_angle: Any) -> np.ndarray:
    """Quaternions from rotation vectors ``(..., 3)`` (axis times angle in radians)."""
    e = _float(axis_angle)
    _check_last(e, 3, "axis_angle")
    theta = np.sqrt((e * e).sum(-1, keepdims=True))
    # sin(θ/2)/θ written with sinc, stable at θ = 0.
    return np.concatenate([np.cos(theta / 2), 0.5 * np.sinc(theta / (2 * np.pi)) * e], -1)


# --------------------------------------------------------------------------------------
# Euler angles, as scipy.spatial.transform.Rotation names them: ``order`` is three
# distinct axes; upper case ("ZXY") = intrinsic (R = R_Z(a0) R_X(a1) R_Y(a2), the BVH
# channel convention), lower case ("zxy") = extrinsic (R = R_Y(a2) R_X(a1) R_Z(a0)).
# angles[..., i] is the angle about order[i]. Unlike HumanML3D's euler_to_quaternion,
# angles are in order-of-application, not indexed by x, y, z.

_AXIS = {"x": 0, "y": 1, "z": 2}


def _parse_order(order: str) -> tuple[tuple[int, int, int], bool]:
    if not isinstance(order, str) or len(order) != 3 or not (order.isupper() or order.islower()):
        raise ValueError(f"order={order!r}: expected three axes, all upper case (intrinsic) or all lower case")
    axes = tuple(_AXIS.get(c, -1) for c in order.lower())
    if -1 in axes:
        raise ValueError(f"order={order!r}: axes must be x, y or z")
    if len(set(axes)) != 3:
        raise ValueError(f"order={order!r}: only Tait-Bryan orders (three different axes) are supported")
    return axes, order.isupper()  # type: ignore[return-value]


def euler_to_quaternion(angles: Any, order: str, degrees: bool = False) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` from Euler angles ``(..., 3)`` (scipy's convention)."""
    a = _float(angles)
    _check_last(a, 3, "angles")
    axes, intrinsic = _parse_order(order)
    if degrees:
        a = np.deg2rad(a)
    q = None
    for i, axis in enumerate(axes):
        half = a[..., i] / 2
        parts = [np.cos(half), np.zeros_like(half), np.zeros_like(half), np.zeros_like(half)]
        parts[1 + axis] = np.sin(half)
        qi = np.stack(parts, -1)
        if q is None:
            q = qi
        else:
            q = _qmul(q, qi, _Numpy) if intrinsic else _qmul(qi, q, _Numpy)
    return q


def euler_to_matrix(angles: Any, order: str, degrees: bool = False) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from Euler angles (scipy's convention)."""
    return quaternion_to_matrix(euler_to_quaternion(angles, order, degrees))


def matrix_to_euler(m: Any, order: str, degrees: bool = False) -> np.ndarray:
    """Euler angles ``(..., 3)`` of rotation matrices (scipy's convention).

    The middle angle lies in [-90°, 90°]. At gimbal lock (middle angle ±90°) the third
    angle is set to 0, as scipy does.
    """
    m = _float(m)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m: expected shape (..., 3, 3), got {m.shape}")
    axes, intrinsic = _parse_order(order)
    if not intrinsic:  # extrinsic abc == intrinsic CBA with the angles reversed
        return matrix_to_euler(m, order[::-1].upper(), degrees)[..., ::-1].copy()
    i, j, k = axes
    s = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    sin_b = np.clip(s * m[..., i, k], -1.0, 1.0)
    b = np.arcsin(sin_b)
    cos_b = np.sqrt(np.maximum(1.0 - sin_b * sin_b, 0.0))
    locked = cos_b < 1e-7
    a = np.where(locked, np.arctan2(s * m[..., k, j], m[..., j, j]), np.arctan2(-s * m[..., j, k], m[..., k, k]))
    c = np.where(locked, 0.0, np.arctan2(-s * m[..., i, j], m[..., i, i]))
    out = np.stack([a, b, c], -1).astype(m.dtype, copy=False)
    return np.rad2deg(out) if degrees else out


def quaternion_to_euler(q: Any, order: str, degrees: bool = False) -> np.ndarray:
    """Euler angles ``(..., 3)`` of quaternions (scipy's convention)."""
    return matrix_to_euler(quaternion_to_matrix(q), order, degrees)


# --------------------------------------------------------------------------------------
# torch API (training-side recovery and losses)


def qmul_torch(q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q * r`` (torch)."""
    _check_last(q, 4, "q")
    _check_last(r, 4, "r")
    return _qmul(q, r, _Torch)


def qrot_torch(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v`` by unit quaternions ``q`` (torch)."""
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    return _qrot(q, v, _Torch)


def qinv_torch(q: torch.Tensor) -> torch.Tensor:
    """Inverse of unit quaternions (torch)."""
    _check_last(q, 4, "q")
    return _qinv(q, _Torch)


def qnormalize_torch(q: torch.Tensor) -> torch.Tensor:
    """Quaternions scaled to unit norm (torch)."""
    _check_last(q, 4, "q")
    return _qnormalize(q, _Torch)


def qbetween_torch(v0: torch.Tensor, v1: torch.Tensor) -> torch.Tensor:
    """Shortest-arc quaternion rotating ``v0`` onto ``v1`` (torch)."""
    _check_last(v0, 3, "v0")
    _check_last(v1, 3, "v1")
    return _qbetween(v0, v1, _Torch)


def quaternion_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of quaternions (torch)."""
    _check_last(q, 4, "q")
    return _quaternion_to_matrix(q, _Torch)


def quaternion_to_cont6d_torch(q: torch.Tensor) -> torch.Tensor:
    """6-D representation of quaternions (torch)."""
    return _matrix_to_cont6d(quaternion_to_matrix_torch(q), _Torch)


def matrix_to_cont6d_torch(m: torch.Tensor) -> torch.Tensor:
    """6-D representation of rotation matrices (torch)."""
    return _matrix_to_cont6d(m, _Torch)


def cont6d_to_matrix_torch(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from 6-D vectors by Gram-Schmidt (torch)."""
    _check_last(d6, 6, "d6")
    return _cont6d_to_matrix(d6, _Torch)
