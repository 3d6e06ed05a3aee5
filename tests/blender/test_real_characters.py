"""Retargeting onto characters made by other people (tests/data/characters/LICENSE.md), imported at defaults.

The files are not committed (see LICENSE.md); each test skips when its file is missing. Run with
``MDD_CHARACTERS=<folder holding them>`` or with them copied into ``tests/data/characters``.
"""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

import imported_rigs as ir  # noqa: E402
import real_characters as rc  # noqa: E402
from addon_helpers import fixture_motion  # noqa: E402

from blender_addon import posemath as pm  # noqa: E402
from blender_addon import retarget, sparse_rig  # noqa: E402

BY_KEY = {c.key: c for c in rc.CHARACTERS}


def _load(key: str):
    c = BY_KEY[key]
    path = rc.path_of(c)
    if path is None:
        pytest.skip(f"{c.file} not in {rc.folder()} (tests/data/characters/LICENSE.md says where it comes from)")
    assert rc.sha256(path) == c.sha256, f"{path}: not the file LICENSE.md lists"
    return rc.import_character(path)


def _retarget(obj, motion: str) -> tuple[str, dict]:
    preset, mapping = retarget.guess_mapping(obj)
    assert len(mapping) == 22, (preset, sorted(set(pm.JOINT_NAMES) - set(mapping)))
    joints = fixture_motion(motion)
    keyed = retarget.retarget_motion(obj, joints, name=motion, foot_lock=False)
    names = [mapping[j] for j in pm.JOINT_NAMES]
    scale = keyed.actions[0]["mdd_root_scale"]
    return preset, ir.measure(obj, names, joints, ir.world_rest_heads(obj, names), scale)


def test_male_base_mesh_maps_by_name(bpy_scene):
    """A Rigify-named metarig whose neck is one bone: spine.005 is its head (no spine.006)."""
    obj = _load("male_base_mesh")
    preset, mapping = retarget.guess_mapping(obj)
    assert preset == "RIGIFY" and len(mapping) == 22
    assert mapping["neck"] == "spine.004" and mapping["head"] == "spine.005" and mapping["pelvis"] == "spine"
    assert "spine.006" not in obj.data.bones


@pytest.mark.parametrize("motion", ["upstream_012314", "01_walk_turn"])
def test_male_base_mesh_follows_the_motion_upright_on_the_floor(bpy_scene, motion):
    """Bone directions as the source's, upright, feet on the floor; positions differ by its own proportions."""
    obj = _load("male_base_mesh")
    _, m = _retarget(obj, motion)
    assert m["dir_max_deg"] < 0.05 and m["spine_dir_deg"] < 0.05
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5
    # measured 131 mm mean / 395 mm max (upstream_012314) and 76 / 131 mm (01_walk_turn): its arms, neck and
    # hips are not SMPL's (benchmarks/real_characters.py); the bound only catches a pose gone wrong
    assert m["pos_mean_mm"] < 200 and m["pos_max_mm"] < 500


def test_male_base_mesh_skin_moves_with_the_rig(bpy_scene):
    """The imported mesh is skinned to the keyed bones: its evaluated vertices follow the walk."""
    obj = _load("male_base_mesh")
    _retarget(obj, "01_walk_turn")
    body = [o for o in bpy.data.objects if o.type == "MESH" and o.parent == obj][0]
    centres = []
    for f in (1, 80, 160):
        bpy.context.scene.frame_set(f)
        ev = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
        me = ev.to_mesh()
        co = np.array([ev.matrix_world @ v.co for v in me.vertices])
        ev.to_mesh_clear()
        centres.append(co.mean(axis=0))
    assert np.linalg.norm(centres[2][:2] - centres[0][:2]) > 0.5  # the walk carries the body along


def test_mannequiny_maps_by_unreal_names_but_lacks_a_spine_bone(bpy_scene):
    """GDQuest's Mannequiny: UE-style names (``clavicle.l``) map 21 joints; with two spine bones the retarget
    keys it through a virtual spine2 and says so in one INFO line."""
    obj = _load("mannequiny")
    preset, mapping = retarget.guess_mapping(obj)
    assert preset == "UNREAL" and len(mapping) == 21
    assert sorted(set(pm.JOINT_NAMES) - set(mapping)) == list(BY_KEY["mannequiny"].missing) == ["spine3"]
    assert mapping["L_collar"] == "clavicle.l" and mapping["spine2"] == "spine_02"
    assert retarget.check_target(obj) == "UNREAL"
    reports = []
    keyed = retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="walk",
                                     report=lambda level, msg: reports.append((level, msg)))  # fmt: skip
    assert keyed.actions[0]["mdd_virtual_joints"] == "spine2"
    assert [m for level, m in reports if "virtual" in m] == [
        f"{obj.name!r} has no bones for spine2: retargeted with those as virtual joints (no bone: their bend is "
        "not keyed)"]  # fmt: skip


