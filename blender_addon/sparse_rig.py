"""Retarget onto rigs that have fewer bones than SMPL-22: one or two spine bones, no collars, no toes.

Many real characters lack a bone for some SMPL joints: GDQuest's Mannequiny has two spine
bones, Khronos' RiggedFigure and CesiumMan have two and no collars. ``retarget.retarget_motion``
keys them through here (its mapping misses only these joints). Here the missing joints become *virtual*: they get a
rest position on the target (a spine joint between its neighbours, a collar half-way from the
chest to the shoulder), the motion is solved on the completed 22-joint rest as usual, and only
the real bones are keyed. A real bone whose SMPL parent is virtual takes its rotation relative to
its real parent, so the virtual joint's turn is folded into it. The bend at a virtual spine joint
cannot be made (there is no bone to bend): the bone below it is pointed straight at the next real
joint, so the joints above keep their positions and that segment's direction is the chord of the
source's bent spine (``benchmarks/real_characters.py`` measures it). A virtual collar's shrug is lost:
the shoulder hangs where the rig's chest puts it. A rig without toe bones gets virtual toes at the ball of the
foot (ahead of and below the ankle, scaled by its shin): the ankle bone turns as SMPL's foot does, and the
foot lock holds that point.

The spine is read from the rig's hierarchy: the bones between the pelvis's and the neck's bones;
with two, the lower is spine1 and the upper (where the neck and arms hang) spine3; with one, it is
spine1 (spine2 and spine3 virtual, between it and the neck). ``sparse_mapping`` says what would be
virtual, ``sparse_rest_pose`` and ``solve_sparse`` are the steps ``retarget.retarget_motion`` takes here (foot
lock, contacts and ``in_place`` as for any rig).
"""

from __future__ import annotations

from collections.abc import Mapping

import bpy
import numpy as np

from . import posemath as pm

__all__ = ["OPTIONAL_JOINTS", "sparse_mapping", "sparse_rest_pose", "solve_sparse"]

OPTIONAL_JOINTS = ("spine1", "spine2", "spine3", "L_collar", "R_collar", "L_foot", "R_foot")
_COLLAR_AT = 0.5  # a virtual collar's head: this far from spine3's head toward the shoulder's
# A virtual toe (the ball of the foot) in units of the rig's shin, from its ankle: forward and down, as on
# HumanML3D's template (shin 0.40 m, ankle -> foot 0.12 m forward and 0.07 m down)
_TOE_FORWARD, _TOE_DOWN = 0.30, 0.17


def _chain_between(bones, top: str, bottom: str) -> list[str]:
    """Bone names strictly between ``bottom`` (an ancestor) and ``top``, bottom first; ValueError if not above."""
    out = []
    b = bones[top].parent
    while b is not None and b.name != bottom:
        out.append(b.name)
        b = b.parent
    if b is None:
        raise ValueError(f"bone mapping: bone {top!r} is not under {bottom!r}")
    return out[::-1]


def sparse_mapping(obj: bpy.types.Object, mapping: Mapping[str, str]) -> tuple[dict[str, str], tuple[str, ...]]:
    """(SMPL joint -> bone for the joints that have one, virtual joints) for ``obj`` and a partial ``mapping``.

    Only ``OPTIONAL_JOINTS`` may be virtual; ValueError names any other missing joint.
    """
    m = {j: b for j, b in mapping.items() if b}
    required = [j for j in pm.JOINT_NAMES if j not in OPTIONAL_JOINTS and j not in m]
    if required:
        raise ValueError(f"bone mapping: unmapped required bones: {', '.join(required)}")
    bones = obj.data.bones
    absent = sorted({b for b in m.values() if b not in bones})
    if absent:
        raise ValueError(f"bone mapping: bones not in the armature: {', '.join(absent)}")
    spine = ("spine1", "spine2", "spine3")
    if not all(j in m for j in spine):
        chain = _chain_between(bones, m["neck"], m["pelvis"])
        for j in spine:
            m.pop(j, None)
        if not chain:
            raise ValueError("bone mapping: no bone between the pelvis and the neck for the spine")
        if len(chain) == 1:
            m["spine1"] = chain[0]
        elif len(chain) == 2:
            m["spine1"], m["spine3"] = chain
        else:
            m["spine1"], m["spine2"], m["spine3"] = chain[0], chain[1], chain[-1]
    for side in "LR":
        collar = f"{side}_collar"
        if collar not in m:
            chest = next(m[j] for j in ("spine3", "spine2", "spine1") if j in m)
            between = _chain_between(bones, m[f"{side}_shoulder"], chest)
            if between:
                m[collar] = between[-1]
    virtual = tuple(j for j in pm.JOINT_NAMES if j not in m)
    return m, virtual


def _real_parents(virtual: tuple[str, ...]) -> np.ndarray:
    """Each joint's nearest ancestor that is not virtual (-1 for the pelvis)."""
    out = np.array(pm.PARENTS, copy=True)
    for j in range(pm.NUM_JOINTS):
        p = int(out[j])
        while p >= 0 and pm.JOINT_NAMES[p] in virtual:
            p = int(pm.PARENTS[p])
        out[j] = p
    return out


