"""Retarget SMPL-22 joint motion onto a user's armature through a bone mapping.

The mapping (SMPL joint -> bone) comes from ``bone_names`` (presets, names and hierarchy, a file) or
the user; ``retarget_math.check_mapping`` names whatever is missing. The target keeps
its proportions: rotations follow the motion, the root path is scaled by leg length, the
motion is placed upright in world space whatever the object's transform (``placement``), and
feet in contact are pinned (``retarget_math``). A rig without some spine bones or the collars
(``sparse_rig.OPTIONAL_JOINTS``) takes the same path with those joints virtual (``sparse_rig``).
Keys, actions, NLA tracks and the undo-on-failure are those of ``keying.write_motion``; only the
pelvis gets location keys.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import bpy
import numpy as np

from . import bone_names as bn
from . import control_rig as cr
from . import placement
from . import posemath as pm
from . import retarget_math as rm
from . import sparse_rig as sr
from .keying import KeyedMotion, SolvedMotion, key_motion, write_motion
from .rig import is_smpl_rig

__all__ = ["guess_mapping", "mapped_rest_pose", "retarget_motion", "motion_keyer", "check_target"]


def guess_mapping(obj: bpy.types.Object, preset: str = "AUTO") -> tuple[str, dict[str, str]]:
    """(preset, SMPL joint -> bone) found among ``obj``'s bones (``bone_names.guess_mapping``: the name presets,
    then the names and hierarchy); joints without a match are left out."""
    if obj is None or obj.type != "ARMATURE":
        raise ValueError(f"object {getattr(obj, 'name', obj)!r}: not an armature")
    bones = obj.data.bones
    names = bones.keys()
    if preset in ("AUTO", "RIGIFY_RIG") and cr.is_rigify_rig(names):
        return "RIGIFY_RIG", dict(cr.RIGIFY_DEFORM)  # keys go on its FK controls (``control_rig``)
    if preset == "RIGIFY_RIG":
        return preset, {j: b for j, b in cr.RIGIFY_DEFORM.items() if b in names}
    index = {name: k for k, name in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    heads = np.array([b.head_local for b in bones], dtype=float).reshape(-1, 3)
    return bn.guess_mapping(names, parents, heads, preset)


def _is_control_rig(obj: bpy.types.Object, mapping: Mapping[str, str]) -> bool:
    """A generated Rigify rig mapped through its ORG bones: keys go on its FK controls."""
    return dict(mapping) == cr.RIGIFY_DEFORM and cr.is_rigify_rig(obj.data.bones.keys())


def mapped_rest_pose(obj: bpy.types.Object, mapping: Mapping[str, str]) -> pm.RestPose:
    """The rest (armature space) of the mapped bones in SMPL order; ValueError for a bad mapping."""
    bones = obj.data.bones
    parents = {b.name: (b.parent.name if b.parent else None) for b in bones}
    if _is_control_rig(obj, mapping):  # ORG bones hang from tweak/MCH bones: the SMPL order is Rigify's own
        parents.update({mapping[j]: (mapping[pm.JOINT_NAMES[p]] if p >= 0 else None)
                        for j, p in zip(pm.JOINT_NAMES, pm.PARENTS, strict=True)})  # fmt: skip
    rm.check_mapping(mapping, parents)
    heads = np.zeros((pm.NUM_JOINTS, 3))
    rots = np.zeros((pm.NUM_JOINTS, 3, 3))
    for j, joint in enumerate(pm.JOINT_NAMES):
        m = np.array(bones[mapping[joint]].matrix_local)
        heads[j], rots[j] = m[:3, 3], m[:3, :3]
    return pm.RestPose(heads, rots)


def _target_rest(obj: bpy.types.Object, mapping: Mapping[str, str]) -> tuple[pm.RestPose, dict[str, str],
                                                                                tuple[str, ...]]:  # fmt: skip
    """(rest, SMPL joint -> bone, virtual joints) for a retarget onto ``obj``: ``mapped_rest_pose`` when every
    joint is mapped, else ``sparse_rig``'s when only ``sparse_rig.OPTIONAL_JOINTS`` are missing; ValueError
    naming the missing required joints otherwise. Touches nothing."""
    if all(mapping.get(j) for j in pm.JOINT_NAMES):
        return mapped_rest_pose(obj, mapping), dict(mapping), ()
    full, virtual = sr.sparse_mapping(obj, mapping)
    return sr.sparse_rest_pose(obj, full, virtual), full, virtual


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
    unposed. ``foot_lock`` holds the feet still where they are in contact: ``contacts`` ((S, T, 4) or
    (T, 4) bool, [L ankle, L toe, R ankle, R toe], e.g. the model's ``retarget_math.contacts_from_features``;
    or (..., 2): the ankles; kept where that joint is low, ``retarget_math.grounded``) says where, else
    ``retarget_math.foot_contacts`` finds them in the motion.
    A rig that lacks one or two spine bones or the collars is keyed through virtual joints (``sparse_rig``;
    foot lock, contacts and ``in_place`` as for any rig); ``report`` gets one INFO line naming them and the
    actions' ``mdd_virtual_joints`` lists them. Any other unmapped joint is a ValueError naming it.
    On any error the scene is left as it was.
    """
    if mapping is None:
        _, mapping = guess_mapping(obj)
    if not name.strip():
        raise ValueError("name: must not be empty (actions are named after the prompt)")
    rest, mapping, virtual = _target_rest(obj, mapping)
    joints = source = pm.check_joints(joints)
    if in_place:
        joints = pm.in_place(joints)
    matrix_world = np.array(obj.matrix_world)
    scale = placement.leg_scale(rest.heads, matrix_world, joints)  # world units: object scale and parents count
    motion = placement.armature_motion(joints, matrix_world, rest.heads, scale=scale)
    if not foot_lock:
        contacts = None
    elif contacts is None:  # joints only: contacts of the motion itself, ankles and toes
        contacts = rm.foot_contacts(joints, toes=True)
    else:
        contacts = np.asarray(contacts, dtype=bool)
        contacts = contacts[None] if contacts.ndim == 2 else contacts
        if contacts.shape[:2] != joints.shape[:2] or contacts.shape[2:] not in ((2,), (4,)):
            raise ValueError(f"contacts: expected ({joints.shape[0]}, {joints.shape[1]}, 4) flags [L ankle, L toe, "
                             f"R ankle, R toe] or (..., 2) ankles, got {contacts.shape}")  # fmt: skip
        contacts = rm.grounded(contacts, joints)  # the model's labels also flag slow feet in the air
    lin = matrix_world[:3, :3]
    floor = (lin.T @ np.array([0.0, 0.0, 1.0]), np.linalg.solve(lin, [0.0, 0.0, 1.0]))  # world Z, in armature space
    positions = rm.retarget_positions(motion, rest, root_scale=1.0, contacts=contacts, floor=floor)
    no_locations: list[list[int]] = [[] for _ in range(len(joints))]
    if _is_control_rig(obj, mapping):
        specs = cr.RIGIFY_CONTROLS
        rests = np.array([np.array(obj.data.bones[c.bone].matrix_local) for c in specs])
        pose = cr.control_channels(cr.body_transforms(positions, rest), rests, specs)
        solved = SolvedMotion(pose, no_locations, tuple(c.bone for c in specs))
    elif virtual:  # only the real bones are keyed
        specs = ()
        pose, real = sr.solve_sparse(positions, rest, virtual)
        solved = SolvedMotion(pose, no_locations, tuple(mapping[pm.JOINT_NAMES[j]] for j in real))
    else:
        specs = ()
        pose = pm.solve_pose(positions, rest)
        solved = SolvedMotion(pose, no_locations, tuple(mapping[j] for j in pm.JOINT_NAMES))
    meta = {"root_scale": scale, **({"virtual_joints": ", ".join(virtual)} if virtual else {}), **(metadata or {})}
    keyed = write_motion(obj, solved, name=name, scene=scene, active=active, metadata=meta, report=report,
                         joints=source)  # fmt: skip
    if specs:
        _set_switches(obj, cr.RIGIFY_SWITCHES)
    if virtual and report is not None:
        report({"INFO"}, f"{obj.name!r} has no bones for {', '.join(virtual)}: retargeted with those as virtual "
                         "joints (no bone: their bend is not keyed)")  # fmt: skip
    return keyed


