"""Per-joint rotations of the SMPL-22 (t2m) skeleton from joint positions, with twist.

Positions fix every bone's direction but not its twist. The rules (BLENDER.md §6, written
for Y-up, facing +Z, body left = +X) pick each joint's world rotation ``G[j]``, defined by
``p[c] - p[j] = G[j] @ (r[c] - r[j])`` for every child ``c`` (``r`` = rest pose):

* pelvis, spine3 (three children each): the frame of (first spine bone, left-minus-right
  across vector): hips for the pelvis, collars for spine3;
* spine1, spine2: their bone, plus the hips-to-collars across vector interpolated at 1/3
  and 2/3, which spreads the torso twist;
* hips, shoulders: their bone, plus the posed hinge axis of the knee or elbow, solved from
  the next bone so that the knee/elbow becomes a pure hinge; it is blended toward the
  no-twist axis as the limb straightens (bend 20° -> 5°), where the twist is unobservable;
* knees, elbows, ankles, collars, neck: the shortest swing in the parent's frame;
* leaves (toes, head, wrists): the parent's rotation (nothing below them to fix it).

Everything is vectorised over frames (float64); the loop runs over the 22 joints once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mdd_core.skeleton import T2M

PARENTS = T2M.parents
NUM_JOINTS = T2M.num_joints

# Joint indices (SMPL22_JOINT_NAMES order).
PELVIS, L_HIP, R_HIP, SPINE1, L_KNEE, R_KNEE, SPINE2, L_ANKLE, R_ANKLE, SPINE3 = range(10)
L_FOOT, R_FOOT, NECK, L_COLLAR, R_COLLAR, HEAD, L_SHOULDER, R_SHOULDER = range(10, 18)
L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = range(18, 22)

LEAVES = (L_FOOT, R_FOOT, HEAD, L_WRIST, R_WRIST)
SWING_JOINTS = (L_KNEE, R_KNEE, L_ELBOW, R_ELBOW, L_ANKLE, R_ANKLE, L_COLLAR, R_COLLAR, NECK)
# joint -> (child, grandchild, hinge kind): the limb roots whose twist the hinge sets.
HINGE_ROOTS = {
    L_HIP: (L_KNEE, L_ANKLE, "knee"),
    R_HIP: (R_KNEE, R_ANKLE, "knee"),
    L_SHOULDER: (L_ELBOW, L_WRIST, "elbow"),
    R_SHOULDER: (R_ELBOW, R_WRIST, "elbow"),
}
SPINE_TWIST_SHARE = {SPINE1: 1.0 / 3.0, SPINE2: 2.0 / 3.0}
BRANCHES = {PELVIS: (SPINE1, L_HIP, R_HIP), SPINE3: (NECK, L_COLLAR, R_COLLAR)}  # (primary child, left, right)
FIRST_CHILD = {j: int(np.flatnonzero(PARENTS == j)[0]) for j in range(NUM_JOINTS) if j not in LEAVES}

HINGE_BLEND_DEG = (5.0, 20.0)  # below 5° bend: no-twist axis; above 20°: solved hinge axis
_EPS = 1e-9

# T-pose bone directions (Y-up, facing +Z, left +X) of the single-child bones; the bones
# leaving the pelvis and spine3 keep the motion's own geometry (see fit_rest_pose).
_TPOSE_DIRECTIONS = {
    L_KNEE: (0, -1, 0), R_KNEE: (0, -1, 0), L_ANKLE: (0, -1, 0), R_ANKLE: (0, -1, 0),
    L_FOOT: (0, 0, 1), R_FOOT: (0, 0, 1),
    SPINE2: (0, 1, 0), SPINE3: (0, 1, 0), HEAD: (0, 1, 0),
    L_SHOULDER: (1, 0, 0), L_ELBOW: (1, 0, 0), L_WRIST: (1, 0, 0),
    R_SHOULDER: (-1, 0, 0), R_ELBOW: (-1, 0, 0), R_WRIST: (-1, 0, 0),
}  # fmt: skip


def check_joints(joints: Any, name: str = "joints") -> np.ndarray:
    """``joints`` as a float64 ``(T, 22, 3)`` array, or a ValueError naming the problem."""
    a = np.asarray(joints)
    if a.ndim != 3 or a.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"{name}: expected SMPL-22 joint positions of shape (T, 22, 3), got {a.shape}")
    if a.shape[0] < 1:
        raise ValueError(f"{name}: no frames")
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite numbers")
    return a.astype(np.float64)


# --------------------------------------------------------------------------------------
# Small vectorised helpers


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ab,...b->...a", m, v)


def frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal bases ``(..., 3, 3)`` whose columns are ``primary``, ``secondary`` made
    orthogonal to it, and their cross product."""
    e1 = _unit(primary)
    e2 = _unit(secondary - _dot(secondary, e1)[..., None] * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotations ``(..., 3, 3)`` taking direction ``a`` onto direction ``b``."""
    a, b = np.broadcast_arrays(_unit(a), _unit(b))
    v = np.cross(a, b)
    c = _dot(a, b)
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    opposite = c < -1.0 + 1e-9
    scale = 1.0 / np.where(opposite, 1.0, 1.0 + c)
    r = np.eye(3) + k + (k @ k) * scale[..., None, None]
    if opposite.any():  # half turn about any axis perpendicular to a
        helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        n = _unit(np.cross(a, helper))
        half = 2.0 * n[..., :, None] * n[..., None, :] - np.eye(3)
        r = np.where(opposite[..., None, None], half, r)
    return r


# --------------------------------------------------------------------------------------
# Rest pose


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Median length of each bone over the clip ``(22,)`` (0 for the pelvis)."""
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, PARENTS[1:]], axis=-1)
    return np.concatenate([[0.0], np.median(lengths, axis=0)])


