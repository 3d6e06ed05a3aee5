"""Rotation animation on the rig's fixed skeleton (``exact_joints=False``) against exact joints."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import evaluated_joints, fixture_motion  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402


def _stretchy(joints: np.ndarray) -> np.ndarray:
    """The clip with shins and forearms breathing +-6 % over time, as generated clips' bones do."""
    out = joints.copy()
    t = np.arange(len(joints))
    for j in (pm.L_ANKLE, pm.R_ANKLE, pm.L_WRIST, pm.R_WRIST):
        f = 1 + 0.06 * np.sin(t / 7.0 + j)
        seg = joints[:, j] - joints[:, pm.PARENTS[j]]
        moved = out[:, pm.PARENTS[j]] + f[:, None] * seg - out[:, j]
        for k in [j] + [c for c in range(22) if pm.PARENTS[c] == j]:  # the joint and its leaf child
            out[:, k] += moved
    return out


def _paths(action) -> set[str]:
    bag = action.layers[0].strips[0].channelbag(action.slots[0]) if keying.LAYERED else action
    return {fc.data_path for fc in bag.fcurves}


def test_rotation_only_keeps_the_rigs_bones_and_keys_the_root_only(bpy_scene):
    joints = _stretchy(fixture_motion("01_walk_turn"))
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(joints))
    exact = keying.key_motion(obj, joints, name="exact")
    assert {"L_ankle", "R_wrist"} <= set(exact.location_bones[0])
    err_exact = np.linalg.norm(evaluated_joints(obj, range(1, len(joints) + 1)) - joints, axis=-1)
    assert err_exact.max() < 1e-5
    obj.animation_data_clear()
    rot = keying.key_motion(obj, joints, name="rotation", exact_joints=False)
    assert rot.location_bones == [[]]
    locs = {p for p in _paths(rot.actions[0]) if p.endswith(".location")}
    assert locs == {'pose.bones["pelvis"].location'}
    got = evaluated_joints(obj, range(1, len(joints) + 1))
    rest_len = pm.bone_lengths(pm.fit_rest_joints(joints))
    assert np.abs(pm.bone_lengths(got) - rest_len).max() < 1e-5  # the rig's own bone lengths, every frame
    err = np.linalg.norm(got - joints, axis=-1)
    seg = np.linalg.norm(joints[:, pm.L_ANKLE] - joints[:, pm.L_KNEE], axis=-1)
    assert 0.005 < err.max() < 0.07 * seg.max()  # what it costs: about the length change, not more
    assert err[:, : pm.L_ANKLE].max() < 1e-5  # joints above the breathing bones stay exact
