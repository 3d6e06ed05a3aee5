"""The SMPL-22 rig's proxy skinned mesh, and the panel's preview render (``mdd.render_preview``)."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from body_measures import evaluated_vertices  # noqa: E402

from blender_addon import posemath as pm  # noqa: E402
from blender_addon import rig  # noqa: E402
from blender_addon.operators import PREVIEW_IMAGE as PREVIEW  # noqa: E402


def _counts() -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "armatures", "actions", "images", "scenes")}


def test_proxy_mesh_is_skinned_to_every_bone_and_follows_the_pose(bpy_scene):
    obj = rig.build_rig(bpy_scene, proxy_mesh=True)
    (body,) = rig.proxy_meshes(obj)
    assert body.parent == obj and body.name in bpy_scene.collection.objects
    assert [g.name for g in body.vertex_groups] == list(pm.JOINT_NAMES)
    mods = [m for m in body.modifiers if m.type == "ARMATURE"]
    assert len(mods) == 1 and mods[0].object == obj
    rest = evaluated_vertices(body)  # world = armature space: the new rig sits at the origin
    # the body wraps the skeleton: every joint has vertices within 12 cm of it (the spine's, inside the torso)
    heads = np.array([obj.data.bones[n].head_local for n in pm.JOINT_NAMES])
    assert np.linalg.norm(rest[:, None] - heads[None], axis=2).min(axis=0).max() < 0.12
    weights = np.zeros((len(rest), pm.NUM_JOINTS))
    for v in body.data.vertices:
        for g in v.groups:
            weights[v.index, g.group] = g.weight  # the groups are in joint order (asserted above)
    shin = weights[:, pm.L_KNEE] > 0
    obj.pose.bones["L_knee"].rotation_quaternion = (np.cos(0.5), np.sin(0.5), 0.0, 0.0)  # 1 rad about X
    bpy.context.view_layer.update()
    posed = evaluated_vertices(body)
    assert np.linalg.norm(posed[shin] - rest[shin], axis=1).max() > 0.1  # the shin swings with its bone
    # the bone and its children move; nothing else does
    untouched = weights[:, [pm.L_KNEE, pm.L_ANKLE, pm.L_FOOT]].sum(axis=1) == 0
    np.testing.assert_allclose(posed[untouched], rest[untouched], atol=1e-6)


def test_rig_with_mesh_is_removed_whole(bpy_scene):
    before = _counts()
    rig.remove_rig(rig.build_rig(bpy_scene, proxy_mesh=True))
    assert _counts() == before


def test_failure_while_skinning_leaves_nothing(bpy_scene, monkeypatch):
    before = _counts()

    def broken(*_a, **_k):
        raise RuntimeError("skinning failed")

    monkeypatch.setattr(rig, "_weight_proxy", broken)
    with pytest.raises(RuntimeError, match="skinning failed"):
        rig.build_rig(bpy_scene, proxy_mesh=True)
    assert _counts() == before


def test_no_proxy_mesh_by_default(bpy_scene):
    obj = rig.build_rig(bpy_scene)
    assert rig.proxy_meshes(obj) == [] and len(bpy.data.meshes) == 0


# -- the preview -------------------------------------------------------------------------------------


@pytest.fixture
def addon(bpy_scene):
    import blender_addon

    blender_addon.register()
    yield bpy_scene
    blender_addon.unregister()


def _keyed_rig(scene):
    from addon_helpers import fixture_motion

    from blender_addon import keying

    joints = fixture_motion("03_jump")
    obj = rig.build_rig(scene, pm.fit_rest_joints(joints))
    keying.key_motion(obj, joints, name="jump", scene=scene)
    scene.mdd.target = obj
    return obj, joints


def test_preview_without_a_rig_is_an_error_and_changes_nothing(addon):
    before = _counts()
    with pytest.raises(RuntimeError, match="SMPL-22 rig"):
        bpy.ops.mdd.render_preview()
    assert _counts() == before and PREVIEW not in bpy.data.images


def test_preview_without_libegl_is_one_line_and_changes_nothing(addon, monkeypatch):
    from addon_helpers import hide_libegl

    obj, _ = _keyed_rig(addon)
    frame = addon.frame_current
    hide_libegl(monkeypatch)
    before = _counts()
    with pytest.raises(RuntimeError, match="libEGL") as err:
        bpy.ops.mdd.render_preview()
    assert "\n" not in str(err.value).strip()
    assert _counts() == before and PREVIEW not in bpy.data.images and addon.frame_current == frame


def test_preview_renders_four_frames_of_the_shown_sample(addon):
    from blender_addon import render

    try:
        render.check_egl()
    except render.RenderUnavailableError as err:
        pytest.skip(str(err))
    obj, joints = _keyed_rig(addon)
    addon.frame_set(7)
    before = _counts()
    assert bpy.ops.mdd.render_preview() == {"FINISHED"}
    img = bpy.data.images[PREVIEW]
    assert tuple(img.size) == (256, 256)
    assert _counts() == {**before, "images": before["images"] + 1}  # the render scene and PNGs are gone
    assert addon.frame_current == 7
    px = np.zeros(256 * 256 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(256, 256, 4)[..., :3]
    for r in range(2):
        for c in range(2):
            tile = px[r * 128:(r + 1) * 128, c * 128:(c + 1) * 128]
            b, rr = tile[..., 2], tile[..., 0]
            assert ((b > rr + 0.3) & (b > tile[..., 1] + 0.15)).sum() >= 10  # the body's blue left side in each
    preview = np.zeros(256 * 256 * 4, np.float32)  # the panel draws the preview: it holds the same grid
    assert tuple(img.preview.image_size) == (256, 256)
    img.preview.image_pixels_float.foreach_get(preview)
    np.testing.assert_allclose(preview.reshape(256, 256, 4)[..., :3], px, atol=1e-6)
    # the rig's evaluated joints are what was drawn: they match the keyed motion at the picked frames
    from blender_addon.operators import rig_joints

    picks = 1 + render.sample_frames(len(joints), 4)
    np.testing.assert_allclose(rig_joints(obj, addon, picks), joints[picks - 1], atol=1e-3)
    again = bpy.ops.mdd.render_preview()  # a second render reuses the image
    assert again == {"FINISHED"} and len(bpy.data.images) == before["images"] + 1


def test_create_rig_operator_adds_the_mesh_when_asked(addon):
    assert bpy.ops.mdd.create_rig() == {"FINISHED"}
    assert rig.proxy_meshes(addon.mdd.target) == []
    addon.mdd.proxy_mesh = True
    assert bpy.ops.mdd.create_rig() == {"FINISHED"}
    assert len(rig.proxy_meshes(addon.mdd.target)) == 1


def test_import_joints_gives_its_new_rig_the_body_when_asked(addon, tmp_path, monkeypatch):
    from blender_addon import operators

    np.save(tmp_path / "walk.npy", _fixture("01_walk_turn")[:40])
    addon.mdd.proxy_mesh = True
    assert bpy.ops.mdd.import_joints(filepath=str(tmp_path / "walk.npy")) == {"FINISHED"}
    (body,) = rig.proxy_meshes(addon.mdd.target)
    assert len(body.data.vertices) > 1000
    addon.mdd.target = None
    before = _counts()
    made = []

    def failing_keyer(obj, *_a, **_k):
        made.append(len(rig.proxy_meshes(obj)))
        raise ValueError("keying failed")

    monkeypatch.setattr(operators, "_keyer", lambda _context: failing_keyer)
    with pytest.raises(RuntimeError, match="keying failed"):
        bpy.ops.mdd.import_joints(filepath=str(tmp_path / "walk.npy"))
    assert made == [1] and _counts() == before  # the failed import's new rig and its body are gone


def _fixture(case):
    from addon_helpers import fixture_motion

    return fixture_motion(case)