def _branch_local_vectors(joints: np.ndarray, branch: int) -> dict[int, np.ndarray]:
    """Mean child vectors of a branch joint, in the branch's own frame (see :func:`frame`).

    The mean (not the median) keeps the across vector in the frame's plane, as in every frame.
    """
    primary, left, right = BRANCHES[branch]
    p = joints
    basis = frame(p[:, primary] - p[:, branch], p[:, left] - p[:, right])
    children = np.flatnonzero(PARENTS == branch)
    return {int(c): np.einsum("tab,ta->tb", basis, p[:, c] - p[:, branch]).mean(axis=0) for c in children}


def fit_rest_pose(joints: Any) -> np.ndarray:
    """A T-pose ``(22, 3)`` built from the clip itself, so that rotations reproduce it exactly.

    Bone lengths are the clip's median lengths. The bones leaving the pelvis (hips, spine1)
    and spine3 (neck, collars) keep the clip's mean geometry relative to each other,
    with spine1 and the neck pointing up (+Y) and the left-minus-right vectors along +X;
    the other bones take T-pose directions: legs down, toes forward (+Z), spine and head
    up, collar-to-shoulder and arms sideways. The pelvis is at the origin.
    """
    p = check_joints(joints)
    lengths = bone_lengths(p)
    # Branch frame -> rest: primary child up (+Y), across +X, third axis Y x X = -Z.
    to_rest = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
    rest = np.zeros((NUM_JOINTS, 3))
    offsets = {}
    for branch in BRANCHES:
        for c, local in _branch_local_vectors(p, branch).items():
            offsets[c] = to_rest @ local
    for c, direction in _TPOSE_DIRECTIONS.items():
        offsets[c] = lengths[c] * np.asarray(direction, dtype=np.float64)
    for j in range(1, NUM_JOINTS):
        rest[j] = rest[PARENTS[j]] + offsets[j]
    return rest


def _rest_hinge_axis(rest: np.ndarray, joint: int, kind: str) -> np.ndarray:
    """Rest hinge axis of the knee/elbow below ``joint``, perpendicular to the lower bone.

    Knees flex backward, elbows forward: ``forward x lower`` and ``lower x forward``, with
    forward from the rest pose's hips and shoulders (``+Z`` for a pose facing +Z).
    """
    child, grandchild, _ = HINGE_ROOTS[joint]
    across = _unit(rest[L_HIP] - rest[R_HIP]) + _unit(rest[L_SHOULDER] - rest[R_SHOULDER])
    forward = _unit(np.cross(across, [0.0, 1.0, 0.0]))
    lower = _unit(rest[grandchild] - rest[child])
    axis = np.cross(forward, lower) if kind == "knee" else np.cross(lower, forward)
    if np.linalg.norm(axis) < 1e-6:  # lower bone along the facing direction: use the body's up
        axis = np.cross([0.0, 1.0, 0.0], lower)
    return _unit(axis)


# --------------------------------------------------------------------------------------
# Rotations