def _set_switches(obj: bpy.types.Object, switches: tuple[tuple[str, str, float], ...]) -> None:
    """Set a control rig's custom-property switches (IK/FK, follow) that the solved keys assume."""
    for bone, prop, value in switches:
        pb = obj.pose.bones.get(bone)
        if pb is not None and prop in pb.keys():
            pb[prop] = value
    obj.update_tag()


def motion_keyer(*, mapping: Mapping[str, str] | None = None, foot_lock: bool = True,
                 exact_joints: bool = True) -> Callable[..., KeyedMotion]:  # fmt: skip
    """The one keying path of the panel and batch mode: ``key_motion`` for SMPL-22 rigs (``exact_joints``),
    else ``retarget_motion`` with ``mapping`` (None: the best preset) and ``foot_lock``, with the model's
    ``contacts`` when given (an SMPL-22 rig is keyed exactly, without the lock: they go unused)."""

    def key(obj: bpy.types.Object, joints: np.ndarray, *, contacts: np.ndarray | None = None,
            **kw: object) -> KeyedMotion:  # fmt: skip
        if is_smpl_rig(obj):
            return key_motion(obj, joints, exact_joints=exact_joints, **kw)
        return retarget_motion(obj, joints, mapping=mapping, foot_lock=foot_lock, contacts=contacts, **kw)

    return key


def check_target(obj: bpy.types.Object, mapping: Mapping[str, str] | None = None) -> str:
    """'SMPL22' or the preset/'CUSTOM' a retarget onto ``obj`` would use; ValueError (naming the missing joints)
    when ``motion_keyer`` could not key it (a rig with virtual joints, ``sparse_rig``, can be keyed). Touches
    nothing, so callers check before a long generation."""
    if is_smpl_rig(obj):
        return "SMPL22"
    preset = "CUSTOM"
    if mapping is None:
        preset, mapping = guess_mapping(obj)
    _target_rest(obj, mapping)
    return preset
