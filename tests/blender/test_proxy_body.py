"""The SMPL-22 rig's proxy body (``rig.build_rig(..., proxy_mesh=True)``): a mannequin of closed smooth pieces with
human proportions sized from the rig's rest, skinned to the bones, removed with the rig.

Measured on the mesh Blender evaluates (``body_measures``), not on the add-on's own tables.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import fixture_motion  # noqa: E402
from body_measures import evaluated_vertices, measures, shell_labels  # noqa: E402

from blender_addon import generate, keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402

SPINE = ("pelvis", "spine1", "spine2", "spine3")


def _rests():
    template = rig.template_rest_joints()
    return {"template": template, "short (x0.6)": 0.6 * template, "tall (x1.15)": 1.15 * template,
            "fitted to real joints": pm.fit_rest_joints(fixture_motion("upstream_012314"))}  # fmt: skip


def _body(scene, rest=None):
    obj = rig.build_rig(scene, rest, proxy_mesh=True)
    (body,) = rig.proxy_meshes(obj)
    return obj, body


def _weights(body) -> np.ndarray:
    """(n vertices, 22) weights, columns in SMPL joint order (the groups' names looked up)."""
    col = {g.index: pm.JOINT_NAMES.index(g.name) for g in body.vertex_groups}
    w = np.zeros((len(body.data.vertices), pm.NUM_JOINTS))
    for v in body.data.vertices:
        for g in v.groups:
            w[v.index, col[g.group]] = g.weight
    return w


def test_the_body_is_closed_smooth_shells_facing_out(bpy_scene):
    obj, body = _body(bpy_scene)
    me = body.data
    labels = shell_labels(body)
    assert 15 <= labels.max() + 1 <= 40  # a mannequin's pieces, not a cylinder per bone nor one blob
    directed = Counter()
    for p in me.polygons:
        vs = list(p.vertices)
        directed.update(zip(vs, vs[1:] + vs[:1], strict=True))
    # closed and consistently wound: every edge is used once in each direction
    assert all(directed[(b, a)] == 1 for (a, b), n in directed.items() if n == 1)
    assert set(directed.values()) == {1} and len(directed) == 2 * len(me.edges)
    assert all(p.use_smooth for p in me.polygons)
    co = evaluated_vertices(body)
    for k in range(labels.max() + 1):  # each shell encloses a positive volume: its normals point outward
        tris = [(p.vertices[0], p.vertices[i], p.vertices[i + 1]) for p in me.polygons
                if labels[p.vertices[0]] == k for i in range(1, len(p.vertices) - 1)]  # fmt: skip
        a, b, c = (co[np.array(tris)[:, i]] - co[labels == k].mean(axis=0) for i in range(3))
        assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6 > 1e-6


@pytest.mark.parametrize("which", list(_rests()))
def test_proportions_are_human_for_the_rigs_size(bpy_scene, which):
    rest = _rests()[which]
    obj, body = _body(bpy_scene, rest)
    m = measures(obj, body)
    assert (_weights(body) > 0).any(axis=0).all()  # every bone carries some of the body
    assert m["hip_width"] > m["waist_width"] > 1.8 * m["thigh_width"]  # a torso, not a thin stick
    assert m["thigh_width"] > 1.2 * m["shin_width"]
    assert m["upper_arm_width"] > 1.2 * m["forearm_width"]
    assert m["thigh_width"] > m["upper_arm_width"]
    assert 0.10 < m["head_height"] / m["stature"] < 0.15  # measured 12.9 % (template)
    assert m["head_bottom_over_neck_joint"] > 0.02 * m["stature"]  # the head sits on the neck, above its joint
    chain = rig.figure_scale(pm.to_blender(rest)) * 1.475  # the ankle-to-head chain
    assert 1.12 < m["stature"] / chain < 1.25  # feet below the ankles, a crown above the head joint


def test_the_body_scales_with_the_skeleton(bpy_scene):
    template = rig.template_rest_joints()
    _, body = _body(bpy_scene)
    _, short = _body(bpy_scene, 0.6 * template)
    np.testing.assert_allclose(evaluated_vertices(short), 0.6 * evaluated_vertices(body), atol=1e-6)
    long_arms = template.copy()
    for j in (pm.L_ELBOW, pm.L_WRIST):  # a longer left upper arm: the forearm and hand move out, keep their size
        long_arms[j] += [0.1, 0, 0]
    _, body2 = _body(bpy_scene, long_arms)
    w = _weights(body2)
    hand = w[:, pm.L_WRIST] > 0
    np.testing.assert_allclose(evaluated_vertices(body2)[hand], evaluated_vertices(body)[hand] + [0.1, 0, 0],
                               atol=1e-6)  # fmt: skip


def test_every_vertex_is_weighted_to_the_bones_of_its_piece(bpy_scene):
    obj, body = _body(bpy_scene)
    w = _weights(body)
    labels = shell_labels(body)
    co = evaluated_vertices(body)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    assert (w > 0).any(axis=0).all()  # every bone carries some of the body
    heads = np.array([obj.data.bones[n].head_local for n in pm.JOINT_NAMES])
    tails = np.array([obj.data.bones[n].tail_local for n in pm.JOINT_NAMES])

    def seg_dist(p):
        d = tails - heads
        t = np.clip(np.einsum("ij,ij->i", p - heads, d) / np.einsum("ij,ij->i", d, d), 0, 1)
        return np.linalg.norm(p - heads - t[:, None] * d, axis=1)

    torso = 0
    for k in range(labels.max() + 1):
        wk = w[labels == k]
        used = {pm.JOINT_NAMES[j] for j in np.flatnonzero((wk > 0).any(axis=0))}
        if len(used) == 1:  # a rigid piece: wholly its bone's, the bone nearest its middle
            (bone,) = used
            assert np.all(wk[:, pm.JOINT_NAMES.index(bone)] == 1.0)
            assert pm.JOINT_NAMES[int(np.argmin(seg_dist(co[labels == k].mean(axis=0))))] == bone
        else:  # the torso: the spine's bones, blended across each spine joint, two at most per vertex
            torso += 1
            assert used == set(SPINE)
            assert ((wk > 0).sum(axis=1) <= 2).all()
            z = co[labels == k, 2]
            ids = [pm.JOINT_NAMES.index(n) for n in SPINE]
            zs = heads[ids, 2]
            for i, j in enumerate(ids):  # well inside a bone's stretch: that bone's alone
                top = zs[i + 1] if i + 1 < len(zs) else np.inf
                inside = (z > zs[i] + 0.045 if i else z < zs[1] - 0.045) & (z < top - 0.045)
                assert inside.any() or i == 2
                np.testing.assert_allclose(wk[inside, j], 1.0)
    assert torso == 1


def test_posing_the_left_elbow_moves_the_left_forearm_and_hand_only(bpy_scene):
    obj, body = _body(bpy_scene)
    w = _weights(body)
    rest = evaluated_vertices(body)
    obj.pose.bones["L_elbow"].rotation_quaternion = (np.cos(0.5), np.sin(0.5), 0.0, 0.0)  # 1 rad about X
    bpy.context.view_layer.update()
    posed = evaluated_vertices(body)
    moved = np.linalg.norm(posed - rest, axis=1)
    hand, forearm = w[:, pm.L_WRIST] > 0, w[:, pm.L_ELBOW] > 0
    assert moved[hand].min() > 0.1 and moved[forearm].mean() > 0.05
    others = ~(hand | forearm)
    assert moved[others].max() < 1e-6
    right_arm = w[:, [pm.R_COLLAR, pm.R_SHOULDER, pm.R_ELBOW, pm.R_WRIST]].sum(axis=1) > 0
    assert right_arm.sum() > 100 and moved[right_arm].max() < 1e-6


def test_the_body_follows_keyed_motion_with_its_bones(bpy_scene):
    joints = fixture_motion("01_walk_turn")
    obj, body = _body(bpy_scene, pm.fit_rest_joints(joints))
    keying.key_motion(obj, joints, name="walk", scene=bpy_scene)
    w = _weights(body)
    rest = np.array([v.co for v in body.data.vertices])
    for f in (1, 60, 120):
        bpy_scene.frame_set(f)
        co = evaluated_vertices(body)
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ev.matrix_world)
        # linear blend skinning by hand: each bone's deform (pose matrix times its inverse rest), weighted
        want = np.zeros_like(co)
        for j, n in enumerate(pm.JOINT_NAMES):
            m = mw @ np.array(ev.pose.bones[n].matrix) @ np.linalg.inv(np.array(obj.data.bones[n].matrix_local))
            want += w[:, j:j + 1] * (rest @ m[:3, :3].T + m[:3, 3])
        np.testing.assert_allclose(co, want, atol=1e-4)
        hand = w[:, pm.L_WRIST] > 0  # and the hand is where the motion's left wrist is
        wrist = pm.to_blender(joints[f - 1, pm.L_WRIST])
        assert np.linalg.norm(co[hand] - wrist, axis=1).min() < 0.05


