"""Rigs without a spine bone or the collars (``sparse_rig``: virtual joints) through the add-on's own paths: the
panel's Generate (in process, the tiny model) and batch mode's ``--target`` on a file from Blender's glTF exporter.
A rig without a leg joint is still refused in one line, the scene left as it was."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

import imported_rigs as ir  # noqa: E402
import real_characters as rc  # noqa: E402
from addon_helpers import fixture_motion, scene_snapshot  # noqa: E402

from blender_addon import batch, keying, retarget, sparse_rig  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PROMPT = "a person walks forward"
DROPS = {"spine2": ("spine2",), "collars": ("L_collar", "R_collar")}


def _info(obj_name: str, virtual: str) -> str:
    return (f"{obj_name!r} has no bones for {virtual}: retargeted with those as virtual joints "
            "(no bone: their bend is not keyed)")


def _measure(obj, action, joints: np.ndarray | None = None) -> dict:
    """``real_characters.measure_sparse`` of ``obj``'s shown sample against the joints it was keyed from."""
    _, mapping = retarget.guess_mapping(obj)
    full, virtual = sparse_rig.sparse_mapping(obj, mapping)
    assert ", ".join(virtual) == action["mdd_virtual_joints"]
    joints = keying.source_joints(action).astype(np.float64) if joints is None else joints
    return rc.measure_sparse(obj, full, virtual, joints, action["mdd_root_scale"])


@pytest.fixture
def addon(bpy_scene, tiny_model):
    """The add-on enabled the legacy way, its model folder the tiny pipeline; 2 samples of 40 frames, 2 steps."""
    import addon_utils

    if str(ROOT) not in sys.path:
        sys.path.append(str(ROOT))
    addon_utils.enable("blender_addon", default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    bpy.context.preferences.addons["blender_addon"].preferences.model_dir = str(tiny_model)
    s = bpy_scene.mdd
    s.prompt, s.length_unit, s.length_frames, s.samples, s.steps, s.seed, s.guidance_scale = (
        PROMPT, "FRAMES", 40, 2, 2, 5, 1.5)  # fmt: skip
    s.use_model_defaults = False
    yield bpy_scene
    addon_utils.disable("blender_addon", default_set=True)


@pytest.mark.parametrize("drop", DROPS)
def test_panel_generate_keys_a_rig_without_a_spine_bone_or_collars(addon, capfd, drop):
    """Generate (foot lock on, the panel's default) onto the rig: both samples keyed on its real bones, upright,
    the lowest foot on the rig's floor, and the INFO line names the virtual joints."""
    obj = rc.rig_without(DROPS[drop])
    addon.mdd.target = obj
    assert addon.mdd.foot_lock
    assert retarget.check_target(obj) == "MIXAMO"
    capfd.readouterr()
    assert bpy.ops.mdd.generate() == {"FINISHED"}
    out = capfd.readouterr()
    assert _info(obj.name, ", ".join(DROPS[drop])) in out.out + out.err
    assert sorted(a.name for a in bpy.data.actions) == [f"{PROMPT} [0]", f"{PROMPT} [1]"]
    action = obj.animation_data.action
    assert action.name == f"{PROMPT} [0]"
    m = _measure(obj, action)
    # the tiny model's motion is noise-like: as for a full rig, its pelvis->spine direction is kept and the foot
    # lock and the floor put the lowest foot on the rig's floor
    assert m["spine_dir_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def test_panel_generate_still_refuses_a_rig_without_a_knee(addon):
    obj = rc.rig_without(("L_knee",))
    addon.mdd.target = obj
    with pytest.raises(ValueError, match=r"^bone mapping: unmapped required bones: L_knee$"):
        retarget.check_target(obj)
    before = scene_snapshot(addon)
    with pytest.raises(RuntimeError, match="bone mapping: unmapped required bones: L_knee") as err:
        bpy.ops.mdd.generate()
    assert str(err.value).strip().count("\n") == 0
    assert scene_snapshot(addon) == before and obj.animation_data is None


def _sparse_glb(folder: Path, drop: tuple[str, ...]) -> Path:
    """``rig_without(drop)`` with a skinned triangle, written by Blender's glTF exporter."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = rc.rig_without(drop)
    ir._add_body(obj, "Hips")
    for o in bpy.data.objects:
        o.select_set(o == obj or o.parent == obj)
    path = folder / f"sparse_{'_'.join(drop)}.glb"
    bpy.ops.export_scene.gltf(filepath=str(path), use_selection=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return path


@pytest.fixture(scope="module")
def glb_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sparse_characters")
    files = {key: _sparse_glb(folder, drop) for key, drop in DROPS.items()}
    files["kneeless"] = _sparse_glb(folder, ("L_knee",))
    np.save(folder / "walk.npy", fixture_motion("01_walk_turn")[:80].astype(np.float32))
    return folder, files


@pytest.mark.parametrize("drop", DROPS)
def test_batch_target_keys_a_glb_without_a_spine_bone_or_collars(glb_files, tmp_path, drop):
    """``python -m blender_addon.batch --joints walk.npy --target rig.glb`` (foot lock on): keyed, upright, the
    lowest foot on the rig's floor, the INFO line printed."""
    folder, files = glb_files
    cmd = [sys.executable, "-m", "blender_addon.batch", "--joints", str(folder / "walk.npy"), "--target",
           str(files[drop]), "--out", str(tmp_path / "scene.blend"), "--name", "walk"]  # fmt: skip
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "scene.blend"))
    [obj] = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert _info(obj.name, ", ".join(DROPS[drop])) in out.stdout.splitlines()
    action = obj.animation_data.action
    assert action.name == "walk [0]"
    m = _measure(obj, action, np.load(folder / "walk.npy").astype(np.float64))
    assert m["spine_dir_deg"] < 0.05 and abs(m["lowest_foot_vs_rest_mm"]) < 0.5


def test_batch_target_still_refuses_a_glb_without_a_knee(glb_files, tmp_path, capsys):
    folder, files = glb_files
    argv = ["--joints", str(folder / "walk.npy"), "--target", str(files["kneeless"]), "--out",
            str(tmp_path / "s.blend")]  # fmt: skip
    assert batch.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "unmapped required bones: L_knee\n" in err, err
    assert list(tmp_path.iterdir()) == []