@pytest.mark.parametrize("side", ["_l", ".l", "_L", ".L"])
def test_unreal_preset_on_a_full_mannequin_skeleton(bpy_scene, tmp_path, side):
    """A UE4-mannequin-named rig (built here) maps all 22 joints and,
    with the motion's proportions, reproduces its joints."""
    from addon_helpers import target_rest_y

    from blender_addon import bone_names as bn

    names = bn._unreal(side)
    heads = pm.to_blender(target_rest_y(np.ones(22)))
    obj = ir._armature("Mannequin", names, heads, ir._tails(heads))
    preset, m = _retarget(obj, "01_walk_turn")
    assert preset == "UNREAL"
    assert m["pos_max_mm"] < 0.5 and m["dir_max_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def _retarget_sparse(obj, motion: str) -> tuple[tuple[str, ...], dict]:
    _, mapping = retarget.guess_mapping(obj)
    full, virtual = sparse_rig.sparse_mapping(obj, mapping)
    joints = fixture_motion(motion)
    keyed = retarget.retarget_motion(obj, joints, name=motion, foot_lock=False)
    assert keyed.actions[0]["mdd_virtual_joints"] == ", ".join(virtual)
    return virtual, rc.measure_sparse(obj, full, virtual, joints, keyed.actions[0]["mdd_root_scale"])


@pytest.mark.parametrize("motion", ["upstream_012314", "01_walk_turn"])
def test_mannequiny_through_a_virtual_spine_joint(bpy_scene, motion):
    """Two spine bones: spine2 is virtual, spine_01/spine_02 are spine1/spine3; the driven segments follow the
    source, the spine loses only the bend it cannot make (spine1 -> spine3), feet on the rest's floor."""
    obj = _load("mannequiny")
    virtual, m = _retarget_sparse(obj, motion)
    assert virtual == ("spine2",)
    assert m["dir_max_deg"] < 0.05 and m["spine_dir_deg"] < 0.05
    assert m["skipped_max_deg"] < 12.0  # measured 8.9° (upstream_012314), 2.0° (01_walk_turn): the lost bend
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def test_stale_pose_scale_of_an_imported_character_is_reset(bpy_scene):
    """The glTF importer leaves the last evaluated frame of the character's own animation on its pose bones
    (Mannequiny: thigh.l scale 1.026); keying resets it on the keyed bones, else the legs come out long."""
    obj = _load("mannequiny")
    assert tuple(obj.pose.bones["thigh.l"].scale) != (1.0, 1.0, 1.0)
    retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="walk", foot_lock=False)
    assert tuple(obj.pose.bones["thigh.l"].scale) == (1.0, 1.0, 1.0)


def test_a_full_rig_has_no_virtual_joints(bpy_scene):
    """The male base mesh maps all 22 joints: nothing is virtual, and its action says so."""
    obj = _load("male_base_mesh")
    _, mapping = retarget.guess_mapping(obj)
    assert sparse_rig.sparse_mapping(obj, mapping) == (mapping, ())
    keyed = retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="a", foot_lock=True)
    assert "mdd_virtual_joints" not in keyed.actions[0]


def test_sparse_retarget_still_names_required_joints(bpy_scene):
    obj = _load("mannequiny")
    _, mapping = retarget.guess_mapping(obj)
    del mapping["L_wrist"], mapping["neck"]
    with pytest.raises(ValueError, match=r"^bone mapping: unmapped required bones: neck, L_wrist$"):
        retarget.retarget_motion(obj, fixture_motion("03_jump"), name="jump", mapping=mapping)


def test_stale_pose_scale_is_reset_and_the_pose_exact(bpy_scene):
    """Without any character file: a pose scale left on a mapped bone is reset by the keying (exact joints)."""
    from addon_helpers import target_rest_y

    from blender_addon import bone_names as bn

    heads = pm.to_blender(target_rest_y(np.ones(22)))
    obj = ir._armature("Rig", dict(bn.PRESETS["MIXAMO"]), heads, ir._tails(heads))
    obj.pose.bones["LeftUpLeg"].scale = (1.0, 1.05, 1.0)
    _, m = _retarget(obj, "01_walk_turn")
    assert tuple(obj.pose.bones["LeftUpLeg"].scale) == (1.0, 1.0, 1.0)
    assert m["pos_max_mm"] < 0.5


