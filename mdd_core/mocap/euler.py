"""Euler angles to rotation matrices, vectorised over frames (numpy, float64)."""

from __future__ import annotations

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, radians: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about one of the axes ``"X"``, ``"Y"``, ``"Z"`` (right-handed)."""
    c = np.cos(radians)
    s = np.sin(radians)
    out = np.zeros(radians.shape + (3, 3), dtype=np.float64)
    i = _AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(degrees: np.ndarray, order: str) -> np.ndarray:
    """Matrices (T, 3, 3) for angles (T, len(order)) applied in the order they are written.

    ``order`` is the written axis order, e.g. ``"ZYX"`` for BVH ``Zrotation Yrotation
    Xrotation``: the result is ``Rz @ Ry @ Rx`` (the first written axis is outermost), which
    is the BVH convention and equals the ASF convention read backwards (ASF ``axis XYZ``
    means ``Rz @ Ry @ Rx`` too; callers reverse ASF orders before calling).
    """
    degrees = np.asarray(degrees, dtype=np.float64)
    if degrees.ndim != 2 or degrees.shape[1] != len(order):
        raise ValueError(f"angles of shape {degrees.shape} do not match rotation order {order!r}")
    radians = np.deg2rad(degrees)
    out = np.broadcast_to(np.eye(3), (degrees.shape[0], 3, 3)).copy()
    for n, axis in enumerate(order):
        out = out @ axis_rotation(axis, radians[:, n])
    return out