def _counts() -> dict[str, int]:
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "armatures", "actions")}


def test_remove_rig_and_a_failed_generate_leave_no_body_behind(bpy_scene):
    before = _counts()
    rig.remove_rig(rig.build_rig(bpy_scene, proxy_mesh=True))
    assert _counts() == before

    def keyer(target, *a, **k):
        assert len(rig.proxy_meshes(target)) == 1  # the new rig had its body when keying failed
        raise RuntimeError("keying failed")

    joints = fixture_motion("01_walk_turn")[:80]
    req = generate.GenerationRequest((("a person walks", 80),))
    with pytest.raises(RuntimeError, match="keying failed"):
        generate.generate_into_scene(bpy_scene, req, lambda *_: joints[None], keyer=keyer, proxy_mesh=True)
    assert _counts() == before
    keyed = generate.generate_into_scene(bpy_scene, req, lambda *_: joints[None], proxy_mesh=True)
    assert len(rig.proxy_meshes(keyed.obj)) == 1


def test_batch_exports_carry_the_skinned_body(bpy_scene, tmp_path):
    """``--proxy-mesh``: the FBX, read back by Blender's importer at its defaults, holds the body skinned to the
    armature and posed as it was; the USD holds a mesh bound to the skeleton."""
    from blender_addon import batch

    joints = fixture_motion("01_walk_turn")[:60]
    np.save(tmp_path / "walk.npy", joints.astype(np.float32))
    argv = ["--joints", str(tmp_path / "walk.npy"), "--proxy-mesh", "--export", str(tmp_path / "walk.fbx"),
            "--export", str(tmp_path / "walk.usda")]  # fmt: skip
    assert batch.main(argv) == 0
    (body,) = rig.proxy_meshes(bpy.data.objects["SMPL22"])
    frames = (1, 40)
    want = {}
    for f in frames:
        bpy.context.scene.frame_set(f)
        want[f] = evaluated_vertices(body)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(tmp_path / "walk.fbx")) == {"FINISHED"}
    (mesh,) = [o for o in bpy.data.objects if o.type == "MESH"]
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    mods = [m for m in mesh.modifiers if m.type == "ARMATURE"]
    assert len(mods) == 1 and mods[0].object == arm
    assert {g.name for g in mesh.vertex_groups} == set(pm.JOINT_NAMES)
    assert len(mesh.data.vertices) == len(want[1])
    for f in frames:  # the imported body is where the exported one was, frame by frame
        bpy.context.scene.frame_set(f)
        got = evaluated_vertices(mesh)
        d = np.linalg.norm(got[:, None] - want[f][None], axis=2).min(axis=1)
        assert d.max() < 1e-3
    assert np.abs(want[40] - want[1]).max() > 0.1  # the body moved between the two frames
    usd = pytest.importorskip("pxr.Usd")
    from pxr import UsdGeom, UsdSkel

    stage = usd.Stage.Open(str(tmp_path / "walk.usda"))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == 1 and len(UsdGeom.Mesh(meshes[0]).GetPointsAttr().Get()) == len(want[1])
    binding = UsdSkel.BindingAPI(meshes[0])
    assert binding.GetSkeletonRel().GetTargets() or binding.GetInheritedSkeleton()
    assert len(binding.GetJointIndicesAttr().Get()) > 0
