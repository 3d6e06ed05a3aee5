"""Bone maps: the rig-family presets, the names-and-hierarchy matcher, mapping files, the panel's Save/Load and
batch ``--mapping``.

The families' rigs are built here with their real bone names and the extra bones real rigs carry between
the mapped ones (DAZ's twist bones and metatarsals, Character Creator's CC_Base_Pelvis, MakeHuman's second
limb bones), then retargeted as the panel does.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from blender_addon import bone_names as bn
from blender_addon import posemath as pm

# Second Life / OpenSim avatar names: in no preset, so only the names-and-hierarchy matcher reads them
SECOND_LIFE = {
    "pelvis": "mPelvis", "L_hip": "mHipLeft", "R_hip": "mHipRight", "spine1": "mTorso", "L_knee": "mKneeLeft",
    "R_knee": "mKneeRight", "spine2": "mSpine1", "L_ankle": "mAnkleLeft", "R_ankle": "mAnkleRight", "spine3": "mChest",
    "L_foot": "mFootLeft", "R_foot": "mFootRight", "neck": "mNeck", "L_collar": "mCollarLeft",
    "R_collar": "mCollarRight", "head": "mHead", "L_shoulder": "mShoulderLeft", "R_shoulder": "mShoulderRight",
    "L_elbow": "mElbowLeft", "R_elbow": "mElbowRight", "L_wrist": "mWristLeft", "R_wrist": "mWristRight",
}  # fmt: skip
# Bones real rigs of each family carry between mapped ones: (new bone, parent joint, child joints re-parented)
EXTRA = {
    "DAZ": [("lThighTwist", "L_hip", ["L_knee"]), ("rThighTwist", "R_hip", ["R_knee"]),
            ("lMetatarsals", "L_ankle", ["L_foot"]), ("rMetatarsals", "R_ankle", ["R_foot"]),
            ("abdomenUpper", "spine1", ["spine2"]), ("neckUpper", "neck", ["head"]),
            ("lShldrTwist", "L_shoulder", ["L_elbow"]), ("lForearmTwist", "L_elbow", ["L_wrist"]),
            ("rShldrTwist", "R_shoulder", ["R_elbow"]), ("rForearmTwist", "R_elbow", ["R_wrist"])],
    "CHARACTER_CREATOR": [("CC_Base_Pelvis", "pelvis", ["L_hip", "R_hip"]), ("CC_Base_NeckTwist02", "neck", ["head"])],
    "MAKEHUMAN": [("pelvis.L", "pelvis", ["L_hip"]), ("pelvis.R", "pelvis", ["R_hip"]),
                  ("spine05", "pelvis", ["spine1"]), ("spine03", "spine1", ["spine2"]),
                  ("upperleg02.L", "L_hip", ["L_knee"]), ("upperleg02.R", "R_hip", ["R_knee"]),
                  ("lowerleg02.L", "L_knee", ["L_ankle"]), ("lowerleg02.R", "R_knee", ["R_ankle"]),
                  ("shoulder01.L", "L_collar", ["L_shoulder"]), ("shoulder01.R", "R_collar", ["R_shoulder"]),
                  ("upperarm02.L", "L_shoulder", ["L_elbow"]), ("upperarm02.R", "R_shoulder", ["R_elbow"]),
                  ("lowerarm02.L", "L_elbow", ["L_wrist"]), ("lowerarm02.R", "R_elbow", ["R_wrist"]),
                  ("neck02", "neck", ["head"])],
}  # fmt: skip


def _tree(names: dict[str, str], extra=()) -> tuple[list[str], list[int], dict[str, int]]:
    """(bone names, parent indices, joint -> index) of an SMPL-shaped rig named ``names`` with ``extra`` bones
    inserted between joints (their heads half-way)."""
    bones = [names[j] for j in pm.JOINT_NAMES]
    parent = {names[j]: (names[pm.JOINT_NAMES[p]] if p >= 0 else None)
              for j, p in zip(pm.JOINT_NAMES, pm.PARENTS, strict=True)}  # fmt: skip
    for new, above, below in extra:
        bones.append(new)
        parent[new] = names[above]
        for j in below:
            parent[names[j]] = new
    index = {b: k for k, b in enumerate(bones)}
    return bones, [index[parent[b]] if parent[b] else -1 for b in bones], index


def _heads(bones: list[str], parents: list[int], rest: np.ndarray, extra=()) -> np.ndarray:
    """Bone heads: the joints' rest, an inserted bone half-way between its parent and its first child."""
    heads = np.zeros((len(bones), 3))
    heads[: pm.NUM_JOINTS] = rest
    for k, (_, _, below) in enumerate(extra, start=pm.NUM_JOINTS):
        child = pm.JOINT_NAMES.index(below[0])
        heads[k] = 0.5 * (heads[parents[k]] + rest[child])
    return heads


