"""Characters as they come out of Blender's importers and of Rigify, built at test time.

No character file from another project is committed: each rig is made here and passed
through the real importer at its defaults, so the test sees what a user's scene holds.

* ``mixamo_fbx``: a Mixamo-named armature laid out as Maya writes it (Y-up bones in
  centimetres), written by Blender's FBX exporter and read back by its importer at defaults:
  the object comes back rotated 90° about X with scale 0.01, as a Mixamo download does.
* ``gltf_rig``: an armature with a quaternion rotation and an offset, through Blender's
  glTF exporter and importer at defaults (the node's rotation lands on the object as a
  quaternion, the bones in glTF's own Y-up layout).
* ``parented_rig``: a rig under a rotated, scaled empty (a user's scene hierarchy).
* ``rigify_metarig``: Rigify's Human metarig (bundled add-on), its own A-pose and rolls.
* ``rigify_generated``: the rig Rigify generates from it (FK controls, IK/FK switches).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from blender_addon import bone_names as bn
from blender_addon import posemath as pm


def _objects_added(before: set[str]):
    import bpy

    return [o for o in bpy.data.objects if o.name not in before]


def _armature_from(objects):
    arms = [o for o in objects if o.type == "ARMATURE"]
    assert len(arms) == 1, [o.name for o in objects]
    return arms[0]


def _add_body(obj, bone: str) -> None:
    """A small skinned triangle so exporters see a character, not a bare armature."""
    import bpy

    me = bpy.data.meshes.new(f"{obj.name}_body")
    body = bpy.data.objects.new(f"{obj.name}_body", me)
    bpy.context.scene.collection.objects.link(body)
    me.from_pydata([(0, 0, 0), (0, 0.1, 0.1), (0.1, 0, 0.1)], [], [(0, 1, 2)])
    body.parent = obj
    body.modifiers.new("Armature", "ARMATURE").object = obj
    body.vertex_groups.new(name=bone).add([0, 1, 2], 1.0, "REPLACE")


def _armature(name: str, bone_names: dict[str, str], heads: np.ndarray, tails: np.ndarray):
    """An armature object with one bone per SMPL joint (connected chains, arbitrary rolls)."""
    import bpy

    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    ebs = []
    for j, joint in enumerate(pm.JOINT_NAMES):
        eb = arm.edit_bones.new(bone_names[joint])
        eb.head, eb.tail = heads[j].tolist(), tails[j].tolist()
        eb.roll = 0.4 * j
        ebs.append(eb)
    for j, eb in enumerate(ebs):
        if pm.PARENTS[j] >= 0:
            eb.parent = ebs[pm.PARENTS[j]]
            eb.use_connect = bool(pm.PRIMARY_CHILD[pm.PARENTS[j]] == j)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _tails(heads: np.ndarray) -> np.ndarray:
    return np.array([heads[c] if c >= 0 else pm.leaf_tail(heads, j) for j, c in enumerate(pm.PRIMARY_CHILD)])


def mixamo_fbx(folder: Path, rest_y: np.ndarray, prefix: str = "mixamorig:"):
    """A Mixamo-convention character through Blender's FBX exporter and importer (defaults)."""
    import bpy

    names = {j: prefix + b for j, b in bn.PRESETS["MIXAMO"].items()}
    heads = np.asarray(rest_y, dtype=np.float64) * 100.0  # Maya: Y up, centimetres, in the armature's space
    obj = _armature("Armature", names, heads, _tails(heads))
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    _add_body(obj, names["pelvis"])
    path = Path(folder) / "mixamo_like.fbx"
    for o in bpy.data.objects:
        o.select_set(o == obj or o.parent == obj)
    bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, add_leaf_bones=False, bake_anim=False)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = {o.name for o in bpy.data.objects}
    bpy.ops.import_scene.fbx(filepath=str(path))
    return _armature_from(_objects_added(before))


def gltf_rig(folder: Path, rest_y: np.ndarray, yaw_deg: float = 50.0):
    """A plain-named armature with a quaternion rotation, through Blender's glTF exporter and importer."""
    import bpy

    names = dict(bn.PRESETS["MIXAMO"])
    heads = pm.to_blender(rest_y)
    obj = _armature("Character", names, heads, _tails(heads))
    obj.rotation_mode = "QUATERNION"
    half = math.radians(yaw_deg) / 2
    obj.rotation_quaternion = (math.cos(half), 0.0, 0.0, math.sin(half))
    obj.location = (1.0, 2.0, 0.0)
    _add_body(obj, names["pelvis"])
    path = Path(folder) / "character.glb"
    for o in bpy.data.objects:
        o.select_set(o == obj or o.parent == obj)
    bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = {o.name for o in bpy.data.objects}
    bpy.ops.import_scene.gltf(filepath=str(path))
    return _armature_from(_objects_added(before))


