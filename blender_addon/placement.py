"""Where a motion goes in the world, and so in a target armature's own space, without ``bpy``.

Rigs come out of importers with their axis conversion on the object: Blender's FBX importer
leaves a Maya/Mixamo character rotated 90° about X with scale 0.01 (its bones are Y-up
centimetres), glTF puts a quaternion on the object, and a rig may be parented to anything.
So the motion is placed in world space first, from what the user sees there:

* upright along world +Z, whatever the object's rotation;
* turned about world Z so the motion's left (+X in HumanML3D) is the rig's left at rest
  (its hips), i.e. it faces where the character faces;
* the pelvis path scaled about the object's world origin (the leg-length ratio for a
  retarget, 1 for a rig built from the motion), which is where the motion's floor goes;

and then taken into the armature's space through the inverse of its world matrix.
"""

from __future__ import annotations

import numpy as np

from . import posemath as pm
from . import retarget_math as rm

__all__ = ["to_world", "to_local", "facing_yaw", "world_motion", "armature_motion", "leg_scale"]


def to_world(matrix_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Armature-space points (..., 3) -> world, through a 4x4 world matrix."""
    m = np.asarray(matrix_world, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]


def to_local(matrix_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points (..., 3) -> armature space; ValueError for a degenerate (zero-scale) matrix."""
    m = np.asarray(matrix_world, dtype=np.float64)
    if abs(np.linalg.det(m[:3, :3])) < 1e-15:
        raise ValueError("the armature object's world matrix has a zero scale")
    return (np.asarray(points, dtype=np.float64) - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T


def _snapped(v: np.ndarray, tolerance_deg: float = 20.0) -> np.ndarray:
    """Unit ``v``, snapped to the nearest signed axis when within ``tolerance_deg`` of it."""
    u = v / np.linalg.norm(v)
    k = int(np.argmax(np.abs(u)))
    if abs(u[k]) >= np.cos(np.radians(tolerance_deg)):
        out = np.zeros(3)
        out[k] = np.sign(u[k])
        return out
    return u


def facing_yaw(rest_heads: np.ndarray, matrix_world: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) about world Z taking +X (the motion's left, Blender axes) to the rig's left.

    The rig's left is its right-to-left hip vector at rest (armature space), snapped to the
    armature's nearest axis when close to one (rigs are modelled along axes; slightly
    uneven hips must not turn the motion), taken to world space and onto the floor. A rig
    whose hips point straight up gives no heading: the identity.
    """
    left = np.asarray(rest_heads[pm.L_HIP] - rest_heads[pm.R_HIP], dtype=np.float64)
    if np.linalg.norm(left) < 1e-12:
        return np.eye(3)
    left = np.asarray(matrix_world, dtype=np.float64)[:3, :3] @ _snapped(left)
    x, y = left[0], left[1]
    norm = np.hypot(x, y)
    if norm < 1e-6 * float(np.linalg.norm(left)):
        return np.eye(3)
    c, s = x / norm, y / norm
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_motion(joints_y: np.ndarray, matrix_world: np.ndarray, rest_heads: np.ndarray, *,
                 scale: float = 1.0) -> np.ndarray:  # fmt: skip
    """Y-up joints (..., 22, 3) in metres -> world positions (Blender axes) for the rig ``matrix_world``.

    ``rest_heads`` (22, 3) are the mapped bones' rest heads in armature space (they give
    the heading); ``scale`` multiplies the whole motion about the object's world origin.
    """
    m = np.asarray(matrix_world, dtype=np.float64)
    yaw = facing_yaw(rest_heads, m)
    return m[:3, 3] + scale * (pm.to_blender(joints_y) @ yaw.T)


def armature_motion(joints_y: np.ndarray, matrix_world: np.ndarray, rest_heads: np.ndarray, *,
                    scale: float = 1.0) -> np.ndarray:  # fmt: skip
    """``world_motion`` taken into the armature's own space (what the pose solver works in)."""
    return to_local(matrix_world, world_motion(joints_y, matrix_world, rest_heads, scale=scale))


def leg_scale(rest_heads: np.ndarray, matrix_world: np.ndarray, joints_y: np.ndarray) -> float:
    """World leg length of the rig at rest over the motion's (metres): the factor for ``world_motion``."""
    ours = rm.leg_length(to_world(matrix_world, rest_heads))
    theirs = rm.leg_length(joints_y)
    if theirs <= 0:
        raise ValueError("joints: the motion's legs have zero length")
    return float(ours / theirs)
