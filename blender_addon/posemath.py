"""Pose math for keying an SMPL-22 armature from joint positions, without ``bpy``.

Everything here is numpy on arrays with any leading shape, so plain pytest covers it
and the add-on calls it with arrays read from (and written to) Blender in bulk.

Conventions (BLENDER.md §3, §6):

* HumanML3D joints are metres, Y up, facing +Z, the subject's left at +X. Blender is
  Z up: ``to_blender`` maps (x, y, z) -> (x, -z, y), so the character faces -Y.
* A rest pose is what Blender's armature holds: ``heads`` (J, 3) in armature space and
  ``bone_rot`` (J, 3, 3), each bone's rest orientation (``bone.matrix_local`` 3x3, bone Y
  along head -> tail). The solver is independent of the bones' roll.
* ``G[j]`` is bone j's armature-space rotation from rest to pose; a pose-bone's local
  quaternion is ``B[j]^T G[p]^T G[j] B[j]`` and a bone's local location is
  ``B[j]^T (G[p]^T (p[j] - p[p]) - (r[j] - r[p]))`` (zero when the rig fits the motion).

Twist: a rotation is fixed by a primary direction (the bone) plus a secondary one taken
from neighbouring joints: the hips for the pelvis, the collars for spine3, a blend of
both for spine1/spine2, the knee/elbow hinge axis for the hips/shoulders (blended to
"no twist" as the limb straightens). The remaining bones swing from their parent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mdd_core.skeleton import SMPL22_JOINT_NAMES, T2M

__all__ = [
    "JOINT_NAMES", "PARENTS", "PRIMARY_CHILD", "LEAVES", "to_blender", "from_blender", "frame_from",
    "swing", "matrix_to_quat", "quat_to_matrix", "continuous_quats", "bone_lengths", "tpose_rest_joints",
    "fit_rest_joints", "leaf_tail", "RestPose", "PoseChannels", "solve_rotations", "solve_pose",
    "forward_kinematics", "in_place", "linear_handles", "check_joints",
]  # fmt: skip

JOINT_NAMES: tuple[str, ...] = SMPL22_JOINT_NAMES
PARENTS: np.ndarray = T2M.parents
NUM_JOINTS = len(JOINT_NAMES)

# Joint indices used by the twist rules.
PELVIS, L_HIP, R_HIP, SPINE1, L_KNEE, R_KNEE, SPINE2, L_ANKLE, R_ANKLE, SPINE3 = range(10)
L_FOOT, R_FOOT, NECK, L_COLLAR, R_COLLAR, HEAD, L_SHOULDER, R_SHOULDER = range(10, 18)
L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = range(18, 22)

# The child a bone points at (its tail); -1 for the leaves (feet, head, wrists).
PRIMARY_CHILD: np.ndarray = np.array(
    [SPINE1, L_KNEE, R_KNEE, SPINE2, L_ANKLE, R_ANKLE, SPINE3, L_FOOT, R_FOOT, NECK, -1, -1, HEAD,
     L_SHOULDER, R_SHOULDER, -1, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST, -1, -1]
)  # fmt: skip
LEAVES: tuple[int, ...] = tuple(int(j) for j in np.flatnonzero(PRIMARY_CHILD < 0))

# Hinge limbs: (upper bone, hinge joint, end joint, flexion direction: -1 backward, +1 forward).
_HINGES = ((L_HIP, L_KNEE, L_ANKLE, -1.0), (R_HIP, R_KNEE, R_ANKLE, -1.0),
           (L_SHOULDER, L_ELBOW, L_WRIST, 1.0), (R_SHOULDER, R_ELBOW, R_WRIST, 1.0))  # fmt: skip
_SWINGS = (L_KNEE, R_KNEE, L_ANKLE, R_ANKLE, NECK, L_COLLAR, R_COLLAR, L_ELBOW, R_ELBOW)
_FULL_TWIST_DEG, _NO_TWIST_DEG = 20.0, 5.0  # the hinge axis is trusted above 20° of bend, ignored below 5°
_EPS = 1e-9

# Bone directions of the T-pose rest (Y up, facing +Z, left = +X). Only the directions of
# the pelvis and spine3 children matter for fitting a motion; the rest are free choices.
_TPOSE_DIRS = np.array(
    [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0],
     [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0],
     [1, 0, 0], [-1, 0, 0], [1, 0, 0], [-1, 0, 0], [1, 0, 0], [-1, 0, 0]],
    dtype=np.float64,
)  # fmt: skip


# --------------------------------------------------------------------------------------
# Axes and small rotation helpers


def to_blender(p: np.ndarray) -> np.ndarray:
    """Y-up (x, y, z) -> Blender Z-up (x, -z, y)."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def from_blender(p: np.ndarray) -> np.ndarray:
    """Blender Z-up (x, y, z) -> Y-up (x, z, -y); the inverse of ``to_blender``."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def _any_perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each unit ``a``."""
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    return _unit(np.cross(a, helper))