def parented_rig(rest_y: np.ndarray):
    """A Mixamo-named rig (no prefix) under an empty rotated 30° about Z and scaled 2x, itself 0.5x."""
    import bpy

    names = dict(bn.PRESETS["MIXAMO"])
    heads = pm.to_blender(rest_y)
    obj = _armature("Rig", names, heads, _tails(heads))
    empty = bpy.data.objects.new("Root", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.rotation_euler = (0.0, 0.0, math.radians(30.0))
    empty.scale = (2.0, 2.0, 2.0)
    empty.location = (-1.0, 0.5, 0.0)
    obj.parent = empty
    obj.scale = (0.5, 0.5, 0.5)
    bpy.context.view_layer.update()
    return obj


def _enable_rigify() -> None:
    import addon_utils

    addon_utils.enable("rigify", default_set=True)


def rigify_metarig():
    """Rigify's Human metarig, added by its operator (needs the bundled Rigify add-on)."""
    import bpy

    _enable_rigify()
    before = {o.name for o in bpy.data.objects}
    bpy.ops.object.armature_human_metarig_add()
    return _armature_from(_objects_added(before))


def rigify_generated():
    """The rig Rigify generates from its Human metarig (about 6 s); the metarig is removed."""
    import bpy

    meta = rigify_metarig()
    bpy.context.view_layer.objects.active = meta
    before = {o.name for o in bpy.data.objects}
    bpy.ops.pose.rigify_generate()
    rig = _armature_from(_objects_added(before))
    bpy.data.objects.remove(meta)
    return rig


def evaluated_heads(obj, bone_names, frames) -> np.ndarray:
    """World heads (T, len(bone_names), 3), Blender axes, of the evaluated pose at ``frames``."""
    import bpy

    scene = bpy.context.scene
    out = np.zeros((len(frames), len(bone_names), 3))
    for t, f in enumerate(frames):
        scene.frame_set(int(f))
        ob = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ob.matrix_world)
        out[t] = np.array([ob.pose.bones[n].head for n in bone_names]) @ mw[:3, :3].T + mw[:3, 3]
    return out


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


# Segments whose direction the retarget reproduces (the hips and collars hang where the target's
# own pelvis and chest put them, so pelvis->hip and spine3->collar are the target's, not the motion's).
SEGMENTS = tuple((int(pm.PARENTS[j]), j) for j in range(1, pm.NUM_JOINTS)
                 if not (pm.PARENTS[j] in (pm.PELVIS, pm.SPINE3) and j not in (pm.SPINE1, pm.NECK)))  # fmt: skip
_FEET = (pm.L_ANKLE, pm.R_ANKLE, pm.L_FOOT, pm.R_FOOT)


def measure(obj, heads_of: list[str], joints_y: np.ndarray, rest_heads_world: np.ndarray, scale: float) -> dict:
    """Evaluated pose of ``obj`` (bones ``heads_of`` in SMPL order) against the source joints.

    ``scale`` is the leg-length ratio (rig over motion): positions are compared after
    dividing by it, in the motion's millimetres. ``rest_heads_world`` (22, 3) are the same
    bones' world heads at rest, for the floor.
    """
    from blender_addon import placement

    frames = np.arange(1, len(joints_y) + 1)
    got = evaluated_heads(obj, heads_of, frames)
    mw = np.array(obj.matrix_world)
    want = placement.world_motion(joints_y, mw, placement.to_local(mw, rest_heads_world), scale=scale)
    pos = np.linalg.norm(got - want, axis=-1) / scale * 1e3
    seg = np.stack([_angle_deg(got[:, j] - got[:, p], want[:, j] - want[:, p]) for p, j in SEGMENTS], -1)
    floor = got[:, _FEET, 2].min() - rest_heads_world[list(_FEET), 2].min()
    return {
        "pos_mean_mm": float(pos.mean()), "pos_max_mm": float(pos.max()),
        "dir_mean_deg": float(seg.mean()), "dir_max_deg": float(seg.max()),
        "spine_dir_deg": float(seg[:, SEGMENTS.index((pm.PELVIS, pm.SPINE1))].max()),  # upright: the lowest segment
        "lowest_foot_vs_rest_mm": float(floor * 1e3),
    }  # fmt: skip


def world_rest_heads(obj, bone_names) -> np.ndarray:
    """World heads (22, 3) of ``bone_names`` at rest."""
    mw = np.array(obj.matrix_world)
    local = np.array([obj.data.bones[n].head_local for n in bone_names])
    return local @ mw[:3, :3].T + mw[:3, 3]
