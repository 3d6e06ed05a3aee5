"""Retarget SMPL-22 joint motion onto a user's armature through a bone mapping.

The mapping (SMPL joint -> bone) comes from a preset (Mixamo, Rigify metarig names) or
the user; ``retarget_math.check_mapping`` names whatever is missing. The target keeps
its proportions: rotations follow the motion, the root path is scaled by leg length, the
motion is placed upright in world space whatever the object's transform (``placement``), and
feet in contact are pinned (``retarget_math``). Keys, actions, NLA tracks and the
undo-on-failure are those of ``keying.write_motion``; only the pelvis gets location keys.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import bpy
import numpy as np

from . import placement
from . import posemath as pm
from . import retarget_math as rm
from .keying import KeyedMotion, SolvedMotion, write_motion

__all__ = ["guess_mapping", "mapped_rest_pose", "retarget_motion"]


def guess_mapping(obj: bpy.types.Object, preset: str = "AUTO") -> tuple[str, dict[str, str]]:
    """(preset, SMPL joint -> bone) found among ``obj``'s bones; joints without a match are left out."""
    if obj is None or obj.type != "ARMATURE":
        raise ValueError(f"object {getattr(obj, 'name', obj)!r}: not an armature")
    return rm.match_preset(obj.data.bones.keys(), preset)


def mapped_rest_pose(obj: bpy.types.Object, mapping: Mapping[str, str]) -> pm.RestPose:
    """The rest (armature space) of the mapped bones in SMPL order; ValueError for a bad mapping."""
    bones = obj.data.bones
    rm.check_mapping(mapping, {b.name: (b.parent.name if b.parent else None) for b in bones})
    heads = np.zeros((pm.NUM_JOINTS, 3))
    rots = np.zeros((pm.NUM_JOINTS, 3, 3))
    for j, joint in enumerate(pm.JOINT_NAMES):
        m = np.array(bones[mapping[joint]].matrix_local)
        heads[j], rots[j] = m[:3, 3], m[:3, :3]
    return pm.RestPose(heads, rots)


def retarget_motion(
    obj: bpy.types.Object,
    joints: np.ndarray,
    *,
    name: str,
    mapping: Mapping[str, str] | None = None,
    foot_lock: bool = True,
    contacts: np.ndarray | None = None,
    in_place: bool = False,
    scene: bpy.types.Scene | None = None,
    active: int = 0,
    metadata: dict[str, object] | None = None,
    report: Callable[..., object] | None = None,
) -> KeyedMotion:
    """Key SMPL-22 ``joints`` ((S, T, 22, 3) or (T, 22, 3), metres, Y up, 20 fps) onto armature ``obj``.

    ``mapping=None`` uses the best-matching preset. Bones between mapped ones stay
    unposed. ``foot_lock`` pins the feet where they are in contact: ``contacts`` ((S, T, 2) or
    (T, 2) bool, left and right) says where, else ``retarget_math.foot_contacts`` finds them.
    On any error the scene is left as it was.
    """
    if mapping is None:
        _, mapping = guess_mapping(obj)
    if not name.strip():
        raise ValueError("name: must not be empty (actions are named after the prompt)")
    rest = mapped_rest_pose(obj, mapping)
    joints = pm.check_joints(joints)
    if in_place:
        joints = pm.in_place(joints)
    matrix_world = np.array(obj.matrix_world)
    scale = placement.leg_scale(rest.heads, matrix_world, joints)  # world units: object scale and parents count
    motion = placement.armature_motion(joints, matrix_world, rest.heads, scale=scale)
    if not foot_lock:
        contacts = None
    elif contacts is None:
        contacts = rm.foot_contacts(joints)
    else:
        contacts = np.asarray(contacts, dtype=bool)
        contacts = contacts[None] if contacts.ndim == 2 else contacts
        if contacts.shape != (*joints.shape[:2], 2):
            raise ValueError(f"contacts: expected ({joints.shape[0]}, {joints.shape[1]}, 2) left/right flags, "
                             f"got {contacts.shape}")  # fmt: skip
    lin = matrix_world[:3, :3]
    floor = (lin.T @ np.array([0.0, 0.0, 1.0]), np.linalg.solve(lin, [0.0, 0.0, 1.0]))  # world Z, in armature space
    positions = rm.retarget_positions(motion, rest, root_scale=1.0, contacts=contacts, floor=floor)
    pose = pm.solve_pose(positions, rest)
    solved = SolvedMotion(pose, [[] for _ in range(len(joints))], tuple(mapping[j] for j in pm.JOINT_NAMES))
    meta = {"root_scale": scale, **(metadata or {})}
    keyed = write_motion(obj, solved, name=name, scene=scene, active=active, metadata=meta, report=report)
    return keyed