@pytest.mark.parametrize("drop", [("spine2",), ("spine2", "L_collar", "R_collar"), ("spine2", "spine3"),
                                  ("spine2", "spine3", "L_collar", "R_collar"), ("L_foot", "R_foot")])
def test_sparse_retarget_without_spine_bones_or_collars(bpy_scene, drop):
    """Rigs built without some bones (as RiggedFigure/CesiumMan lack collars and a spine bone): those joints are
    virtual, the rest is keyed; driven segments follow the source, upright, feet on the floor."""
    obj = rc.rig_without(drop)
    preset, mapping = retarget.guess_mapping(obj)
    assert retarget.check_target(obj) == preset == "MIXAMO"  # retarget_motion keys it through sparse_rig
    full, virtual = sparse_rig.sparse_mapping(obj, mapping)
    assert set(virtual) == set(drop)
    joints = fixture_motion("upstream_012314")
    keyed = retarget.retarget_motion(obj, joints, name="clip", foot_lock=False)
    m = rc.measure_sparse(obj, full, virtual, joints, keyed.actions[0]["mdd_root_scale"])
    assert m["dir_max_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5
    assert m["spine_dir_deg"] < 0.05
    assert m["skipped_max_deg"] < 15.0


def test_reset_pose_scale_is_put_back_when_keying_fails(bpy_scene, monkeypatch):
    """The stale-scale reset is undone with everything else when the keying fails midway."""
    from addon_helpers import target_rest_y

    from blender_addon import bone_names as bn
    from blender_addon import keying

    heads = pm.to_blender(target_rest_y(np.ones(22)))
    obj = ir._armature("Rig", dict(bn.PRESETS["MIXAMO"]), heads, ir._tails(heads))
    obj.pose.bones["LeftUpLeg"].scale = (1.0, 1.05, 1.0)

    def failing_fill(*args):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(keying, "_fill_action", failing_fill)
    with pytest.raises(RuntimeError, match="injected"):
        retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="walk", foot_lock=False)
    assert tuple(round(v, 6) for v in obj.pose.bones["LeftUpLeg"].scale) == (1.0, 1.05, 1.0)


@pytest.mark.parametrize("key", [c.key for c in rc.CHARACTERS])
def test_every_character_follows_the_motion_upright_on_the_floor(bpy_scene, key):
    """Each character imported at its importer's defaults and mapped as batch ``--target`` maps it (the guess, a
    VRM's own table, a mapping file): the driven segments point as the source's, the spine upright, the lowest foot
    at the rest's floor; joints it has no bone for are the ones listed; a rig that cannot be keyed is refused in
    one line."""
    c = BY_KEY[key]
    obj = _load(key)
    mapping = rc.character_mapping(c, obj, rc.path_of(c))
    if c.refused:
        with pytest.raises(ValueError, match=c.refused) as err:
            retarget.check_target(obj, mapping)
        assert "\n" not in str(err.value)
        return
    full, virtual = sparse_rig.sparse_mapping(obj, mapping)
    assert set(virtual) <= set(sparse_rig.OPTIONAL_JOINTS)
    joints = fixture_motion("01_walk_turn")
    keyed = retarget.retarget_motion(obj, joints, name="walk", mapping=mapping, foot_lock=False)
    assert keyed.actions[0].get("mdd_virtual_joints", "") == ", ".join(virtual)
    m = rc.measure_sparse(obj, full, virtual, joints, keyed.actions[0]["mdd_root_scale"])
    assert m["dir_max_deg"] < 0.05 and m["spine_dir_deg"] < 0.05, m
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5, m


@pytest.mark.parametrize("key", ["cryptovoxels", "mixamo_fbx"])
def test_batch_onto_a_real_character_file(bpy_scene, tmp_path, key):
    """``python -m blender_addon.batch --joints ... --target FILE``: a VRM (its humanoid table) and a Mixamo FBX,
    exported as FBX with the character's own skin, read back at the FBX importer's defaults."""
    from blender_addon import batch

    c = BY_KEY[key]
    path = rc.path_of(c)
    if path is None:
        pytest.skip(f"{c.file} not in {rc.folder()}")
    np.save(tmp_path / "walk.npy", fixture_motion("01_walk_turn").astype(np.float32))
    out, fbx = tmp_path / "scene.blend", tmp_path / "walk.fbx"
    assert batch.main(["--joints", str(tmp_path / "walk.npy"), "--target", str(path), "--out", str(out),
                       "--export", str(fbx)]) == 0  # fmt: skip
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(fbx)) == {"FINISHED"}
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    skins = [o for o in bpy.data.objects if o.type == "MESH"
             and any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers)]  # fmt: skip
    assert skins and arm.animation_data is not None and arm.animation_data.action is not None
