"""Build an SMPL-22 armature and read any SMPL-22 armature's rest for the solver.

Bones are named after the joints (``mdd_core.skeleton.SMPL22_JOINT_NAMES``): head = joint,
tail = primary child (pelvis -> spine1, spine3 -> neck), leaf bones (feet, head, wrists)
continue their incoming segment. Bones are unconnected, so only their rotations (and the
root's location) need keys. Rolls are fixed by a hint (forward for vertical bones, up
for the others), so every bone's twist axis is well defined.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import bpy
import numpy as np

from . import posemath as pm

__all__ = ["template_rest_joints", "build_rig", "remove_rig", "proxy_meshes", "rest_pose_of", "is_smpl_rig",
           "RIG_TAG", "PROXY_TAG"]  # fmt: skip

RIG_TAG = "mdd_smpl22"  # ID property on rigs this add-on builds
PROXY_TAG = "mdd_proxy"  # ID property on the proxy body mesh of such a rig
_PROXY_SIDES = 8  # vertices around each bone's cylinder


def template_file() -> Path:
    """The skeleton template, found as ``mdd_core.representation`` finds it (``mdd_core.resources``).

    Read here rather than through ``mdd_core.representation``, which needs scipy: Blender's own
    Python has only numpy, and the add-on's zip carries just ``mdd_core.skeleton``, ``mdd_core.resources``
    and this file.
    """
    from mdd_core.resources import skeleton_template

    return skeleton_template("t2m")


def template_rest_joints() -> np.ndarray:
    """The project's skeleton template as a T-pose (22, 3), Y up: its bone lengths, T-pose directions."""
    path = template_file()
    try:
        joints = np.asarray(json.loads(path.read_text(encoding="utf-8"))["rest_joints"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as err:
        raise FileNotFoundError(f"{path}: the skeleton template is missing or unreadable ({err})") from None
    return pm.tpose_rest_joints(pm.bone_lengths(pm.check_joints(joints[None], name=str(path))[0, 0]))


def _roll_hint(direction: np.ndarray) -> np.ndarray:
    """Where a bone's local Z should point (Blender axes): forward (-Y) for vertical bones, else up (+Z)."""
    return np.array([0.0, -1.0, 0.0]) if abs(direction[2]) > 0.7 else np.array([0.0, 0.0, 1.0])


def build_rig(
    scene: bpy.types.Scene,
    rest_joints: np.ndarray | None = None,
    *,
    name: str = "SMPL22",
    collection: bpy.types.Collection | None = None,
    report: Callable[..., object] | None = None,
    proxy_mesh: bool = False,
) -> bpy.types.Object:
    """A new armature object with SMPL-22 bones at ``rest_joints`` ((22, 3), Y up, metres).

    ``rest_joints=None`` uses the skeleton template (``template_rest_joints``). The object is
    linked to ``collection`` (default: the scene's master collection). The active object
    and mode are restored afterwards; on an error nothing new is left in ``bpy.data``.
    ``proxy_mesh=True`` adds a skinned body (:func:`proxy_meshes`) so the rig shows in renders;
    remove the rig with :func:`remove_rig`, which takes the mesh with it.
    """
    rest_y = template_rest_joints() if rest_joints is None else np.asarray(rest_joints, dtype=np.float64)
    if rest_y.shape != (pm.NUM_JOINTS, 3) or not np.isfinite(rest_y).all():
        raise ValueError(f"rest_joints: expected a finite (22, 3) array, got shape {rest_y.shape}")
    if np.any(pm.bone_lengths(rest_y)[1:] < 1e-4):
        raise ValueError("rest_joints: some bones are shorter than 0.1 mm")
    heads = pm.to_blender(rest_y)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = bpy.context.object.mode if bpy.context.object else "OBJECT"
    if prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    try:
        (collection or scene.collection).objects.link(obj)
        view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        ebs = []
        for j, bone_name in enumerate(pm.JOINT_NAMES):
            eb = arm.edit_bones.new(bone_name)
            child = int(pm.PRIMARY_CHILD[j])
            tail = heads[child] if child >= 0 else pm.to_blender(pm.leaf_tail(rest_y, j))
            eb.head, eb.tail = heads[j].tolist(), tail.tolist()
            eb.align_roll(_roll_hint((tail - heads[j]) / np.linalg.norm(tail - heads[j])).tolist())
            ebs.append(eb)
        for j, eb in enumerate(ebs):
            if pm.PARENTS[j] >= 0:
                eb.parent = ebs[pm.PARENTS[j]]
                eb.use_connect = False
        bpy.ops.object.mode_set(mode="OBJECT")
        for pb in obj.pose.bones:
            pb.rotation_mode = "QUATERNION"
        arm.display_type = "STICK"
        obj[RIG_TAG] = 1
        if proxy_mesh:
            _add_proxy_mesh(obj, collection or scene.collection)
    except BaseException:
        if obj.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        remove_rig(obj)
        view_layer.objects.active = prev_active
        raise
    view_layer.objects.active = prev_active if prev_active is not None else obj
    if prev_mode != "OBJECT" and view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode=prev_mode)
    if report is not None:
        report({"INFO"}, f"Built SMPL-22 rig {obj.name!r}")
    return obj


def proxy_meshes(obj: bpy.types.Object) -> list[bpy.types.Object]:
    """The proxy body meshes :func:`build_rig` parented to ``obj``."""
    return [c for c in obj.children if c.type == "MESH" and c.get(PROXY_TAG)]


def remove_rig(obj: bpy.types.Object) -> None:
    """Remove a rig built here: its proxy meshes (objects and mesh data), the object and its armature."""
    for child in proxy_meshes(obj):
        mesh = child.data
        bpy.data.objects.remove(child)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    arm = obj.data
    bpy.data.objects.remove(obj)
    if arm is not None and arm.users == 0:
        bpy.data.armatures.remove(arm)


def _proxy_radius(length: float) -> float:
    """Cylinder radius for a bone: a fifth of its length, kept within 3..9 cm."""
    return float(np.clip(0.2 * length, 0.03, 0.09))


def _proxy_geometry(heads: np.ndarray, tails: np.ndarray) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """A closed cylinder per bone (armature space): (22 * 2 * sides, 3) vertices, bone j's are block j."""
    n = _PROXY_SIDES
    a = 2 * np.pi * np.arange(n) / n
    verts, faces = [], []
    for j, (h, t) in enumerate(zip(heads, tails, strict=True)):
        d = t - h
        length = float(np.linalg.norm(d))
        axis = d / length
        u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        ring = _proxy_radius(length) * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
        verts += [h + ring, t + ring]
        base = 2 * n * j
        faces += [(base + k, base + (k + 1) % n, base + n + (k + 1) % n, base + n + k) for k in range(n)]
        faces += [tuple(base + k for k in reversed(range(n))), tuple(base + n + k for k in range(n))]
    return np.concatenate(verts), faces


def _add_proxy_mesh(obj: bpy.types.Object, collection: bpy.types.Collection) -> bpy.types.Object:
    """A body mesh skinned to ``obj``: one cylinder per bone, fully weighted to a vertex group named after it."""
    bones = [obj.data.bones[n] for n in pm.JOINT_NAMES]
    heads = np.array([b.head_local for b in bones])
    tails = np.array([b.tail_local for b in bones])
    verts, faces = _proxy_geometry(heads, tails)
    mesh = bpy.data.meshes.new(f"{obj.name}_body")
    body = bpy.data.objects.new(f"{obj.name}_body", mesh)  # made before anything can fail: remove_rig finds it
    body[PROXY_TAG] = 1
    body.parent = obj  # the armature is at its rest placement, so the mesh's local space is armature space
    collection.objects.link(body)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.update()
    _weight_proxy(body, 2 * _PROXY_SIDES)
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = obj
    return body


def _weight_proxy(body: bpy.types.Object, per_bone: int) -> None:
    for j, bone_name in enumerate(pm.JOINT_NAMES):
        body.vertex_groups.new(name=bone_name).add(list(range(j * per_bone, (j + 1) * per_bone)), 1.0, "REPLACE")


def is_smpl_rig(obj: bpy.types.Object | None) -> bool:
    """True for an armature object whose bones include all 22 SMPL joint names."""
    if obj is None or obj.type != "ARMATURE":
        return False
    names = obj.data.bones.keys()
    return all(n in names for n in pm.JOINT_NAMES)


def rest_pose_of(obj: bpy.types.Object) -> pm.RestPose:
    """The rest of an SMPL-22 armature (armature space) for ``posemath.solve_pose``.

    Each bone's parent must be the SMPL parent's bone: the solver's formulas assume it.
    """
    if not is_smpl_rig(obj):
        raise ValueError(f"object {getattr(obj, 'name', obj)!r}: not an armature with the 22 SMPL bones")
    bones = obj.data.bones
    heads = np.zeros((pm.NUM_JOINTS, 3))
    rots = np.zeros((pm.NUM_JOINTS, 3, 3))
    for j, bone_name in enumerate(pm.JOINT_NAMES):
        b = bones[bone_name]
        want = pm.JOINT_NAMES[pm.PARENTS[j]] if pm.PARENTS[j] >= 0 else None
        have = b.parent.name if b.parent else None
        if have != want:
            raise ValueError(f"armature {obj.name!r}: bone {bone_name!r} has parent {have!r}, expected {want!r}")
        m = np.array(b.matrix_local)
        heads[j], rots[j] = m[:3, 3], m[:3, :3]
    return pm.RestPose(heads, rots)