def _rest() -> np.ndarray:
    from addon_helpers import target_rest_y

    return pm.to_blender(target_rest_y(np.ones(22)))


@pytest.mark.parametrize("preset", list(bn.PRESETS))
@pytest.mark.parametrize("prefix", ["", "Armature_"])
def test_each_preset_is_found_with_any_prefix(preset, prefix):
    for table in bn._TABLES[preset]:
        names = [prefix + b for b in table.values()] + [prefix + "extra_bone"]
        found, mapping = bn.match_preset(names)
        assert found == preset and mapping == {j: prefix + b for j, b in table.items()}


def test_hierarchy_matcher_reads_second_life_names_and_leaves_the_spine_to_the_chain():
    bones, parents, _ = _tree(SECOND_LIFE)
    preset, mapping = bn.guess_mapping(bones, parents, _rest())
    assert preset == "HIERARCHY"
    want = {j: b for j, b in SECOND_LIFE.items() if not j.startswith("spine")}
    assert {j: b for j, b in mapping.items() if not j.startswith("spine")} == want
    assert set(mapping) - set(want) <= {"spine1", "spine2", "spine3"}


def test_hierarchy_matcher_skips_twist_bones():
    extra = [("mHipLeftTwist", "L_hip", ["L_knee"]), ("mElbowRightTwist", "R_elbow", ["R_wrist"])]
    bones, parents, _ = _tree(SECOND_LIFE, extra)
    mapping = bn.match_hierarchy(bones, parents, _heads(bones, parents, _rest(), extra))
    assert mapping["L_knee"] == "mKneeLeft" and mapping["R_wrist"] == "mWristRight"
    assert "mHipLeftTwist" not in mapping.values() and "mElbowRightTwist" not in mapping.values()


def test_a_rig_without_toe_bones_maps_all_but_the_toes_and_mocap_still_needs_them():
    from mdd_core.mocap.humanoid import match_humanoid
    from mdd_core.mocap.rigs import UnknownRigError

    bones, parents, _ = _tree(SECOND_LIFE)
    keep = [k for k, b in enumerate(bones) if b not in ("mFootLeft", "mFootRight")]
    where = {k: n for n, k in enumerate(keep)}
    sub_bones = [bones[k] for k in keep]
    sub_parents = [where[parents[k]] if parents[k] >= 0 else -1 for k in keep]
    heads = _rest()[keep]
    mapping = bn.match_hierarchy(sub_bones, sub_parents, heads)
    assert "L_foot" not in mapping and "R_foot" not in mapping and mapping["L_ankle"] == "mAnkleLeft"
    with pytest.raises(UnknownRigError, match="nothing below the L ankle 'mAnkleLeft'"):
        match_humanoid(sub_bones, sub_parents, heads)  # a mocap file must have its toes


def test_limbs_named_without_foot_hand_or_head_map_by_their_chains():
    """CesiumMan-style names (``leg_joint_L_3``, ``arm_joint_R_4``, ``neck_joint_2``): the ends of the leg, arm and
    neck chains stand for the ankle and toe, the wrist and the head."""
    names = {"pelvis": "torso_joint_1", "spine1": "torso_joint_2", "spine2": "torso_joint_3",
             "spine3": "torso_joint_4", "neck": "neck_joint_1", "head": "neck_joint_2"}
    for side in "LR":
        names |= {f"{side}_{j}": f"leg_joint_{side}_{k}" for k, j in enumerate(("hip", "knee", "ankle", "foot"), 1)}
        names |= {f"{side}_{j}": f"arm_joint_{side}_{k}"
                  for k, j in enumerate(("collar", "shoulder", "elbow", "wrist"), 1)}  # fmt: skip
    bones, parents, _ = _tree(names)
    mapping = bn.match_hierarchy(bones, parents, _rest())
    assert {j: b for j, b in mapping.items() if not j.startswith("spine")} == {
        j: b for j, b in names.items() if not j.startswith("spine")}  # fmt: skip


