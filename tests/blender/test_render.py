"""Render-to-frames: the geometry and checks without bpy, Workbench renders with it (marked ``blender``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from addon_helpers import fixture_motion, hide_libegl

from blender_addon import render

# -- without bpy -------------------------------------------------------------------------------------


def test_sample_frames_spreads_over_the_clip():
    assert render.sample_frames(100, 8).tolist() == [0, 14, 28, 42, 57, 71, 85, 99]
    assert render.sample_frames(3, 5).tolist() == [0, 0, 1, 2, 2]  # a short clip repeats frames
    assert render.sample_frames(10, 1).tolist() == [0]
    with pytest.raises(ValueError, match="num_frames"):
        render.sample_frames(0, 8)


def test_body_mesh_matches_its_faces_and_follows_the_joints():
    joints = render.to_blender(fixture_motion("03_jump")[0])
    for group in render.COLOURS:
        verts = render.body_vertices(joints, group)
        faces = render.body_faces(group)
        assert max(max(f) for f in faces) == len(verts) - 1
        assert np.isfinite(verts).all()
    moved = render.body_vertices(joints + np.array([1.0, 2.0, 0.5]), "left")
    np.testing.assert_allclose(moved, render.body_vertices(joints, "left") + [1.0, 2.0, 0.5], atol=1e-12)


def test_camera_looks_at_the_pelvis_from_fixed_distance_and_height():
    s = render.RenderSettings()
    pelvis = np.array([2.0, -1.0, 0.95])
    m = render.camera_matrix(pelvis, np.array([0.0, -1.0, 0.0]), s)
    eye = m[:3, 3]
    assert eye[2] == pytest.approx(s.height)
    assert np.hypot(*(eye[:2] - pelvis[:2])) == pytest.approx(s.distance)
    target = np.array([pelvis[0], pelvis[1], s.target_height])
    look = -m[:3, 2]  # a camera looks along its local -Z
    np.testing.assert_allclose(look, (target - eye) / np.linalg.norm(target - eye), atol=1e-12)
    assert abs(m[2, 0]) < 1e-12  # the image's x axis stays horizontal
    assert eye[1] < pelvis[1] and eye[0] > pelvis[0]  # in front of a body facing -Y, toward its left (+X)


def test_facing_of_the_rest_pose_is_minus_y():
    rest = render.to_blender(fixture_motion("01_walk_turn")[0])
    f = render.facing(rest)
    assert f[1] < -0.9 * np.linalg.norm(f)


def test_missing_libegl_is_one_line_before_any_render(monkeypatch, tmp_path, capsys):
    hide_libegl(monkeypatch)
    with pytest.raises(render.RenderUnavailableError, match="libEGL.so.1 cannot be loaded") as err:
        render.check_egl()
    assert "\n" not in str(err.value)
    ds = _dataset(tmp_path / "ds", {"a": fixture_motion("03_jump")[:6]})
    assert render.main([str(ds), "--out", str(tmp_path / "frames"), "--no-progress"]) == 2
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert len(err_lines) == 1 and "libEGL" in err_lines[0]
    assert not (tmp_path / "frames").exists()


def test_bad_joints_are_named():
    with pytest.raises(ValueError, match=r"\(T, 22, 3\)"):
        render.check_joints(np.zeros((5, 21, 3)))
    with pytest.raises(ValueError, match="NaN"):
        render.check_joints(np.full((2, 22, 3), np.nan))


def _dataset(root, clips: dict[str, np.ndarray]):
    (root / "new_joints").mkdir(parents=True)
    for name, joints in clips.items():
        np.save(root / "new_joints" / f"{name}.npy", joints.astype(np.float32))
    (root / "all.txt").write_text("".join(f"{c}\n" for c in clips))
    return root


# -- with bpy ----------------------------------------------------------------------------------------

SMALL = render.RenderSettings(frames=2, size=48)


def _pixels(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB")).astype(np.int64)


@pytest.mark.blender
def test_render_is_deterministic_and_shows_the_body(tmp_path):
    pytest.importorskip("bpy")
    motion = fixture_motion("03_jump")
    with render.FrameRenderer(SMALL) as renderer:
        first = renderer.render(motion, tmp_path / "a")
        second = renderer.render(motion, tmp_path / "b")
    assert [p.name for p in first] == ["frame_00.png", "frame_01.png"]
    for p, q in zip(first, second, strict=True):
        assert p.is_file()
        np.testing.assert_array_equal(_pixels(p), _pixels(q))
        assert p.read_bytes() == q.read_bytes()  # no date or render time stamped into the file
    meta = json.loads((tmp_path / "a" / "frames.json").read_text())
    assert meta["source_frames"] == [0, len(motion) - 1] and meta["size"] == 48
    img = _pixels(first[0])
    assert img.shape == (48, 48, 3)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    middle = np.zeros(img.shape[:2], bool)
    middle[8:40, 12:36] = True
    blue_left = (b > r + 80) & (b > g + 40)  # the left limbs' colour: neither floor nor sky has it
    orange_right = r > b + 80
    assert (blue_left & middle).sum() >= 3 and (orange_right & middle).sum() >= 3
    assert not (blue_left | orange_right)[~middle].any()  # the camera keeps the body in the middle


@pytest.mark.blender
def test_render_dataset_resumes_and_checks_settings(tmp_path):
    pytest.importorskip("bpy")
    motion = fixture_motion("01_walk_turn")[:20]
    bad = np.full((4, 22, 3), np.nan)
    ds = _dataset(tmp_path / "ds", {"walk": motion, "bad": bad})
    out = tmp_path / "frames"
    messages = []
    first = render.render_dataset(ds, out, SMALL, progress=False, report=messages.append)
    assert first["rendered"] == 1 and list(first["failed"]) == ["bad"] and "bad" in messages[0]
    before = (out / "walk" / "frame_01.png").stat().st_mtime_ns
    again = render.render_dataset(ds, out, SMALL, progress=False, report=messages.append)
    assert again["skipped"] == 1 and again["rendered"] == 0
    assert (out / "walk" / "frame_01.png").stat().st_mtime_ns == before
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary folders left
    with pytest.raises(ValueError, match="other settings"):
        render.render_dataset(ds, out, render.RenderSettings(frames=2, size=32), progress=False)