def frame_from(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal basis (..., 3, 3), columns (primary, secondary ⟂ primary, their cross)."""
    e1 = _unit(primary)
    s = secondary - np.sum(secondary * e1, axis=-1, keepdims=True) * e1
    bad = np.linalg.norm(s, axis=-1, keepdims=True) < 1e-8  # secondary parallel to primary
    e2 = _unit(np.where(bad, _any_perpendicular(e1), s))
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest-arc rotation matrix (..., 3, 3) taking direction ``a`` to ``b``."""
    a, b = _unit(a), _unit(b)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    opposite = c < -1.0 + 1e-9
    # 180°: rotate about any axis perpendicular to a.
    v = np.where(opposite[..., None], _any_perpendicular(a), v)
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    f = np.where(opposite, 2.0, 1.0 / np.maximum(1.0 + c, _EPS))
    return np.eye(3) + np.where(opposite[..., None, None], 0.0, k) + (k @ k) * f[..., None, None]


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3) (Shepperd)."""
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    sq = np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2], -1)
    best = np.argmax(sq, axis=-1)
    q = np.empty((len(m), 4))
    # Divide by the largest of 4w², 4x², 4y², 4z² (the numerically safe one), case by case.
    for c in range(4):
        sel = np.flatnonzero(best == c)
        if sel.size == 0:
            continue
        ms = m[sel]
        s = 2.0 * np.sqrt(np.maximum(sq[sel, c], 1e-300))
        a = ms[:, 2, 1] - ms[:, 1, 2]
        b = ms[:, 0, 2] - ms[:, 2, 0]
        e = ms[:, 1, 0] - ms[:, 0, 1]
        if c == 0:
            q[sel] = np.stack([s / 4, a / s, b / s, e / s], -1)
        elif c == 1:
            q[sel] = np.stack([a / s, s / 4, (ms[:, 0, 1] + ms[:, 1, 0]) / s, (ms[:, 0, 2] + ms[:, 2, 0]) / s], -1)
        elif c == 2:
            q[sel] = np.stack([b / s, (ms[:, 0, 1] + ms[:, 1, 0]) / s, s / 4, (ms[:, 1, 2] + ms[:, 2, 1]) / s], -1)
        else:
            q[sel] = np.stack([e / s, (ms[:, 0, 2] + ms[:, 2, 0]) / s, (ms[:, 1, 2] + ms[:, 2, 1]) / s, s / 4], -1)
    q = np.where(q[:, :1] < 0, -q, q)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(shape + (4,))


def _qmul(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Hamilton product q * r of (w, x, y, z) quaternions, broadcast."""
    w1, x1, y1, z1 = np.moveaxis(q, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(r, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)  # fmt: skip


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (w, x, y, z) (normalised first)."""
    q = _unit(np.asarray(q, dtype=np.float64))
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)  # fmt: skip


def continuous_quats(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions have dot >= 0."""
    q = np.moveaxis(np.array(q, dtype=np.float64), axis, 0)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.concatenate([np.zeros((1,) + dots.shape[1:], bool), dots < 0], 0)
    sign = np.where(np.cumsum(flips, axis=0) % 2 == 1, -1.0, 1.0)
    return np.moveaxis(q * sign[..., None], 0, axis)


# --------------------------------------------------------------------------------------
# Input checks and rest poses (Y up)


def check_joints(joints: object, name: str = "joints") -> np.ndarray:
    """``joints`` as float64 (S, T, 22, 3); accepts (T, 22, 3). Raises ValueError naming ``name``."""
    a = np.asarray(joints)
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[2:] != (NUM_JOINTS, 3):
        raise ValueError(f"{name}: expected shape (T, 22, 3) or (S, T, 22, 3), got {np.shape(joints)}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name}: needs at least one sample and one frame, got {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Lengths (..., 22) of each joint's segment from its parent (0 for the pelvis)."""
    j = np.asarray(joints, dtype=np.float64)
    out = np.zeros(j.shape[:-1])
    out[..., 1:] = np.linalg.norm(j[..., 1:, :] - j[..., PARENTS[1:], :], axis=-1)
    return out


def _place(lengths: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Rest joints from per-joint segment lengths and unit directions, pelvis at the origin."""
    p = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):  # parents come before children in SMPL-22 order
        p[j] = p[PARENTS[j]] + lengths[j] * dirs[j]
    return p


def _on_floor(p: np.ndarray) -> np.ndarray:
    out = p.copy()
    out[:, 1] -= out[:, 1].min()
    return out


def tpose_rest_joints(lengths: np.ndarray) -> np.ndarray:
    """A T-pose (22, 3), Y up, facing +Z, lowest joint on y = 0, with the given segment lengths."""
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.shape != (NUM_JOINTS,) or np.any(lengths[1:] <= 0):
        raise ValueError(f"lengths: expected 22 segment lengths, all but the pelvis's > 0, got {lengths}")
    return _on_floor(_place(lengths, _TPOSE_DIRS))


def _cluster_frame(j: np.ndarray, root: int, primary: int, left: int, right: int) -> np.ndarray:
    return frame_from(j[..., primary, :] - j[..., root, :], j[..., left, :] - j[..., right, :])


def fit_rest_joints(joints: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
    """A T-pose rest (22, 3), Y up, that fits a motion (S, T, 22, 3) or (T, 22, 3).

    Segment lengths are the motion's medians (or ``lengths``). The two joints with three
    children, pelvis (hips, spine1) and spine3 (neck, collars), keep the motion's own
    child layout, measured in the frame of their primary child and left-right axis and
    averaged over all frames: a rig with those fixed triangles reproduces the motion's
    joints with rotations alone. The other bones take T-pose directions.
    """
    j = check_joints(joints).reshape(-1, NUM_JOINTS, 3)
    lens = np.median(bone_lengths(j), axis=0) if lengths is None else np.asarray(lengths, dtype=np.float64)
    dirs = _TPOSE_DIRS.copy()
    # Canonical frame: primary child straight up (+Y), left-right axis along +X.
    canon = np.stack([[0.0, 1, 0], [1.0, 0, 0], [0.0, 0, -1]], axis=-1)
    for root, primary, left, right, kids in (
        (PELVIS, SPINE1, L_HIP, R_HIP, (L_HIP, R_HIP, SPINE1)),
        (SPINE3, NECK, L_COLLAR, R_COLLAR, (NECK, L_COLLAR, R_COLLAR)),
    ):
        f = _cluster_frame(j, root, primary, left, right)  # (N, 3, 3)
        for k in kids:
            local = np.einsum("nji,nj->ni", f, _unit(j[:, k] - j[:, root]))
            dirs[k] = _unit(canon @ _unit(np.mean(local, axis=0)))
    return _on_floor(_place(lens, dirs))


def leaf_tail(heads: np.ndarray, j: int) -> np.ndarray:
    """Tail of leaf bone ``j`` (feet, head, wrists): along its incoming segment, half as long (>= 5 cm)."""
    seg = heads[j] - heads[PARENTS[j]]
    length = max(0.05, 0.5 * float(np.linalg.norm(seg)))
    return heads[j] + length * _unit(seg)


def in_place(joints: np.ndarray) -> np.ndarray:
    """Remove the horizontal root trajectory (Y-up joints (..., T, 22, 3)): the pelvis stays over x = z = 0."""
    out = np.array(joints, dtype=np.float64)
    out[..., [0, 2]] -= out[..., :, PELVIS : PELVIS + 1, :][..., [0, 2]]
    return out


# --------------------------------------------------------------------------------------
# Solving a pose (armature space, any up axis)


@dataclass(frozen=True)
class RestPose:
    """An armature's rest: bone heads (22, 3) and rest rotations (22, 3, 3), armature space."""

    heads: np.ndarray
    bone_rot: np.ndarray

    def __post_init__(self) -> None:
        if np.shape(self.heads) != (NUM_JOINTS, 3) or np.shape(self.bone_rot) != (NUM_JOINTS, 3, 3):
            raise ValueError(
                f"RestPose: expected heads (22, 3) and bone_rot (22, 3, 3), got "
                f"{np.shape(self.heads)} and {np.shape(self.bone_rot)}"
            )

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The body's (left, up, forward) unit axes at rest, from the hips and the spine."""
        r = self.heads
        up = _unit(r[SPINE3] - r[PELVIS])
        left = r[L_HIP] - r[R_HIP]
        left = _unit(left - np.dot(left, up) * up)
        return left, up, np.cross(left, up)


@dataclass(frozen=True)
class PoseChannels:
    """What is keyed per frame: root location, local quaternions and, where needed, bone locations."""

    root_location: np.ndarray  # (..., T, 3) pelvis pose-bone location
    quaternions: np.ndarray  # (..., T, 22, 4) pose-bone rotation_quaternion (w, x, y, z)
    locations: np.ndarray  # (..., T, 22, 3) pose-bone locations (row 0 = root_location)
    residual: np.ndarray  # (..., 22) max over frames of |location| (m); the pelvis's is 0


def _rest_hinge(rest: RestPose, upper: int, mid: int, end: int, flex: float) -> np.ndarray:
    """The hinge axis of a knee/elbow at rest, perpendicular to the lower segment."""
    r = rest.heads
    d0, s0 = _unit(r[mid] - r[upper]), _unit(r[end] - r[mid])
    if np.linalg.norm(np.cross(d0, s0)) > np.sin(np.radians(10.0)):
        h0 = np.cross(d0, s0)  # a bent rest shows its hinge plane
    else:
        _, up, fwd = rest.axes
        h0 = np.cross(d0, flex * fwd)  # straight rest: flexes forward (elbow) or backward (knee)
        if np.linalg.norm(h0) < 0.1:
            h0 = np.cross(d0, up)
    h0 = h0 - np.dot(h0, s0) * s0
    return _unit(h0)


def _hinge_axis(d: np.ndarray, s: np.ndarray, h_ref: np.ndarray, h0_dot_d0: float) -> np.ndarray:
    """Posed hinge axis h with h·s = 0 and h·d = h0·d0, the root nearest ``h_ref``; blended to h_ref when straight."""
    d, s = _unit(d), _unit(s)
    e1 = d - np.sum(d * s, -1, keepdims=True) * s
    sin_bend = np.linalg.norm(e1, axis=-1, keepdims=True)
    e1 = e1 / np.maximum(sin_bend, _EPS)
    e2 = np.cross(s, e1)
    alpha = np.clip(h0_dot_d0 / np.maximum(sin_bend, _EPS), -1.0, 1.0)
    beta = np.sqrt(1.0 - alpha**2)
    roots = [alpha * e1 + sign * beta * e2 for sign in (1.0, -1.0)]
    pick = np.sum(roots[0] * h_ref, -1, keepdims=True) >= np.sum(roots[1] * h_ref, -1, keepdims=True)
    h = np.where(pick, roots[0], roots[1])
    bend = np.degrees(np.arccos(np.clip(np.sum(d * s, -1, keepdims=True), -1.0, 1.0)))
    w = np.clip((bend - _NO_TWIST_DEG) / (_FULL_TWIST_DEG - _NO_TWIST_DEG), 0.0, 1.0)
    return _unit(w * h + (1.0 - w) * h_ref)


def solve_rotations(joints: np.ndarray, rest: RestPose) -> np.ndarray:
    """Armature-space delta rotations G (..., 22, 3, 3) from joint positions (..., 22, 3)."""
    p = np.asarray(joints, dtype=np.float64)
    r = rest.heads
    g = np.zeros(p.shape[:-1] + (3, 3))

    def seg(a: int, b: int) -> np.ndarray:
        return p[..., b, :] - p[..., a, :]

    def rseg(a: int, b: int) -> np.ndarray:
        return r[b] - r[a]

    def from_frames(j: int, prim: np.ndarray, sec: np.ndarray, prim0: np.ndarray, sec0: np.ndarray) -> None:
        g[..., j, :, :] = frame_from(prim, sec) @ np.swapaxes(frame_from(prim0, sec0), -1, -2)

    hips, hips0 = seg(R_HIP, L_HIP), rseg(R_HIP, L_HIP)
    chest, chest0 = seg(R_COLLAR, L_COLLAR), rseg(R_COLLAR, L_COLLAR)
    from_frames(PELVIS, seg(PELVIS, SPINE1), hips, rseg(PELVIS, SPINE1), hips0)
    from_frames(SPINE3, seg(SPINE3, NECK), chest, rseg(SPINE3, NECK), chest0)
    for j, t in ((SPINE1, 1 / 3), (SPINE2, 2 / 3)):  # spread the torso twist over the spine
        c = int(PRIMARY_CHILD[j])
        from_frames(j, seg(j, c), (1 - t) * _unit(hips) + t * _unit(chest),
                    rseg(j, c), (1 - t) * _unit(hips0) + t * _unit(chest0))  # fmt: skip

    def swing_from_parent(j: int) -> None:
        gp = g[..., PARENTS[j], :, :]
        c = int(PRIMARY_CHILD[j])
        g[..., j, :, :] = swing(gp @ rseg(j, c), seg(j, c)) @ gp

    for j in (L_COLLAR, R_COLLAR, NECK):
        swing_from_parent(j)
    for upper, mid, end, flex in _HINGES:
        gp = g[..., PARENTS[upper], :, :]
        d, d0 = seg(upper, mid), rseg(upper, mid)
        h0 = _rest_hinge(rest, upper, mid, end, flex)
        g_ref = swing(gp @ d0, d) @ gp  # no twist relative to the parent
        h = _hinge_axis(d, seg(mid, end), g_ref @ h0, float(np.dot(h0, _unit(d0))))
        from_frames(upper, d, h, d0, h0)
    for j in _SWINGS:
        if j not in (L_COLLAR, R_COLLAR, NECK):
            swing_from_parent(j)
    for j in LEAVES:
        g[..., j, :, :] = g[..., PARENTS[j], :, :]
    return g


def solve_pose(joints: np.ndarray, rest: RestPose) -> PoseChannels:
    """Pose-bone channels (local quaternions, root and bone locations) reproducing ``joints``.

    ``joints`` (..., T, 22, 3) are in armature space. Quaternion signs are made
    continuous along T. ``residual[j]`` is how far bone j's head would be from its joint
    with rotations alone: key its location where that matters.
    """
    p = np.asarray(joints, dtype=np.float64)
    if p.ndim < 3 or p.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints: expected shape (..., T, 22, 3), got {p.shape}")
    g = solve_rotations(p, rest)
    b = rest.bone_rot
    gp = g[..., PARENTS, :, :]
    gp[..., PELVIS, :, :] = np.eye(3)  # (a copy: fancy indexing)
    # local = B^T Gp^T G B, done on quaternions (cheaper than three stacked 3x3 products)
    qg, qb = matrix_to_quat(g), matrix_to_quat(b)
    qgp = qg[..., PARENTS, :]
    qgp[..., PELVIS, :] = (1.0, 0.0, 0.0, 0.0)
    local = _qmul(_qconj(qb), _qmul(_qconj(qgp), _qmul(qg, qb)))
    quats = continuous_quats(np.where(local[..., :1] < 0, -local, local), axis=-3)
    parent_pos = p[..., PARENTS, :].copy()
    parent_pos[..., PELVIS, :] = 0.0
    rest_off = rest.heads - np.where(PARENTS[:, None] >= 0, rest.heads[PARENTS], 0.0)
    want = (np.swapaxes(gp, -1, -2) @ (p - parent_pos)[..., None])[..., 0] - rest_off  # G_p^T (p_j - p_p) - (r_j - r_p)
    locations = (np.swapaxes(b, -1, -2) @ want[..., None])[..., 0]  # B_j^T want
    residual = np.linalg.norm(locations, axis=-1).max(axis=-2)
    residual[..., PELVIS] = 0.0
    return PoseChannels(locations[..., PELVIS, :], quats, locations, residual)


def forward_kinematics(rest: RestPose, quats: np.ndarray, locations: np.ndarray) -> np.ndarray:
    """Armature-space bone heads (..., 22, 3) of a pose, evaluated as Blender does.

    ``locations`` (..., 22, 3) are pose-bone locations (zeros where not keyed).
    """
    q = quat_to_matrix(quats)
    b = rest.bone_rot
    heads = np.zeros(np.shape(quats)[:-1] + (3,))
    rot = np.zeros(np.shape(quats)[:-1] + (3, 3))
    for j in range(NUM_JOINTS):
        par = PARENTS[j]
        off = rest.heads[j] if par < 0 else rest.heads[j] - rest.heads[par]
        moved = off + np.einsum("ik,...k->...i", b[j], locations[..., j, :])
        if par < 0:
            heads[..., j, :] = moved
            rot[..., j, :, :] = b[j] @ q[..., j, :, :] @ b[j].T
        else:
            gp = rot[..., par, :, :]
            heads[..., j, :] = heads[..., par, :] + np.einsum("...ik,...k->...i", gp, moved)
            rot[..., j, :, :] = gp @ b[j] @ q[..., j, :, :] @ b[j].T
    return heads


def linear_handles(frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blender's VECTOR handles (left, right) for keys (frames (T,), values (..., T)), each (..., T, 2).

    A handle points a third of the way to the neighbouring key; at the ends Blender mirrors
    the one neighbour. This is what ``FCurve.update()`` computes for VECTOR handles, so
    the keys can be written without that call.
    """
    x = np.broadcast_to(np.asarray(frames, dtype=np.float64), np.shape(values))
    y = np.asarray(values, dtype=np.float64)
    pts = np.stack([x, y], axis=-1)
    if pts.shape[-2] == 1:
        return pts.copy(), pts.copy()
    prev = np.concatenate([2 * pts[..., :1, :] - pts[..., 1:2, :], pts[..., :-1, :]], axis=-2)
    nxt = np.concatenate([pts[..., 1:, :], 2 * pts[..., -1:, :] - pts[..., -2:-1, :]], axis=-2)
    return pts + (prev - pts) / 3.0, pts + (nxt - pts) / 3.0