def sparse_rest_pose(obj: bpy.types.Object, mapping: Mapping[str, str], virtual: tuple[str, ...]) -> pm.RestPose:
    """The 22-joint rest (armature space): the mapped bones', virtual joints placed between their neighbours."""
    bones = obj.data.bones
    parents = {b.name: (b.parent.name if b.parent else None) for b in bones}
    owner = {b: j for j, b in mapping.items()}
    real_parent = _real_parents(virtual)
    problems = []
    for j, name in enumerate(pm.JOINT_NAMES):  # nearest mapped ancestor bone = the nearest real SMPL ancestor's
        if name in virtual:
            continue
        anc = parents[mapping[name]]
        while anc is not None and anc not in owner:
            anc = parents[anc]
        want = pm.JOINT_NAMES[real_parent[j]] if real_parent[j] >= 0 else None
        if (owner.get(anc) if anc is not None else None) != want:
            problems.append(f"bone {mapping[name]!r} ({name}) must be under {mapping.get(want)!r} ({want})")
    if problems:
        raise ValueError("bone mapping: " + "; ".join(problems))
    heads = np.zeros((pm.NUM_JOINTS, 3))
    rots = np.zeros((pm.NUM_JOINTS, 3, 3))
    for j, name in enumerate(pm.JOINT_NAMES):
        if name not in virtual:
            m = np.array(bones[mapping[name]].matrix_local)
            heads[j], rots[j] = m[:3, 3], m[:3, :3]
    idx = {n: i for i, n in enumerate(pm.JOINT_NAMES)}
    spine = [idx["pelvis"], idx["spine1"], idx["spine2"], idx["spine3"], idx["neck"]]
    for k in (1, 2, 3):  # virtual spine joints: evenly between the nearest real ones below and above
        j = spine[k]
        if pm.JOINT_NAMES[j] not in virtual:
            continue
        lo = max(i for i in range(k) if pm.JOINT_NAMES[spine[i]] not in virtual)
        hi = min(i for i in range(k + 1, 5) if pm.JOINT_NAMES[spine[i]] not in virtual)
        t = (k - lo) / (hi - lo)
        heads[j] = (1 - t) * heads[spine[lo]] + t * heads[spine[hi]]
        rots[j] = rots[spine[lo]]
    for side in "LR":
        c = idx[f"{side}_collar"]
        if pm.JOINT_NAMES[c] in virtual:
            s3, sh = idx["spine3"], idx[f"{side}_shoulder"]
            heads[c] = heads[s3] + _COLLAR_AT * (heads[sh] - heads[s3])
            rots[c] = rots[s3]
    up = heads[idx["neck"]] - heads[idx["pelvis"]]
    up /= np.linalg.norm(up)
    left = heads[idx["L_hip"]] - heads[idx["R_hip"]]
    forward = np.cross(left, up)  # the rig faces where cross(left, up) points (-Y for Blender's front view)
    forward /= np.linalg.norm(forward)
    for side in "LR":
        toe = idx[f"{side}_foot"]
        if pm.JOINT_NAMES[toe] in virtual:  # no toe bone: the ball of the foot ahead of the ankle, on its floor
            ankle, knee = idx[f"{side}_ankle"], idx[f"{side}_knee"]
            shin = float(np.linalg.norm(heads[ankle] - heads[knee]))
            heads[toe] = heads[ankle] + shin * (_TOE_FORWARD * forward - _TOE_DOWN * up)
            rots[toe] = rots[ankle]
    return pm.RestPose(heads, rots)


def solve_sparse(positions: np.ndarray, rest: pm.RestPose,
                 virtual: tuple[str, ...]) -> tuple[pm.PoseChannels, list[int]]:  # fmt: skip
    """Channels of the real joints (pelvis first), rotations relative to each joint's real parent.

    A real joint whose primary child is virtual (spine1 under a virtual spine2) is swung so that its next real
    joint along the chain (spine3) lands where the solve put it: the bend the rig cannot make is spread as one
    straight segment, and the joints above keep their positions. Its twist is the solver's.
    """
    pose = pm.solve_pose(positions, rest)
    real = [j for j, n in enumerate(pm.JOINT_NAMES) if n not in virtual]
    if not virtual:
        return pose, real
    real_parent = _real_parents(virtual)
    p = np.asarray(positions, dtype=np.float64)
    g = pm.solve_rotations(p, rest)
    for j in real:
        c = int(pm.PRIMARY_CHILD[j])
        if j == pm.PELVIS or c < 0 or pm.JOINT_NAMES[c] not in virtual:
            continue  # (the pelvis also carries the hips: it keeps the solver's rotation)
        while c >= 0 and pm.JOINT_NAMES[c] in virtual:
            c = int(pm.PRIMARY_CHILD[c])
        if c < 0:  # the chain ends virtual (no toe bone): the solver's rotation already points at the virtual end
            continue
        now = np.einsum("...ik,k->...i", g[..., j, :, :], rest.heads[c] - rest.heads[j])
        g[..., j, :, :] = pm.swing(now, p[..., c, :] - p[..., j, :]) @ g[..., j, :, :]
    qg = pm.matrix_to_quat(g)
    qb = pm.matrix_to_quat(rest.bone_rot)
    quats = pose.quaternions.copy()
    for j in real:
        if j == pm.PELVIS:
            continue
        par = int(real_parent[j])
        local = pm._qmul(pm._qconj(qb[j]), pm._qmul(pm._qconj(qg[..., par, :]), pm._qmul(qg[..., j, :], qb[j])))
        quats[..., j, :] = pm.continuous_quats(np.where(local[..., :1] < 0, -local, local), axis=-2)
    sub = pm.PoseChannels(pose.root_location, quats[..., real, :], pose.locations[..., real, :],
                          pose.residual[..., real])  # fmt: skip
    return sub, real
