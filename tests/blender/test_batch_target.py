"""Batch mode onto a user's character (``--target``): files written by Blender's own FBX and glTF exporters and
a saved .blend, made here (``imported_rigs``), read back by the batch command at the importers' defaults."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

import imported_rigs as ir  # noqa: E402
from addon_helpers import evaluated_joints, fixture_motion, target_rest_y  # noqa: E402

from blender_addon import batch, retarget  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PROMPT = "a person walks forward"


def _save_blend(path: Path) -> Path:
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _mesh_only_glb(folder: Path) -> Path:
    me = bpy.data.meshes.new("Prop")
    me.from_pydata([(0, 0, 0), (0, 1, 0), (1, 0, 0)], [], [(0, 1, 2)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Prop", me))
    path = folder / "prop.glb"
    bpy.ops.export_scene.gltf(filepath=str(path))
    return path


def _handless_fbx(folder: Path, rest: np.ndarray) -> Path:
    """The Mixamo-like character without its left hand, written by the FBX exporter."""
    sub = folder / "handless"
    sub.mkdir()
    obj = ir.mixamo_fbx(sub, rest)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    obj.data.edit_bones.remove(obj.data.edit_bones["mixamorig:LeftHand"])
    bpy.ops.object.mode_set(mode="OBJECT")
    for o in bpy.data.objects:
        o.select_set(o == obj or o.parent == obj)
    path = folder / "handless.fbx"
    bpy.ops.export_scene.fbx(filepath=str(path), use_selection=True, add_leaf_bones=False, bake_anim=False)
    return path


@pytest.fixture(scope="module")
def characters(tmp_path_factory):
    """Character files as users have them (the armature's name in each), plus files that must be refused."""
    folder = tmp_path_factory.mktemp("characters")
    rest = target_rest_y(np.ones(22))
    files = {}
    ir.mixamo_fbx(folder, rest)  # writes mixamo_like.fbx (Y-up centimetres, as Maya/Mixamo write it)
    files["fbx"] = (folder / "mixamo_like.fbx", "Armature")
    ir.gltf_rig(folder, rest, yaw_deg=50.0)  # writes character.glb (a quaternion on the node, an offset)
    files["glb"] = (folder / "character.glb", "Character")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ir.parented_rig(rest)  # under a rotated, scaled empty: appending must bring the parent along
    files["blend"] = (_save_blend(folder / "character.blend"), "Rig")
    ir.parented_rig(rest)
    files["two"] = (_save_blend(folder / "two_rigs.blend"), "Rig.001")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    files["mesh"] = (_mesh_only_glb(folder), None)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    files["handless"] = (_handless_fbx(folder, rest), "Armature")
    # A binary FBX header and nothing after it (the importer's parser fails at once, allocating nothing big).
    (folder / "garbage.fbx").write_bytes(b"Kaydara FBX Binary  \x00\x1a\x00" + (7400).to_bytes(4, "little")
                                         + bytes(200))  # fmt: skip
    (folder / "garbage.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\xff" * 64)
    (folder / "garbage.blend").write_bytes(b"BLENDER-v500" + b"\x00" * 64)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    np.save(folder / "walk.npy", fixture_motion("01_walk_turn")[:80].astype(np.float32))
    return folder, files


def _pose_of(blend: Path, armature: str, joints: np.ndarray) -> dict:
    """The saved scene's evaluated pose of ``armature`` against ``joints`` (``imported_rigs.measure``)."""
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects[armature]
    _, mapping = retarget.guess_mapping(obj)
    names = [mapping[j] for j in pm.JOINT_NAMES]
    scale = obj.animation_data.action["mdd_root_scale"]
    return ir.measure(obj, names, joints, ir.world_rest_heads(obj, names), scale)


@pytest.mark.parametrize("kind", ["fbx", "glb", "blend"])
def test_batch_keys_a_character_file_upright_on_its_floor(characters, tmp_path, kind):
    """The command as a user runs it: a fresh process imports the file, retargets, saves and exports."""
    folder, files = characters
    path, armature = files[kind]
    cmd = [sys.executable, "-m", "blender_addon.batch", "--joints", str(folder / "walk.npy"), "--target", str(path),
           "--out", str(tmp_path / "scene.blend"), "--export", str(tmp_path / "out.fbx"), "--save-joints",
           str(tmp_path / "joints.npy"), "--name", "walk", "--no-foot-lock"]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["joints.npy", "out.fbx", "scene.blend"]
    joints = np.load(folder / "walk.npy").astype(np.float64)
    np.testing.assert_array_equal(np.load(tmp_path / "joints.npy"), joints[None].astype(np.float32))
    m = _pose_of(tmp_path / "scene.blend", armature, joints)
    assert m["spine_dir_deg"] < 0.05 and m["dir_max_deg"] < 0.05  # upright, every driven segment as the motion's
    assert abs(m["lowest_foot_vs_rest_mm"]) < 0.5  # the feet reach the rig's floor, not below it
    assert m["pos_max_mm"] < 0.5  # same proportions as the motion: the joints themselves
    if kind == "blend":
        assert bpy.data.objects[armature].parent.name == "Root"  # the hierarchy came along
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(tmp_path / "out.fbx"))
    [arm] = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    act = arm.animation_data.action
    assert act is not None and tuple(round(f) for f in act.frame_range) == (1, 80)