def test_one_missing_hand_is_refused_not_replaced_by_the_forearm():
    """The chain-end rule is for rigs that name no hand at all; a rig with one hand bone gone lacks that hand."""
    bones, parents, _ = _tree(SECOND_LIFE)
    keep = [k for k, b in enumerate(bones) if b != "mWristLeft"]
    where = {k: n for n, k in enumerate(keep)}
    with pytest.raises(ValueError, match=r"^bone names: no joint named like a left hand"):
        bn.match_hierarchy([bones[k] for k in keep], [where[parents[k]] if parents[k] >= 0 else -1 for k in keep],
                           _rest()[keep])  # fmt: skip


def test_unreadable_names_map_nothing_and_say_why():
    names = {j: f"Bone.{k:03d}" for k, j in enumerate(pm.JOINT_NAMES)}
    bones, parents, _ = _tree(names)
    assert bn.guess_mapping(bones, parents, _rest()) == ("NONE", {})
    with pytest.raises(ValueError, match=r"^bone names: no joint named like a left foot"):
        bn.match_hierarchy(bones, parents, _rest())


def test_mapping_file_round_trip_and_the_importers_reader(tmp_path):
    from mdd_core.mocap.mapping import read_mapping

    mapping = dict(bn.PRESETS["DAZ"])
    path = tmp_path / "daz.json"
    bn.write_mapping_file(path, mapping, armature="Genesis8Female", preset="DAZ")
    doc = json.loads(path.read_text())
    assert doc["format"] == "mdd-bone-map" and list(doc["mapping"]) == list(pm.JOINT_NAMES)
    assert bn.read_mapping_file(path) == mapping
    assert {j: p.a for j, p in read_mapping(path).items()} == mapping  # mdd import --mapping reads it too
    lines = tmp_path / "map.txt"
    lines.write_text("# SMPL joint   bone\npelvis  hip\nL_knee lShin\n")
    assert bn.read_mapping_file(lines) == {"pelvis": "hip", "L_knee": "lShin"}
    assert not list(tmp_path.glob(".*"))  # no temporary file left


