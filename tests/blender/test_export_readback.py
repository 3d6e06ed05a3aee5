"""Exports read back by Blender's own importers at their defaults: BVH (add-on and CLI alike), FBX."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

import imported_rigs as ir  # noqa: E402
from addon_helpers import evaluated_joints, fixture_motion, target_rest_y  # noqa: E402
from test_rotation_only import _stretchy  # noqa: E402

from blender_addon import export, keying, retarget, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402
from mdd_core.export.bvh import write_bvh  # noqa: E402


def _import(op, path):
    before = set(bpy.data.objects.keys())
    assert op(filepath=str(path)) == {"FINISHED"}
    arms = [o for o in bpy.data.objects if o.name not in before and o.type == "ARMATURE"]
    assert len(arms) == 1
    return arms[0]


def test_cli_bvh_reads_upright_at_blenders_defaults(bpy_scene, tmp_path):
    """The CLI's writer and the add-on's export are one convention: Blender's importer reads both alike."""
    joints = fixture_motion("upstream_012314")
    write_bvh(tmp_path / "cli.bvh", joints)
    bpy_scene.render.fps = 20
    imp = _import(bpy.ops.import_anim.bvh, tmp_path / "cli.bvh")
    frames = [1, 50, len(joints)]
    got = evaluated_joints(imp, frames) / 100.0
    assert np.linalg.norm(got - joints[[f - 1 for f in frames]], axis=-1).max() < 1e-4


def test_rotation_only_fbx_matches_at_the_importers_defaults(bpy_scene, tmp_path):
    """A generated-like clip (bone lengths vary): keyed rotation-only, the FBX reads back within a few mm, on time."""
    joints = _stretchy(fixture_motion("01_walk_turn"))
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(joints))
    keying.key_motion(obj, joints, name="walk", exact_joints=False)
    frames = list(range(1, len(joints) + 1, 9)) + [len(joints)]
    want = evaluated_joints(obj, frames)
    path = export.export_motion(obj, tmp_path / "walk.fbx")
    imp = _import(bpy.ops.import_scene.fbx, path)
    err = np.linalg.norm(evaluated_joints(imp, frames) - want, axis=-1)
    assert err.max() < 1e-4  # measured 0.00 mm; the exact-joint FBX was 40-136 mm off, a frame late
    shifted = np.linalg.norm(evaluated_joints(imp, [f + 1 for f in frames[:-1]]) - want[:-1], axis=-1)
    assert shifted.max() > 100 * max(err.max(), 1e-6)  # a one-frame shift would show


def test_user_rig_exports_its_own_motion_as_bvh(bpy_scene, tmp_path):
    """A Mixamo-convention FBX character: its retargeted motion as the CLI's BVH, read back at defaults."""
    obj = ir.mixamo_fbx(tmp_path, target_rest_y(np.linspace(0.9, 1.2, 22)))
    retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="walk", foot_lock=False)
    bones = export.smpl_bones(obj)
    frames = [1, 40, 80]
    want = pm.from_blender(ir.evaluated_heads(obj, bones, frames))
    path = export.export_motion(obj, tmp_path / "walk.bvh")
    imp = _import(bpy.ops.import_anim.bvh, path)
    assert np.linalg.norm(evaluated_joints(imp, frames) / 100.0 - want, axis=-1).max() < 1e-4


def test_user_rig_fbx_carries_its_own_skinned_mesh(bpy_scene, tmp_path):
    """A user's character exported as FBX holds its own skin, bound to the armature and posed as it was in the
    scene, read back by Blender's importer at its defaults; a mesh the rig does not deform stays out."""
    from body_measures import evaluated_vertices

    obj = ir.mixamo_fbx(tmp_path, target_rest_y(np.linspace(0.9, 1.2, 22)))
    (skin,) = [o for o in bpy.data.objects if o.type == "MESH"]
    bpy.ops.mesh.primitive_cube_add(size=0.1)  # a prop beside the character, not deformed by it
    retarget.retarget_motion(obj, fixture_motion("01_walk_turn"), name="walk", foot_lock=False)
    frames = (1, 60)
    want = {}
    for f in frames:
        bpy.context.scene.frame_set(f)  # (mixamo_fbx reloaded the file: the fixture's scene is gone)
        want[f] = evaluated_vertices(skin)
    path = export.export_motion(obj, tmp_path / "walk.fbx")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    imp = _import(bpy.ops.import_scene.fbx, path)
    (mesh,) = [o for o in bpy.data.objects if o.type == "MESH"]
    assert [m.object for m in mesh.modifiers if m.type == "ARMATURE"] == [imp]
    for f in frames:
        bpy.context.scene.frame_set(f)
        d = np.linalg.norm(evaluated_vertices(mesh)[:, None] - want[f][None], axis=2).min(axis=1)
        assert d.max() < 1e-3
    assert np.abs(want[60] - want[1]).max() > 0.1  # the skin moved between the two frames
