"""The Generate path: no model installed (reported plainly), and the plumbing with a plugged-in generate_fn."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import fixture_motion  # noqa: E402

import blender_addon  # noqa: E402
from blender_addon import generate  # noqa: E402


@pytest.fixture
def registered(bpy_scene):
    blender_addon.register()
    yield bpy_scene
    blender_addon.unregister()


def _counts():
    return len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.actions)


def test_generate_operator_without_a_model_says_so_and_changes_nothing(registered, monkeypatch, tmp_path):
    import mdd_core.resources

    monkeypatch.setattr(mdd_core.resources, "DEFAULT_MODEL_DIR", tmp_path / "no_default_model")
    before = _counts()
    with pytest.raises(RuntimeError, match="the default model is not installed"):
        bpy.ops.mdd.generate()
    assert _counts() == before


def test_create_rig_and_import_joints_operators(registered, tmp_path):
    assert bpy.ops.mdd.create_rig() == {"FINISHED"}
    rig_obj = registered.mdd.target
    np.save(tmp_path / "walk.npy", fixture_motion("01_walk_turn")[:40])
    assert bpy.ops.mdd.import_joints(filepath=str(tmp_path / "walk.npy")) == {"FINISHED"}
    assert rig_obj.animation_data.action.name == "walk [0]"
    np.save(tmp_path / "bad.npy", np.zeros((3, 4)))
    with pytest.raises(RuntimeError, match="expected shape"):
        bpy.ops.mdd.import_joints(filepath=str(tmp_path / "bad.npy"))
    assert bpy.ops.mdd.export_motion(filepath=str(tmp_path / "w.bvh")) == {"FINISHED"}
    assert (tmp_path / "w.bvh").stat().st_size > 0


def _fn_returning(joints):
    calls = []

    def fn(request, callback):
        (prompt, length), = request.segments
        samples, scale, steps, seed = request.samples, request.scale, request.steps, request.seed
        calls.append((prompt, length, samples, scale, steps, seed))
        return joints

    return fn, calls


def test_generate_into_scene_with_a_plugged_in_function(bpy_scene):
    motion = np.stack([fixture_motion("01_walk_turn")[:80], fixture_motion("06_tall_walk")[:80]])
    fn, calls = _fn_returning(motion)
    req = generate.GenerationRequest((("a person walks", 80),), samples=2, scale=2.5, steps=10, seed=3)
    keyed = generate.generate_into_scene(bpy_scene, req, fn)
    assert calls == [("a person walks", 80, 2, 2.5, 10, 3)]
    assert len(keyed.actions) == 2 and keyed.actions[0]["mdd_seed"] == 3 and keyed.obj.name == "SMPL22"


def test_generation_failures_leave_the_scene_as_it_was(bpy_scene):
    before = _counts()
    req = generate.GenerationRequest((("a person walks", 80),), samples=2)
    wrong, _ = _fn_returning(np.zeros((2, 60, 22, 3)))
    with pytest.raises(ValueError, match="expected 2 samples of 80 frames"):
        generate.generate_into_scene(bpy_scene, req, wrong)

    def broken(*args):
        raise RuntimeError("worker died")

    with pytest.raises(RuntimeError, match="worker died"):
        generate.generate_into_scene(bpy_scene, req, broken)
    nan = np.stack([fixture_motion("01_walk_turn")[:80]] * 2)
    nan[1, 40, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        generate.generate_into_scene(bpy_scene, req, _fn_returning(nan)[0])
    with pytest.raises(ValueError, match="81 frames; expected a whole number >= 40 and a multiple of 4"):
        generate.generate_into_scene(bpy_scene, generate.GenerationRequest((("x", 81),)), broken)
    assert _counts() == before


def test_import_joints_retargets_onto_a_mixamo_rig_through_the_panel_settings(registered, tmp_path):
    from addon_helpers import build_target_armature, target_rest_y

    from blender_addon.bone_names import PRESETS

    rig_obj = build_target_armature({j: "mixamorig:" + b for j, b in PRESETS["MIXAMO"].items()},
                                    target_rest_y(np.full(22, 1.1)), units=100.0)  # fmt: skip
    registered.mdd.target = rig_obj
    assert bpy.ops.mdd.fill_bone_map() == {"FINISHED"}
    rows = {row.joint: row.bone for row in registered.mdd.bone_map}
    assert len(rows) == 22 and rows["L_knee"] == "mixamorig:LeftLeg"
    np.save(tmp_path / "walk.npy", fixture_motion("01_walk_turn")[:40])
    assert bpy.ops.mdd.import_joints(filepath=str(tmp_path / "walk.npy")) == {"FINISHED"}
    assert rig_obj.animation_data.action["mdd_root_scale"] > 1.0
    registered.mdd.bone_map[4].bone = ""  # L_knee unmapped
    with pytest.raises(RuntimeError, match="unmapped required bones: L_knee"):
        bpy.ops.mdd.import_joints(filepath=str(tmp_path / "walk.npy"))