@pytest.mark.parametrize("text, message", [
    ("pelvis hip\nspine3 chest neck 0.5\n", r"spine3: expected one bone name, not a point between two bones"),
    ("pelvis hip\nelbow lForearmBend\n", r"bad.txt:2: 'elbow' is not an SMPL joint"),
    ('{"format": "mdd-bone-map", "mapping": [1, 2]}', r"expected a JSON object"),
])  # fmt: skip
def test_bad_mapping_files_are_refused_in_one_line(tmp_path, text, message):
    path = tmp_path / ("bad.json" if text.startswith("{") else "bad.txt")
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        bn.read_mapping_file(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


# --- in Blender -------------------------------------------------------------------------------------------------


def _build(names: dict[str, str], extra=()):
    """An armature with ``names`` on the SMPL rest and the ``extra`` bones, connected where a child continues its
    parent, arbitrary rolls."""
    import bpy

    bones, parents, _ = _tree(names, extra)
    heads = _heads(bones, parents, _rest(), extra)
    arm = bpy.data.armatures.new("Character")
    obj = bpy.data.objects.new("Character", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    ebs = [arm.edit_bones.new(b) for b in bones]
    for k, eb in enumerate(ebs):
        kids = [c for c, p in enumerate(parents) if p == k]
        eb.head = heads[k].tolist()
        eb.tail = (heads[kids[0]] if kids else heads[k] + np.array([0, 0, 0.05])).tolist()
        eb.roll = 0.2 * k
    for k, p in enumerate(parents):
        if p >= 0:
            ebs[k].parent = ebs[p]
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


@pytest.mark.blender
@pytest.mark.parametrize("family", ["DAZ", "CHARACTER_CREATOR", "MAKEHUMAN", "VROID", "VRM", "AUTO_RIG_PRO",
                                    "SECOND_LIFE"])  # fmt: skip
def test_each_family_retargets_with_the_directions_of_the_motion(bpy_scene, family):
    import imported_rigs as ir
    from addon_helpers import fixture_motion

    from blender_addon import retarget

    names = SECOND_LIFE if family == "SECOND_LIFE" else bn.PRESETS[family]
    obj = _build(names, EXTRA.get(family, ()))
    preset, mapping = retarget.guess_mapping(obj)
    assert preset == ("HIERARCHY" if family == "SECOND_LIFE" else family)
    joints = fixture_motion("01_walk_turn")
    keyed = retarget.retarget_motion(obj, joints, name="walk", foot_lock=False)
    full = [names[j] for j in pm.JOINT_NAMES]
    m = ir.measure(obj, full, joints, ir.world_rest_heads(obj, full), keyed.actions[0]["mdd_root_scale"])
    # spine joints the matcher leaves out are taken from the chain: all three exist here, so none is virtual
    assert "mdd_virtual_joints" not in keyed.actions[0]
    assert m["dir_max_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5, m


@pytest.mark.blender
def test_panel_fill_save_and_load_the_bone_map(bpy_scene, tmp_path):
    import bpy

    import blender_addon

    blender_addon.register()
    try:
        obj = _build(SECOND_LIFE)
        s = bpy.context.scene.mdd
        s.target = obj
        assert bpy.ops.mdd.fill_bone_map() == {"FINISHED"}
        rows = {r.joint: r.bone for r in s.bone_map}
        assert rows["L_elbow"] == "mElbowLeft" and rows["spine3"] == ""  # the spine comes from the chain
        next(r for r in s.bone_map if r.joint == "spine3").bone = "mChest"  # a user's row survives the round trip
        path = tmp_path / "sl.json"
        assert bpy.ops.mdd.save_bone_map(filepath=str(path)) == {"FINISHED"}
        saved = {r.joint: r.bone for r in s.bone_map}
        s.bone_map.clear()
        assert bpy.ops.mdd.load_bone_map(filepath=str(path)) == {"FINISHED"}
        assert {r.joint: r.bone for r in s.bone_map} == {j: saved.get(j, "") for j in pm.JOINT_NAMES}
        other = tmp_path / "other.json"
        bn.write_mapping_file(other, {**saved, "head": "mSkull"})
        with pytest.raises(RuntimeError, match=r"has no bone 'mSkull'"):
            bpy.ops.mdd.load_bone_map(filepath=str(other))
        assert {r.joint: r.bone for r in s.bone_map} == {j: saved.get(j, "") for j in pm.JOINT_NAMES}  # unchanged
    finally:
        blender_addon.unregister()


@pytest.mark.blender
def test_batch_target_with_a_mapping_file(bpy_scene, tmp_path, capsys):
    """A character whose bones no preset or matcher reads: a mapping file makes it work; a wrong one is one line."""
    import bpy
    from addon_helpers import fixture_motion

    from blender_addon import batch

    names = {j: f"Bone.{k:03d}" for k, j in enumerate(pm.JOINT_NAMES)}
    _build(names)
    character = tmp_path / "plain.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(character))
    joints = tmp_path / "walk.npy"
    np.save(joints, fixture_motion("01_walk_turn").astype(np.float32))
    base = ["--joints", str(joints), "--target", str(character), "--save-joints", str(tmp_path / "j.npy")]
    assert batch.main(base) == 2
    assert "unmapped required bones" in capsys.readouterr().err
    mapping = tmp_path / "plain.txt"
    mapping.write_text("".join(f"{j} {b}\n" for j, b in names.items()))
    bvh = tmp_path / "walk.bvh"  # the BVH of the character's motion names its bones by the same map
    assert batch.main([*base, "--mapping", str(mapping), "--out", str(tmp_path / "out.blend"), "--export",
                       str(bvh)]) == 0  # fmt: skip
    assert (tmp_path / "out.blend").is_file()
    text = bvh.read_text()
    assert text.count("ROOT ") + text.count("JOINT ") == 22
    mapping.write_text("pelvis Bone.999\n")
    out = tmp_path / "again.blend"
    assert batch.main([*base, "--mapping", str(mapping), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: --mapping {mapping}: armature 'Character' has no bone 'Bone.999'"] and not out.exists()
