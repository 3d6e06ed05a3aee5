"""Up axis, facing and floor of an imported take, inferred or as the user says.

The project's frame is HumanML3D's: right-handed, Y up, the subject's left at +X when it faces
+Z. Files come Y-up (most BVH exporters, CMU) or Z-up (3ds Max, Animated Drawings' FAIR1,
Blender exports), rarely anything else. :func:`infer_up` reads the up axis off the motion:
the mean vector from the ankles to the head over the take (a person is upright most of the
time; the feet are where gravity pulls), and reports how clear the answer was.
"""

from __future__ import annotations

import numpy as np

from mdd_core.skeleton import SMPL22_JOINT_NAMES

AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
_J = SMPL22_JOINT_NAMES.index
FEET = [_J("L_ankle"), _J("R_ankle"), _J("L_foot"), _J("R_foot")]

# Rotations R with R @ up = +Y (proper rotations: no mirroring).
_TO_Y_UP = {
    "+y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),  # 180 degrees about X
    "+z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # -90 degrees about X: (x, y, z) -> (x, z, -y)
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "+x": np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]]),  # +90 degrees about Z: (x, y, z) -> (-y, x, z)
    "-x": np.array([[0, 1.0, 0], [-1, 0, 0], [0, 0, 1]]),
}
# Rotations about Y that turn the named facing direction into +Z.
_TO_FORWARD_Z = {
    "+z": np.eye(3),
    "-z": np.diag([-1.0, 1.0, -1.0]),
    "+x": np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]),
    "-x": np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]),
}


def normalise_axis(value: str, allowed: tuple[str, ...] = AXES) -> str:
    """``'y'`` -> ``'+y'``, ``'-Z'`` -> ``'-z'``; ValueError for anything else."""
    v = value.strip().lower()
    v = v if v[:1] in "+-" else "+" + v
    if v not in allowed:
        raise ValueError(f"{value!r} is not an axis ({', '.join(a.lstrip('+') for a in allowed)})")
    return v


def infer_up(smpl: np.ndarray) -> tuple[str, float]:
    """The up axis of (T, 22, 3) SMPL-22 joints in any units, and its share of the ankle-to-head vector.

    The share is |component| / norm of the mean ankle->head vector: 1.0 for a figure standing
    exactly along an axis, under 0.6 when the take is mostly lying or the rig is tilted.
    """
    ankles = smpl[:, [_J("L_ankle"), _J("R_ankle")]].mean(axis=1)
    v = (smpl[:, _J("head")] - ankles).mean(axis=0)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm == 0:
        return "+y", 0.0
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] > 0 else "-") + "xyz"[k], float(abs(v[k]) / norm)


def to_y_up(points: np.ndarray, up: str) -> np.ndarray:
    """(..., 3) points with ``up`` turned to +Y."""
    up = normalise_axis(up)
    return points if up == "+y" else points @ _TO_Y_UP[up].T


def to_forward_z(points: np.ndarray, forward: str) -> np.ndarray:
    """(..., 3) Y-up points turned about Y so that ``forward`` (+z, -z, +x, -x) becomes +Z."""
    forward = normalise_axis(forward, ("+x", "-x", "+z", "-z"))
    return points if forward == "+z" else points @ _TO_FORWARD_Z[forward].T


def floor_offset(smpl: np.ndarray) -> float:
    """Height of the lowest foot joint (ankles, toes) over the take: subtract it to stand on y = 0."""
    return float(smpl[:, FEET, 1].min())
