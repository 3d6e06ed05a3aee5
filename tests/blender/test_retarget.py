"""Retargeting onto armatures with other names, rests, proportions and units."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import build_target_armature as _build  # noqa: E402
from addon_helpers import fixture_motion, target_rest_y  # noqa: E402
from imported_rigs import evaluated_heads  # noqa: E402

from blender_addon import bone_names as bn  # noqa: E402
from blender_addon import keying, retarget  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402
from blender_addon import retarget_math as rm  # noqa: E402


def _world(obj, bone_names, frames):
    """World heads of the evaluated pose, in the motion's axes (Y up)."""
    return pm.from_blender(evaluated_heads(obj, bone_names, frames))


def _mixamo_names(prefix="mixamorig:"):
    return {j: prefix + b for j, b in bn.PRESETS["MIXAMO"].items()}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_mixamo_rig_follows_bone_directions_with_scaled_root(bpy_scene):
    joints = fixture_motion("01_walk_turn")
    scale = np.linspace(0.9, 1.25, 22)
    obj = _build(_mixamo_names(), target_rest_y(scale), units=100.0)
    preset, mapping = retarget.guess_mapping(obj)
    assert preset == "MIXAMO" and len(mapping) == 22
    keyed = retarget.retarget_motion(obj, joints, name="walk", foot_lock=False)
    names = [mapping[j] for j in pm.JOINT_NAMES]
    frames = [1, 40, 80, 120, 160]
    got = _world(obj, names, frames)
    want = joints[[f - 1 for f in frames]]
    for j in range(1, 22):
        if pm.PARENTS[j] in (pm.PELVIS, pm.SPINE3) and j not in (pm.SPINE1, pm.NECK):
            continue  # hips and collars sit where the target's own pelvis/chest put them
        par = pm.PARENTS[j]
        cos = np.sum(_unit(got[:, j] - got[:, par]) * _unit(want[:, j] - want[:, par]), -1)
        assert cos.min() > 1 - 1e-8, pm.JOINT_NAMES[j]
    ratio = keyed.actions[0]["mdd_root_scale"]
    assert ratio == pytest.approx(rm.leg_length(target_rest_y(scale)) / rm.leg_length(joints), rel=1e-6)
    offset = np.array([0.5, 0.0, 0.2])  # the object's location, in Y-up axes
    placed = got[:, 0] - (ratio * want[:, 0] + offset)
    assert np.abs(placed[:, [0, 2]]).max() < 1e-6  # the motion is placed at the object
    assert np.ptp(placed[:, 1]) < 1e-6 and abs(placed[0, 1]) < 0.02  # lifted once, to put the feet on the floor
    assert all(obj.pose.bones[n].rotation_mode == "QUATERNION" for n in names)
    assert obj.pose.bones["neck_mid"].rotation_mode == "XYZ"


def test_foot_lock_pins_ankles_in_contact(bpy_scene):
    joints = fixture_motion("01_walk_turn")
    scale = np.ones(22)
    scale[[pm.L_KNEE, pm.R_KNEE]] = 1.2  # longer thighs, same shins: the feet would slide
    rest_y = target_rest_y(scale)
    obj = _build(_mixamo_names(""), rest_y, extra=False)
    contacts = rm.foot_contacts(joints)
    assert 0.2 < contacts.mean() < 0.9
    names = [bn.PRESETS["MIXAMO"][j] for j in pm.JOINT_NAMES]
    spreads = {}
    for lock in (False, True):
        retarget.retarget_motion(obj, joints, name=f"walk {lock}", foot_lock=lock)
        got = _world(obj, names, range(1, 161))
        lengths = pm.bone_lengths(got)
        assert np.abs(lengths - pm.bone_lengths(rest_y)).max() < 1e-6  # the target keeps its proportions
        spreads[lock] = 0.0
        for side, (hip, ankle) in enumerate(((pm.L_HIP, pm.L_ANKLE), (pm.R_HIP, pm.R_ANKLE))):
            leg = lengths[0, pm.PRIMARY_CHILD[hip]] + lengths[0, ankle]
            for a, b in rm._runs(contacts[:, side]):
                seg = got[a : b + 1, ankle]
                stretched = np.abs(np.linalg.norm(seg - got[a : b + 1, hip], axis=-1) - leg) < 1e-5
                held = seg[~stretched] if lock and (~stretched).any() else seg  # where the pin is reached
                # held horizontally (Y up here); heights stay the motion's (retarget_math._foot_offsets says why)
                off = np.linalg.norm((seg - np.median(held, 0))[:, [0, 2]], axis=-1)
                spreads[lock] = max(spreads[lock], off.max())
                if lock:  # pinned, or the leg is fully stretched toward the pin
                    assert np.all((off < 1e-4) | stretched)
    assert spreads[True] < 0.5 * spreads[False] and spreads[False] > 0.01


def test_rigify_names_and_mapping_errors(bpy_scene):
    obj = _build(dict(bn.PRESETS["RIGIFY"]), target_rest_y(np.ones(22)), extra=False)
    assert retarget.guess_mapping(obj)[0] == "RIGIFY"
    retarget.retarget_motion(obj, fixture_motion("03_jump"), name="jump")
    _, mapping = retarget.guess_mapping(obj)
    partial = {k: v for k, v in mapping.items() if k not in ("L_wrist", "neck")}
    with pytest.raises(ValueError, match="unmapped required bones: neck, L_wrist"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="x", mapping=partial)
    swapped = {**mapping, "L_knee": mapping["R_knee"], "R_knee": mapping["L_knee"]}
    with pytest.raises(ValueError, match=r"must be under 'thigh.L' \(L_hip\)"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="x", mapping=swapped)
    with pytest.raises(ValueError, match="not in the armature: nope"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="x", mapping={**mapping, "head": "nope"})


def test_failed_retarget_restores_rotation_modes(bpy_scene, monkeypatch):
    obj = _build(_mixamo_names(), target_rest_y(np.ones(22)))
    n_actions = len(bpy.data.actions)

    def boom(*args):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(keying, "_fill_action", boom)
    with pytest.raises(RuntimeError, match="injected"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="x")
    assert {pb.rotation_mode for pb in obj.pose.bones} == {"XYZ"}
    assert len(bpy.data.actions) == n_actions and obj.animation_data is None