def test_batch_generates_onto_a_character_with_foot_lock(characters, tmp_path, tiny_model):
    """--prompt onto the glTF character, two samples: one action each, an export per sample, feet on the floor."""
    folder, files = characters
    path, armature = files["glb"]
    argv = ["--prompt", PROMPT, "--model", str(tiny_model), "--frames", "40", "--samples", "2", "--steps", "2",
            "--seed", "3", "--target", str(path), "--out", str(tmp_path / "s.blend"), "--export",
            str(tmp_path / "c.fbx"), "--save-joints", str(tmp_path / "j.npy")]  # fmt: skip
    assert batch.main(argv) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c_0.fbx", "c_1.fbx", "j.npy", "s.blend"]
    joints = np.load(tmp_path / "j.npy")
    assert joints.shape == (2, 40, 22, 3)
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "s.blend"))
    obj = bpy.data.objects[armature]
    assert sorted(a.name for a in bpy.data.actions) == [f"{PROMPT} [0]", f"{PROMPT} [1]"]
    assert [t.mute for t in obj.animation_data.nla_tracks] == [False, True]
    _, mapping = retarget.guess_mapping(obj)
    names = [mapping[j] for j in pm.JOINT_NAMES]
    m = ir.measure(obj, names, joints[0].astype(np.float64), ir.world_rest_heads(obj, names),
                   obj.animation_data.action["mdd_root_scale"])  # fmt: skip
    # The tiny model's motion is noise-like, but its pelvis->spine direction is kept (upright as generated) and
    # the foot lock and the floor put the lowest foot on the rig's floor; the legs bend to pin contacts.
    assert m["spine_dir_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def test_replace_removes_the_earlier_runs_samples_add_keeps_them(characters, tmp_path):
    """Batch on a .blend from an earlier run: --replace leaves only the new samples, with the plain names."""
    folder, files = characters
    walk = str(folder / "walk.npy")
    first = ["--joints", walk, "--target", str(files["fbx"][0]), "--name", "walk", "--out", str(tmp_path / "a.blend")]
    assert batch.main(first) == 0
    again = ["--joints", walk, "--target", str(tmp_path / "a.blend"), "--name", "walk"]
    assert batch.main([*again, "--out", str(tmp_path / "add.blend")]) == 0
    assert batch.main([*again, "--replace", "--out", str(tmp_path / "replace.blend")]) == 0
    for blend, actions in (("add.blend", ["walk [0]", "walk [0].001"]), ("replace.blend", ["walk [0]"])):
        bpy.ops.wm.open_mainfile(filepath=str(tmp_path / blend))
        assert sorted(a.name for a in bpy.data.actions) == actions, blend
        ad = bpy.data.objects["Armature"].animation_data
        assert sorted(t.name for t in ad.nla_tracks) == actions and ad.action.name == actions[-1]


def test_an_smpl22_rig_from_an_earlier_run_is_keyed_directly(characters, tmp_path):
    """A .blend that batch mode wrote without --target: its SMPL22 rig takes key_motion (exact joints on request)."""
    folder, _ = characters
    walk = str(folder / "walk.npy")
    assert batch.main(["--joints", walk, "--name", "walk", "--out", str(tmp_path / "a.blend")]) == 0
    argv = ["--joints", walk, "--name", "again", "--target", str(tmp_path / "a.blend"), "--exact-joints",
            "--replace", "--out", str(tmp_path / "b.blend")]  # fmt: skip
    assert batch.main(argv) == 0
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "b.blend"))
    assert sorted(a.name for a in bpy.data.actions) == ["again [0]"] and "mdd_root_scale" not in bpy.data.actions[0]
    joints = np.load(walk).astype(np.float64)
    np.testing.assert_allclose(evaluated_joints(bpy.data.objects["SMPL22"], [1, 40, 80]), joints[[0, 39, 79]],
                               atol=1e-4)  # fmt: skip


