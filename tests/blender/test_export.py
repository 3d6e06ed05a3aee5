"""BVH, FBX and USD export through Blender's exporters, checked by re-importing."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import evaluated_joints, fixture_motion  # noqa: E402

from blender_addon import export, keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402


@pytest.fixture
def keyed(bpy_scene):
    joints = fixture_motion("03_jump")
    samples = np.stack([joints, pm.in_place(joints)])
    obj = rig.build_rig(bpy_scene, pm.fit_rest_joints(samples))
    return obj, keying.key_motion(obj, samples, name="jump"), samples


def _imported(before: set[str]) -> bpy.types.Object:
    new = [o for o in bpy.data.objects if o.name not in before and o.type == "ARMATURE"]
    assert len(new) == 1
    return new[0]


def test_bvh_round_trip_through_blenders_importer_at_its_defaults(keyed, tmp_path):
    """Y up, centimetres, as the CLI writes it: upright at the importer's defaults (1 unit per cm), no frame shift."""
    obj, _, samples = keyed
    path = export.export_motion(obj, tmp_path / "jump.bvh")
    assert path.stat().st_size > 0 and list(tmp_path.iterdir()) == [path]
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT pelvis") and "Frame Time: 0.05000000" in text
    before = set(bpy.data.objects.keys())
    assert bpy.ops.import_anim.bvh(filepath=str(path)) == {"FINISHED"}
    frames = [1, 20, 60, len(samples[0])]
    got = evaluated_joints(_imported(before), frames) / 100.0  # centimetres read as Blender units
    assert np.linalg.norm(got - samples[0][[f - 1 for f in frames]], axis=-1).max() < 1e-4


def test_fbx_round_trip_of_a_chosen_sample(keyed, tmp_path):
    obj, km, samples = keyed
    path = export.export_motion(obj, tmp_path / "jump.fbx", sample=km.actions[1])
    assert obj.animation_data.action == km.actions[0]  # the shown sample is restored
    before = set(bpy.data.objects.keys())
    assert bpy.ops.import_scene.fbx(filepath=str(path)) == {"FINISHED"}  # defaults: anim_offset 1, no frame shift
    imp = _imported(before)
    assert len(imp.data.bones) == 22
    frames = [1, 30, 60, len(samples[1])]
    got = evaluated_joints(imp, frames)
    assert np.linalg.norm(got - samples[1][[f - 1 for f in frames]], axis=-1).max() < 1e-4


@pytest.mark.parametrize(("suffix", "y_up"), [(".usda", False), (".usdc", True)])
def test_usd_skeleton_animation_matches_joints(keyed, tmp_path, suffix, y_up):
    usd = pytest.importorskip("pxr.Usd")
    from pxr import UsdGeom, UsdSkel

    obj, _, samples = keyed
    path = export.export_motion(obj, tmp_path / f"jump{suffix}", y_up=y_up)
    stage = usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 20 and UsdGeom.GetStageUpAxis(stage) == ("Y" if y_up else "Z")
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    names = [j.split("/")[-1] for j in skel.GetJointsAttr().Get()]
    order = [names.index(n) for n in pm.JOINT_NAMES]
    xc = UsdGeom.XformCache()
    for frame in (1, 25, 60):
        xc.SetTime(usd.TimeCode(frame))
        l2w = np.array(xc.GetLocalToWorldTransform(skel.GetPrim()))
        m = np.array([np.array(x) for x in query.ComputeJointSkelTransforms(usd.TimeCode(frame))])
        world = (np.c_[m[:, 3, :3], np.ones(len(m))] @ l2w)[order, :3]
        want = samples[0][frame - 1] if y_up else pm.to_blender(samples[0][frame - 1])
        assert np.abs(world - want).max() < 1e-4


def test_export_errors_leave_no_file(keyed, tmp_path):
    obj, _, _ = keyed
    with pytest.raises(ValueError, match="unknown export format"):
        export.export_motion(obj, tmp_path / "x.obj")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        export.export_motion(obj, tmp_path / "missing" / "x.bvh")
    assert list(tmp_path.iterdir()) == []