def _hinge_secondary(d: np.ndarray, s: np.ndarray, d0: np.ndarray, h0: np.ndarray, h_free: np.ndarray) -> np.ndarray:
    """Posed hinge axis ``h`` with ``h . s = 0`` and ``h . d = h0 . d0``, blended toward ``h_free``.

    ``d``/``s`` are the posed upper and lower bone directions, ``d0``/``h0`` the rest upper
    bone and hinge axis, ``h_free`` the no-twist axis (``h0`` carried by the parent swing).
    Of the two solutions the one nearer ``h_free`` is taken (this also covers hyperextension).
    """
    e1 = d - _dot(d, s)[..., None] * s
    sin_bend = np.linalg.norm(e1, axis=-1)
    e1 = e1 / np.maximum(sin_bend, _EPS)[..., None]
    e2 = np.cross(s, e1)
    alpha = np.clip(_dot(h0, d0) / np.maximum(sin_bend, _EPS), -1.0, 1.0)
    beta = np.sqrt(1.0 - alpha**2)
    beta = np.where(_dot(e2, h_free) < 0, -beta, beta)
    h = alpha[..., None] * e1 + beta[..., None] * e2
    bend = np.degrees(np.arcsin(np.clip(sin_bend, 0.0, 1.0)))
    lo, hi = HINGE_BLEND_DEG
    w = np.clip((bend - lo) / (hi - lo), 0.0, 1.0)[..., None]
    return w * h + (1.0 - w) * h_free


def global_rotations(joints: Any, rest: Any) -> np.ndarray:
    """World rotations ``G`` ``(T, 22, 3, 3)``: ``p[c] - p[j] = G[j] @ (r[c] - r[j])`` for every bone.

    Exact for every bone when the clip's bone lengths and the relative geometry of the
    bones leaving the pelvis and spine3 equal the rest pose's (e.g. ``fit_rest_pose``);
    otherwise each bone keeps its posed direction and the rest pose's length.
    """
    p = check_joints(joints)
    r = check_joints(np.asarray(rest)[None], "rest")[0]
    n_frames = p.shape[0]
    g = np.zeros((n_frames, NUM_JOINTS, 3, 3))
    across_hips = _unit(p[:, L_HIP] - p[:, R_HIP])
    across_collars = _unit(p[:, L_COLLAR] - p[:, R_COLLAR])
    rest_hips = _unit(r[L_HIP] - r[R_HIP])
    rest_collars = _unit(r[L_COLLAR] - r[R_COLLAR])
    for j in range(NUM_JOINTS):
        parent = PARENTS[j]
        if j in LEAVES:
            g[:, j] = g[:, parent]
            continue
        c = FIRST_CHILD[j]
        d = _unit(p[:, c] - p[:, j])
        d0 = _unit(r[c] - r[j])
        if j in BRANCHES:
            primary, left, right = BRANCHES[j]
            posed = frame(p[:, primary] - p[:, j], p[:, left] - p[:, right])
            rest_frame = frame(r[primary] - r[j], r[left] - r[right])
            g[:, j] = posed @ rest_frame.T
        elif j in SPINE_TWIST_SHARE:
            t = SPINE_TWIST_SHARE[j]
            posed = frame(d, (1 - t) * across_hips + t * across_collars)
            rest_frame = frame(d0, (1 - t) * rest_hips + t * rest_collars)
            g[:, j] = posed @ rest_frame.T
        else:
            no_twist = swing(_apply(g[:, parent], d0), d) @ g[:, parent]
            if j in SWING_JOINTS:
                g[:, j] = no_twist
            else:  # hinge roots
                child, grandchild, kind = HINGE_ROOTS[j]
                s = _unit(p[:, grandchild] - p[:, child])
                h0 = _rest_hinge_axis(r, j, kind)
                h = _hinge_secondary(d, s, d0, h0, _apply(no_twist, h0))
                g[:, j] = frame(d, h) @ frame(d0, h0).T
    return g


def local_rotations(world: np.ndarray) -> np.ndarray:
    """Rotations relative to the parent's ``(T, 22, 3, 3)``: ``G[parent]^T G[j]`` (root: ``G[0]``)."""
    local = world.copy()
    local[:, 1:] = np.swapaxes(world[:, PARENTS[1:]], -1, -2) @ world[:, 1:]
    return local


def forward_kinematics(local: np.ndarray, root_position: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """Joint positions ``(T, 22, 3)`` from local rotations, the pelvis positions and a rest pose."""
    n_frames = local.shape[0]
    world = np.zeros_like(local)
    pos = np.zeros((n_frames, NUM_JOINTS, 3))
    world[:, 0] = local[:, 0]
    pos[:, 0] = root_position
    for j in range(1, NUM_JOINTS):
        parent = PARENTS[j]
        world[:, j] = world[:, parent] @ local[:, j]
        pos[:, j] = pos[:, parent] + _apply(world[:, parent], rest[j] - rest[parent])
    return pos
