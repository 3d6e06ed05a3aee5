"""Retargeting onto rigs as Blender's FBX and glTF importers and Rigify leave them (world transforms)."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

import imported_rigs as ir  # noqa: E402
from addon_helpers import fixture_motion, target_rest_y  # noqa: E402

from blender_addon import posemath as pm  # noqa: E402
from blender_addon import retarget  # noqa: E402


def _retarget(obj, joints, **kw):
    preset, mapping = retarget.guess_mapping(obj)
    assert len(mapping) == 22, (preset, sorted(set(pm.JOINT_NAMES) - set(mapping)))
    keyed = retarget.retarget_motion(obj, joints, name="walk", foot_lock=False, **kw)
    names = [mapping[j] for j in pm.JOINT_NAMES]
    scale = keyed.actions[0]["mdd_root_scale"]
    return preset, ir.measure(obj, names, joints, ir.world_rest_heads(obj, names), scale)


@pytest.mark.parametrize("kind", ["fbx", "gltf", "parented"])
def test_imported_rig_reproduces_the_joints(bpy_scene, tmp_path, kind):
    """Same proportions as the motion: the evaluated world pose is the source's, whatever the object transform."""
    rest = target_rest_y(np.ones(22))
    obj = {"fbx": lambda: ir.mixamo_fbx(tmp_path, rest), "gltf": lambda: ir.gltf_rig(tmp_path, rest),
           "parented": lambda: ir.parented_rig(rest)}[kind]()  # fmt: skip
    if kind == "fbx":  # what the importer leaves: 90° about X, scale 0.01 (the Mixamo case)
        assert np.allclose(obj.rotation_euler, (np.pi / 2, 0, 0), atol=1e-6) and np.allclose(obj.scale, 0.01)
    if kind == "gltf":
        assert obj.rotation_mode == "QUATERNION" and abs(obj.rotation_quaternion[3]) > 0.3
    preset, m = _retarget(obj, fixture_motion("01_walk_turn"))
    assert preset == "MIXAMO"
    assert m["pos_max_mm"] < 0.5 and m["dir_max_deg"] < 0.05
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def test_gltf_rig_faces_where_the_character_faces(bpy_scene, tmp_path):
    """The motion turns with the object's heading (50° about Z): its first steps go along the rig's forward."""
    obj = ir.gltf_rig(tmp_path, target_rest_y(np.ones(22)), yaw_deg=50.0)
    joints = fixture_motion("01_walk_turn")
    _, mapping = retarget.guess_mapping(obj)
    retarget.retarget_motion(obj, joints, name="walk", foot_lock=False)
    got = ir.evaluated_heads(obj, [mapping["pelvis"]], [1, 20])[:, 0]
    src = pm.to_blender(joints[[0, 19], pm.PELVIS])
    a = np.radians(50.0)
    turned = src @ np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]).T
    assert np.allclose(got[1] - got[0], turned[1] - turned[0], atol=1e-5)


def test_rigify_metarig_keeps_its_proportions_upright_on_the_floor(bpy_scene):
    """Rigify's Human metarig (A-pose, its own rolls and proportions): bone directions follow, feet on the floor."""
    obj = ir.rigify_metarig()
    preset, m = _retarget(obj, fixture_motion("upstream_012314"))
    assert preset == "RIGIFY"
    assert m["dir_max_deg"] < 0.05  # the segments the retarget drives point as the source's
    assert m["spine_dir_deg"] < 0.05  # upright: pelvis->spine as the source's
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5
    assert 30 < m["pos_mean_mm"] < 200  # its proportions are its own (hips 2x wider, higher on the pelvis)


def test_rigify_generated_rig_is_driven_through_its_fk_controls(bpy_scene):
    """A generated Rigify rig: keys on torso/spine_fk/neck/head/shoulder/*_fk, switches at FK; the ORG bones follow."""
    obj = ir.rigify_generated()
    for pb in obj.pose.bones:  # a user's rig left in IK, the neck following the torso half-way
        if "IK_FK" in pb.keys():
            pb["IK_FK"] = 0.0
    preset, m = _retarget(obj, fixture_motion("upstream_012314"))
    assert preset == "RIGIFY_RIG"
    assert m["dir_max_deg"] < 0.05 and m["spine_dir_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5
    assert all(obj.pose.bones[f"{b}_parent.{s}"]["IK_FK"] == 1.0 for b in ("thigh", "upper_arm") for s in "LR")
    curves = _fcurves(obj.animation_data.action)
    keyed = {fc.data_path.split('"')[1] for fc in curves}
    assert {"torso", "thigh_fk.L", "shin_fk.R", "upper_arm_fk.L", "hand_fk.R", "neck", "head"} <= keyed
    assert not any(b.startswith(("ORG-", "DEF-", "MCH-")) for b in keyed)
    located = {fc.data_path.split('"')[1] for fc in curves if fc.data_path.endswith("location")}
    assert located == {"torso"}


def _fcurves(action):
    from blender_addon.keying import LAYERED

    if not LAYERED:
        return list(action.fcurves)
    return [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags for fc in bag.fcurves]


def test_partial_rigify_rig_names_missing_joints_and_leaves_the_scene(bpy_scene):
    obj = ir.rigify_metarig()
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    for name in ("hand.L", "toe.R"):
        obj.data.edit_bones.remove(obj.data.edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    n_actions = len(bpy.data.actions)
    # (toe.R missing is no error: the toe becomes a virtual joint, sparse_rig)
    with pytest.raises(ValueError, match=r"^bone mapping: unmapped required bones: L_wrist$"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="jump")
    assert len(bpy.data.actions) == n_actions and obj.animation_data is None


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "mixamorig12:", "Armature|mixamorig:", ""])
def test_mixamo_prefixes(bpy_scene, tmp_path, prefix):
    obj = ir.mixamo_fbx(tmp_path, target_rest_y(np.ones(22)), prefix=prefix)
    preset, mapping = retarget.guess_mapping(obj)
    assert preset == "MIXAMO" and mapping["pelvis"] == prefix + "Hips" and len(mapping) == 22
