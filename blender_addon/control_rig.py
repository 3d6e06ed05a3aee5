"""Animating a control rig (a generated Rigify rig) through its FK controls, without ``bpy``.

A generated Rigify rig is not animated through its deform bones: the ORG/DEF bones copy
the controls through constraints. The motion is solved against the ORG bones (their rest
is an SMPL-like hierarchy: ORG-spine ... ORG-thigh.L ...), which gives each SMPL body
part a rigid transform ``A_j`` (armature space: rest bone j -> posed bone j). A control
``c`` that moves body part ``j``, whose parent (through Rigify's MCH bones) moves rigidly
with body part ``k``, gets the local (basis) matrix

    basis_c = Rest_c^-1 · A_k^-1 · A_j · Rest_c

(``Rest_c`` = the control's ``bone.matrix_local``), which holds for any roll and any bone
layout of the control, as long as its parent follows body part ``k`` rigidly. Rigify's
switches are set so that this holds (``RIGIFY_SWITCHES``): limbs in FK, neck and head
following their parents, the limbs' FK parents following the torso.

Rigify's torso (basic_spine, checked on the rig Rigify 0.6 generates from the Human
metarig): ``torso`` carries the upper FK chain spine_fk.002 -> spine_fk.003 -> neck ->
head and, reversed, spine_fk.001 (pivot at the spine2 joint) -> spine_fk (pivot at the
spine1 joint), which carries ORG-spine and ORG-spine.001 together. So the torso takes
spine2's motion, spine_fk.001 spine1's, spine_fk the pelvis's; ORG-spine.001 then turns
with the pelvis (one rotation for the two lowest spine bones: the only approximation).
``hips`` and ``chest`` are left at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import posemath as pm

__all__ = ["ControlSpec", "RIGIFY_DEFORM", "RIGIFY_CONTROLS", "RIGIFY_SWITCHES", "body_transforms",
           "control_channels", "is_rigify_rig"]  # fmt: skip


@dataclass(frozen=True)
class ControlSpec:
    """Control ``bone`` moves with body part ``joint``; its parent moves with body part ``parent`` (-1: static)."""

    bone: str
    joint: int
    parent: int


def _sided(name: str, side: str) -> str:
    return name.replace("{s}", side)


# SMPL joint -> ORG bone (the rest the motion is solved against; what the deform bones follow).
RIGIFY_DEFORM: dict[str, str] = {
    "pelvis": "ORG-spine", "spine1": "ORG-spine.001", "spine2": "ORG-spine.002", "spine3": "ORG-spine.003",
    "neck": "ORG-spine.004", "head": "ORG-spine.006",
    **{f"{s}_{j}": f"ORG-{b}.{s}" for s in "LR" for j, b in (
        ("hip", "thigh"), ("knee", "shin"), ("ankle", "foot"), ("foot", "toe"), ("collar", "shoulder"),
        ("shoulder", "upper_arm"), ("elbow", "forearm"), ("wrist", "hand"))},
}  # fmt: skip

RIGIFY_CONTROLS: tuple[ControlSpec, ...] = (
    ControlSpec("torso", pm.SPINE2, -1),  # first: the one control with location keys
    ControlSpec("spine_fk.001", pm.SPINE1, pm.SPINE2),
    ControlSpec("spine_fk", pm.PELVIS, pm.SPINE1),
    ControlSpec("spine_fk.002", pm.SPINE2, pm.SPINE2),
    ControlSpec("spine_fk.003", pm.SPINE3, pm.SPINE2),
    ControlSpec("neck", pm.NECK, pm.SPINE3),
    ControlSpec("head", pm.HEAD, pm.NECK),
    *(ControlSpec(_sided(b, s), j, p) for s, o in (("L", 0), ("R", 1)) for b, j, p in (
        ("shoulder.{s}", pm.L_COLLAR + o, pm.SPINE3),
        ("upper_arm_fk.{s}", pm.L_SHOULDER + o, pm.L_COLLAR + o),
        ("forearm_fk.{s}", pm.L_ELBOW + o, pm.L_SHOULDER + o),
        ("hand_fk.{s}", pm.L_WRIST + o, pm.L_ELBOW + o),
        ("thigh_fk.{s}", pm.L_HIP + o, pm.PELVIS),
        ("shin_fk.{s}", pm.L_KNEE + o, pm.L_HIP + o),
        ("foot_fk.{s}", pm.L_ANKLE + o, pm.L_KNEE + o),
        ("toe_fk.{s}", pm.L_FOOT + o, pm.L_ANKLE + o))),
)  # fmt: skip

# (pose bone, custom property, value): limbs in FK (IK_FK 1 = FK: the ORG bone's "copy IK" constraint
# has influence 1 - IK_FK; measured), the FK limbs' parents following the torso's rotation (their
# "copy root rotation" has influence FK_limb_follow), neck and head following their parents rather
# than the torso (their "copy torso rotation" has influence 1 - follow).
RIGIFY_SWITCHES: tuple[tuple[str, str, float], ...] = (
    *((f"{limb}_parent.{s}", prop, value) for limb in ("thigh", "upper_arm") for s in "LR"
      for prop, value in (("IK_FK", 1.0), ("FK_limb_follow", 0.0))),
    ("torso", "neck_follow", 1.0),
    ("torso", "head_follow", 1.0),
)  # fmt: skip


def is_rigify_rig(bone_names: set[str] | list[str]) -> bool:
    """True for a rig with Rigify's generated controls and ORG bones (not a metarig)."""
    names = set(bone_names)
    return {c.bone for c in RIGIFY_CONTROLS} <= names and set(RIGIFY_DEFORM.values()) <= names


def body_transforms(positions: np.ndarray, rest: pm.RestPose) -> np.ndarray:
    """Rigid transforms A (..., 22, 4, 4), armature space, taking each rest bone to its pose.

    Rotations from ``posemath.solve_rotations``; translations put rest head j on joint j.
    """
    p = np.asarray(positions, dtype=np.float64)
    g = pm.solve_rotations(p, rest)
    a = np.zeros(g.shape[:-2] + (4, 4))
    a[..., :3, :3] = g
    a[..., :3, 3] = p - (g @ rest.heads[:, :, None])[..., 0]
    a[..., 3, 3] = 1.0
    return a


def control_channels(a: np.ndarray, rests: np.ndarray, specs: tuple[ControlSpec, ...]) -> pm.PoseChannels:
    """Pose channels for the controls: ``a`` (S, T, 22, 4, 4) body transforms, ``rests`` (C, 4, 4) controls' rest.

    Quaternion and location arrays have one entry per control, in ``specs`` order; the
    residual is each control's largest location (only the first control gets location keys).
    """
    s_, t_ = a.shape[:2]
    quats = np.zeros((s_, t_, len(specs), 4))
    locs = np.zeros((s_, t_, len(specs), 3))
    for c, spec in enumerate(specs):
        rest_c = rests[c]
        moved = a[:, :, spec.joint] @ rest_c
        if spec.parent >= 0:
            moved = np.linalg.solve(a[:, :, spec.parent], moved)
        basis = np.linalg.solve(rest_c, moved)
        quats[:, :, c] = pm.matrix_to_quat(basis[..., :3, :3])
        locs[:, :, c] = basis[..., :3, 3]
    quats = pm.continuous_quats(quats, axis=1)
    residual = np.linalg.norm(locs, axis=-1).max(axis=1)
    residual[:, 0] = 0.0
    return pm.PoseChannels(locs[:, :, 0], quats, locs, residual)