def _fails(argv, capsys, match: str) -> None:
    assert batch.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and match in err, err


def test_bad_targets_exit_2_with_one_line_and_write_nothing(characters, tmp_path, capsys):
    folder, files = characters
    outs = ["--out", str(tmp_path / "s.blend"), "--export", str(tmp_path / "c.fbx"), "--save-joints",
            str(tmp_path / "j.npy")]  # fmt: skip
    base = ["--joints", str(folder / "walk.npy"), *outs]
    cases = [
        (["--target", str(folder / "none.fbx")], "none.fbx: no such file"),
        (["--target", str(folder / "walk.npy")], "expected a .fbx, .glb, .gltf, .vrm, .blend file"),
        (["--target", str(folder / "garbage.fbx")], "garbage.fbx: Blender's FBX import failed: "),
        (["--target", str(folder / "garbage.glb")], "garbage.glb: Blender's glTF import failed: "),
        (["--target", str(folder / "garbage.blend")], "garbage.blend: Blender's blend import failed: "),
        (["--target", str(files["mesh"][0])], "prop.glb: no armature in the file"),
        (["--target", str(files["two"][0])], "two_rigs.blend: 2 armatures (Rig, Rig.001); pick one with --armature"),
        (["--target", str(files["two"][0]), "--armature", "Hips"], "--armature Hips: no armature of that name in "),
        (["--target", str(files["handless"][0])],
         "armature 'Armature': bone mapping: unmapped required bones: L_wrist"),
        (["--armature", "Rig"], "--armature: only with --target"),
        (["--target", str(files["fbx"][0]), "--template-rig"], "--template-rig: only without --target"),
        (["--target", str(files["fbx"][0]), "--exact-joints"], "--exact-joints: only for SMPL-22 rigs"),
    ]  # fmt: skip
    for extra, match in cases:
        _fails([*base, *extra], capsys, match)
        assert list(tmp_path.iterdir()) == [], extra
    assert batch.main([*base, "--target", str(files["two"][0]), "--armature", "Rig.001"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.fbx", "j.npy", "s.blend"]


def test_an_importer_traceback_stays_off_stderr_in_a_fresh_process(characters, tmp_path):
    """The FBX importer prints its own traceback for a broken file: stderr still holds the one error line."""
    folder, _ = characters
    cmd = [sys.executable, "-m", "blender_addon.batch", "--joints", str(folder / "walk.npy"), "--target",
           str(folder / "garbage.fbx"), "--out", str(tmp_path / "s.blend")]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert out.stderr.startswith(f"error: --target {folder / 'garbage.fbx'}: Blender's FBX import failed: ")
    assert list(tmp_path.iterdir()) == []


def test_a_failing_export_leaves_none_of_the_files(characters, tmp_path, capsys, monkeypatch):
    """All outputs are staged: an error in the last step removes the joints and exports written before it."""
    folder, files = characters

    def broken(path):
        raise RuntimeError("disk full")

    monkeypatch.setattr(batch, "_save_blend", broken)
    argv = ["--joints", str(folder / "walk.npy"), "--target", str(files["glb"][0]), "--save-joints",
            str(tmp_path / "j.npy"), "--export", str(tmp_path / "c.bvh"), "--out", str(tmp_path / "s.blend")]
    _fails(argv, capsys, "disk full")
    assert list(tmp_path.iterdir()) == []
