"""Keying joints onto the SMPL-22 rig, read back from Blender's evaluated pose."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import CASES, evaluated_joints, fixture_motion  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402
from mdd_core.representation import default_target_joints, mirror_joints  # noqa: E402


def _bag(act):
    return act.layers[0].strips[0].channelbag(act.slots[0]) if keying.LAYERED else act


@pytest.mark.parametrize("case", CASES + ("upstream_012314",))
def test_evaluated_pose_matches_joints_within_1mm(bpy_scene, case):
    joints = fixture_motion(case)
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(joints))
    keyed = keying.key_motion(obj, joints, name="a motion")
    got = evaluated_joints(obj, range(1, len(joints) + 1))
    err = np.linalg.norm(got - joints, axis=-1)
    assert err.max() < 1e-3  # the bound
    assert err.max() < 1e-5  # measured: <= 0.002 mm
    assert keyed.location_bones == [[]]


def test_template_rig_gets_location_keys_where_proportions_differ(bpy_scene):
    joints = fixture_motion("upstream_012314")
    obj = rig.build_rig(bpy_scene)  # template T-pose: hips and collars sit elsewhere than in SMPL
    keyed = keying.key_motion(obj, joints, name="real clip")
    assert sorted(keyed.location_bones[0]) == ["L_collar", "L_hip", "R_collar", "R_hip"]
    assert np.linalg.norm(evaluated_joints(obj, range(1, 171)) - joints, axis=-1).max() < 1e-5


def test_samples_become_actions_and_nla_tracks_with_one_active(bpy_scene):
    base = fixture_motion("01_walk_turn")[:100]
    samples = np.stack([base, pm.in_place(base), mirror_joints(base)])
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(samples))
    keyed = keying.key_motion(obj, samples, name="a person walks", active=1, metadata={"seed": 7}, exact_handles=True)
    ad = obj.animation_data
    assert [a.name for a in keyed.actions] == [f"a person walks [{k}]" for k in range(3)]
    assert [tr.mute for tr in ad.nla_tracks] == [True, False, True]
    assert ad.action == keyed.actions[1] and all(a.use_fake_user for a in keyed.actions)
    assert keyed.actions[2]["mdd_seed"] == 7 and keyed.actions[2]["mdd_sample"] == 2
    assert (bpy_scene.frame_start, bpy_scene.frame_end, bpy_scene.render.fps) == (1, 100, 20)
    if keying.LAYERED:
        assert ad.action_slot.identifier == "OB" + obj.name
    assert np.abs(evaluated_joints(obj, [1, 50, 100]) - samples[1][[0, 49, 99]]).max() < 1e-5
    keying.activate_sample(obj, keyed.actions[2])
    assert [tr.mute for tr in ad.nla_tracks] == [True, True, False]
    assert np.abs(evaluated_joints(obj, [1, 50, 100]) - samples[2][[0, 49, 99]]).max() < 1e-5
    bag = _bag(keyed.actions[0])
    assert len(bag.fcurves) == 91 + 3 * len(keyed.location_bones[0])  # the mirrored sample widens the fit
    fc = bag.fcurves.find('pose.bones["L_knee"].rotation_quaternion', index=2)
    assert fc.group.name == "L_knee" and len(fc.keyframe_points) == 100
    kp = fc.keyframe_points
    assert {k.interpolation for k in kp} == {"LINEAR"} and {k.type for k in kp} == {"GENERATED"}
    before = np.array([k.handle_left[:] + k.handle_right[:] for k in kp])
    fc.update()  # the keys were written without update(): it must change nothing
    assert np.abs(np.array([k.handle_left[:] + k.handle_right[:] for k in kp]) - before).max() < 1e-6


def test_actions_are_saved_with_the_blend(bpy_scene, tmp_path):
    obj = rig.build_rig(bpy_scene)
    keying.key_motion(obj, np.stack([fixture_motion("02_turn_in_place")] * 2), name="turn")
    path = tmp_path / "s.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert sorted(a.name for a in bpy.data.actions) == ["turn [0]", "turn [1]"]
    assert len(bpy.data.objects["SMPL22"].animation_data.nla_tracks) == 2


def test_existing_action_is_stashed(bpy_scene):
    obj = rig.build_rig(bpy_scene)
    obj.pose.bones["pelvis"].keyframe_insert("location", frame=1)
    user_action = obj.animation_data.action
    keying.key_motion(obj, fixture_motion("02_turn_in_place"), name="turn")
    stash = obj.animation_data.nla_tracks[keying.STASH_TRACK]
    assert stash.mute and stash.strips[0].action == user_action


def _state(obj):
    ad = obj.animation_data
    return (len(bpy.data.actions), len(bpy.data.objects), len(bpy.data.armatures), ad is not None,
            ad.action if ad else None, len(ad.nla_tracks) if ad else 0, bpy.context.scene.frame_end,
            bpy.context.scene.render.fps)  # fmt: skip


@pytest.mark.parametrize("existing", [False, True])
def test_failure_midway_leaves_the_scene_as_it_was(bpy_scene, monkeypatch, existing):
    obj = rig.build_rig(bpy_scene)
    if existing:
        obj.pose.bones["pelvis"].keyframe_insert("location", frame=1)
    before = _state(obj)
    real_fill, calls = keying._fill_action, []

    def failing_fill(*args):
        calls.append(1)
        if len(calls) == 3:  # after two actions were made and filled
            raise RuntimeError("injected failure")
        return real_fill(*args)

    monkeypatch.setattr(keying, "_fill_action", failing_fill)
    with pytest.raises(RuntimeError, match="injected"):
        keying.key_motion(obj, np.stack([fixture_motion("03_jump")] * 4), name="jump")
    assert len(calls) == 3 and _state(obj) == before
    assert all(not a.name.startswith(("jump", "mdd_template")) for a in bpy.data.actions)


def test_bad_input_is_refused_before_any_change(bpy_scene):
    obj = rig.build_rig(bpy_scene)
    before = _state(obj)
    with pytest.raises(ValueError, match="expected shape"):
        keying.key_motion(obj, np.zeros((10, 21, 3)), name="x")
    with pytest.raises(ValueError, match="active"):
        keying.key_motion(obj, np.zeros((10, 22, 3)), name="x", active=1)
    plain = bpy.data.objects.new("plain", bpy.data.armatures.new("plain"))
    with pytest.raises(ValueError, match="22 SMPL bones"):
        keying.key_motion(plain, fixture_motion("03_jump"), name="x")
    assert _state(obj)[:1] == before[:1] and obj.animation_data is None


def test_in_place_keeps_the_pelvis_over_the_origin(bpy_scene):
    joints = fixture_motion("06_tall_walk")
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(joints))
    keying.key_motion(obj, joints, name="walk", in_place=True)
    got = evaluated_joints(obj, [1, 100, 200])
    assert np.abs(got[:, 0, [0, 2]]).max() < 1e-6
    assert np.abs(got[:, :, 1] - joints[[0, 99, 199], :, 1]).max() < 1e-5


def test_rig_structure(bpy_scene):
    obj = rig.build_rig(bpy_scene)
    bones = obj.data.bones
    assert len(bones) == 22 and rig.is_smpl_rig(obj) and obj[rig.RIG_TAG] == 1
    assert all(b.length > 0.04 for b in bones) and not any(b.use_connect for b in bones)
    rest = rig.rest_pose_of(obj)
    assert np.allclose(pm.from_blender(rest.heads), rig.template_rest_joints(), atol=1e-6)
    template = pm.bone_lengths(default_target_joints())
    assert np.allclose(pm.bone_lengths(rig.template_rest_joints())[1:], template[1:])
    assert bones["L_knee"].parent.name == "L_hip" and bones["L_foot"].children[:] == []
    assert np.allclose([np.linalg.det(m) for m in rest.bone_rot], 1.0)
    assert bpy.context.view_layer.objects.active == obj


def test_fallback_writer_without_curve_templates_gives_the_same_keys(bpy_scene, monkeypatch):
    """The path 4.2 takes (and any layered version without ``new_from_fcurve``)."""
    joints = fixture_motion("02_turn_in_place")
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(joints))
    fast = keying.key_motion(obj, joints, name="fast")
    real_init = keying._Writer.__init__

    def no_copy(self, *args):
        real_init(self, *args)
        self._copy = False

    monkeypatch.setattr(keying._Writer, "__init__", no_copy)
    slow = keying.key_motion(obj, joints, name="slow")
    a, b = _bag(fast.actions[0]), _bag(slow.actions[0])
    for fa in a.fcurves:
        fb = b.fcurves.find(fa.data_path, index=fa.array_index)
        assert [k.co[:] for k in fa.keyframe_points] == [k.co[:] for k in fb.keyframe_points]
        assert {k.interpolation for k in fb.keyframe_points} == {"LINEAR"} and fb.group.name == fa.group.name
    assert np.linalg.norm(evaluated_joints(obj, range(1, 41)) - joints, axis=-1).max() < 1e-5
