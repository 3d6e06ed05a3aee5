"""Editing motion with text (issue 20): the plans and the geometry without a model, then edits, in-betweens and
extensions of a real CMU take with the embedded default model, and ``mdd edit / inbetween / extend``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mdd_core import cli
from mdd_core.editing import (
    BLEND_FRAMES,
    CONTEXT_TOKENS,
    MIN_GENERATED_FRAMES,
    edit_motion,
    extend_motion,
    fade,
    fit_placement,
    inbetween_motion,
    parse_range,
    plan_edit,
    plan_extend,
    plan_inbetween,
    read_motion,
    splice,
    yaw_matrix,
)
from mdd_core.errors import MotionFormatError
from mdd_core.request import ModelLimits
from mdd_core.resources import DEFAULT_MODEL_DIR

MOCAP = Path(__file__).resolve().parent / "data" / "mocap"
TAKE = MOCAP / "cmu" / "bvh_max" / "131_01.bvh.xz"  # 166 frames (8.3 s) at 20 fps
OTHER = MOCAP / "cmu" / "93_06.amc"  # 134 frames
SHORT = MOCAP / "cmu" / "bvh_daz" / "02_03.bvh"  # 29 frames: shorter than the model's 2 s
LIMITS = ModelLimits()
STEPS = 10  # enough for the tests; the README's figures use the model's 100

needs_model = pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "model_index.json").is_file(),
                                 reason=f"no default model in {DEFAULT_MODEL_DIR}")


def pair_distances(joints: np.ndarray) -> np.ndarray:
    """(T, J, J) distances between every two joints of each frame: a rigid motion leaves them as they are."""
    return np.linalg.norm(joints[:, :, None] - joints[:, None, :], axis=-1)


# ---------------------------------------------------------------------------
# Without a model


def test_ranges_parse_in_seconds_and_frames():
    assert parse_range("2:5.5", 20.0) == (40, 110)
    assert parse_range("40f:100f", 20.0) == (40, 100)
    assert parse_range("1.5:", 20.0) == (30, -1)
    for text, message in [("5", "expected START:END"), ("3:2", "END must come after START"),
                          ("-1:2", "negative"), ("a:2", "not a number"), ("1:nan", "finite")]:
        with pytest.raises(ValueError, match=message):
            parse_range(text, 20.0)


def test_an_edit_plan_fixes_the_tokens_outside_the_range():
    plan = plan_edit(166, 40, 100, LIMITS)
    assert (plan.start, plan.frames, plan.begin, plan.end) == (0, 164, 40, 100)
    mask = plan.fixed_mask
    assert mask.shape == (41,) and not mask[10:25].any() and mask[:10].all() and mask[25:].all()
    # a long clip: one window around the range, with the range starting on a token boundary
    long = plan_edit(1000, 500, 560, LIMITS)
    assert long.frames == 196 and long.start <= 500 - 4 * CONTEXT_TOKENS and long.start + 196 >= 560 + 16
    assert (500 - long.start) % 4 == 0 and (~long.fixed_mask).sum() == 15
    assert plan_edit(1000, 0, 100, LIMITS).start == 0 and plan_edit(1000, 900, -1, LIMITS).start == 1000 - 196


@pytest.mark.parametrize(("frames", "begin", "end", "message"), [
    (166, 40, 200, "outside the clip"),
    (166, 170, -1, "outside the clip"),
    (166, 40, 40 + MIN_GENERATED_FRAMES - 1, "too short"),
    (166, 0, -1, "covers the whole clip"),
    (1000, 100, 300, "does not fit in one window"),
    (29, 4, 20, "shorter than the model's minimum"),
])  # fmt: skip
def test_an_edit_plan_refuses_what_cannot_be_done(frames, begin, end, message):
    with pytest.raises(ValueError, match=message):
        plan_edit(frames, begin, end, LIMITS)


def test_inbetween_and_extend_plans():
    plan = plan_inbetween(166, 134, 40, LIMITS)
    assert (plan.before, plan.after, plan.frames) == (16, 16, 72)
    assert plan.fixed_mask.tolist() == [True] * 4 + [False] * 10 + [True] * 4
    short = plan_inbetween(166, 134, 8, LIMITS)  # a short transition: more context fills the model's 2 s
    assert short.frames >= LIMITS.min_frames and short.new_frames == 8
    assert plan_extend(166, 60, LIMITS).fixed_mask.tolist() == [True] * 4 + [False] * 15
    with pytest.raises(ValueError, match=r"seconds 9.2: longer than one window .* at most 9 s"):
        plan_extend(166, 180 + 4, LIMITS)
    with pytest.raises(ValueError, match="B: 29 frames"):
        plan_inbetween(166, 29, 40, LIMITS)


def test_the_placement_recovers_a_rotation_about_y_and_a_translation():
    rng = np.random.default_rng(0)
    moving = rng.normal(size=(8, 22, 3))
    target = moving @ yaw_matrix(0.7).T + np.array([1.0, 0.2, -3.0])
    place = fit_placement(moving, target, pin=7)
    assert math.isclose(place.yaw, 0.7, abs_tol=1e-9)
    np.testing.assert_allclose(place.apply(moving), target, atol=1e-9)
    flat = fit_placement(moving, target, pin=0, vertical=False)
    assert flat.translation[1] == 0.0 and math.isclose(flat.yaw, 0.7, abs_tol=1e-9)


def test_the_splice_meets_the_kept_frames_and_fades_out():
    weights = fade(10, 4)
    assert weights[0] > 0.85 and np.all(weights[4:] == 0) and np.all(np.diff(weights) <= 0)
    generated = np.zeros((10, 22, 3))
    before = (np.ones((1, 22, 3)), np.zeros((1, 22, 3)))  # the kept frame is 1 m away
    out = splice(generated, before, None, 4)
    assert out[0, 0, 0] > 0.85 and np.all(out[4:] == 0)
    assert np.array_equal(splice(generated, before, None, 0), generated)
    # kept frames moving at 0.1 m per frame into a still generated part: the part leaves at that speed ...
    kept = np.stack([np.full((22, 3), -0.1), np.zeros((22, 3))])
    out = splice(generated, (kept, np.zeros((2, 22, 3))), None, 8)
    assert abs(out[0, 0, 0] - 0.1) < 0.005 and np.all(out[8:] == 0)
    # ... and arrives at a kept part after it at its speed (0 then 0.1)
    out = splice(generated, None, (-kept[::-1], np.zeros((2, 22, 3))), 8)
    assert abs(out[-1, 0, 0] + 0.1) < 0.005 and np.all(out[:2] == 0)
    assert np.array_equal(splice(generated, (kept, np.zeros((2, 22, 3))), None, 8, velocity=False),
                          splice(generated, (kept[1:], np.zeros((1, 22, 3))), None, 8))


def test_inputs_are_read_or_refused_naming_the_file(tmp_path):
    joints = read_motion(TAKE)
    assert joints.shape == (166, 22, 3) and joints.dtype == np.float32
    np.save(tmp_path / "clip.npy", joints[:50].astype(np.float64))
    assert read_motion(tmp_path / "clip.npy").dtype == np.float32
    np.save(tmp_path / "flat.npy", np.zeros((50, 3)))
    with pytest.raises(MotionFormatError, match=r"flat.npy: expected joints of shape \(T, 22, 3\)"):
        read_motion(tmp_path / "flat.npy")
    (tmp_path / "junk.bvh").write_text("not a bvh\n")
    with pytest.raises(MotionFormatError, match="junk.bvh"):
        read_motion(tmp_path / "junk.bvh")
    with pytest.raises(MotionFormatError, match="missing.npy: file not found"):
        read_motion(tmp_path / "missing.npy")


# ---------------------------------------------------------------------------
# With the default model


@pytest.fixture(scope="module")
def pipe():
    from mdd_core.pipeline import MDDPipeline

    pipe = MDDPipeline.from_pretrained()
    pipe.set_progress_bar_config(disable=True)
    return pipe


@pytest.fixture(scope="module")
def take() -> np.ndarray:
    return read_motion(TAKE)


@needs_model
def test_an_edit_keeps_the_input_outside_the_range_without_a_jump(pipe, take):
    out = edit_motion(pipe, take, 40, 100, "a person jumps", samples=2, seed=0, steps=STEPS)
    assert out.joints.shape == (2, 166, 22, 3) and out.joints.dtype == np.float32
    for j in out.joints:
        assert np.array_equal(j[:40], take[:40])  # the input's own frames, not their reconstruction
        assert not np.allclose(j[40:100], take[40:100], atol=0.05)  # the range is new
        # after the range: the input moved rigidly about Y in XZ, continuing from the edit
        np.testing.assert_allclose(pair_distances(j[100:]), pair_distances(take[100:]), atol=1e-4)
        np.testing.assert_allclose(j[100:, :, 1], take[100:, :, 1], atol=1e-5)
    assert [s.frame for s in out.seams[0]] == [40, 100]
    assert not [s for row in out.seams for s in row if s.jump], out.seams
    record = out.describe()
    assert record["generated"]["frames"] == 60 and record["kept_frames"] == 106
    assert record["blend_frames"] == BLEND_FRAMES
    # the statistic sees a seam: spliced without the blend, the same samples jump at a border
    raw = edit_motion(pipe, take, 40, 100, "a person jumps", samples=2, seed=0, steps=STEPS, blend_frames=0)
    assert raw.jumps and np.array_equal(raw.joints[:, :40], out.joints[:, :40])
    # the same seed repeats exactly, another seed differs
    again = edit_motion(pipe, take, 40, 100, "a person jumps", samples=2, seed=0, steps=STEPS)
    assert np.array_equal(again.joints, out.joints)
    other = edit_motion(pipe, take, 40, 100, "a person jumps", samples=2, seed=1, steps=STEPS)
    assert not np.allclose(other.joints[:, 40:100], out.joints[:, 40:100])


@needs_model
def test_an_edit_of_a_foreign_file_keeps_its_frames(pipe):
    """An OptiTrack Arena BVH (100 fps, no toes; tests/data/mocap/foreign) read as the importer reads it."""
    clip = read_motion(MOCAP / "foreign" / "bvh_matlab_optitrack_louise.bvh.xz")
    assert clip.shape == (80, 22, 3)  # 400 frames at 100 fps: 4 s at 20 fps
    out = edit_motion(pipe, clip, 20, 52, "a person waves with the right hand", samples=1, seed=0, steps=STEPS)
    assert np.array_equal(out.joints[0, :20], clip[:20])
    np.testing.assert_allclose(pair_distances(out.joints[0, 52:]), pair_distances(clip[52:]), atol=1e-4)
    assert not [s for row in out.seams for s in row if s.jump], out.seams


@needs_model
def test_an_edit_of_the_start_leads_into_the_kept_rest(pipe, take):
    out = edit_motion(pipe, take, 0, 50, "a person walks forward", seed=0, steps=STEPS)
    assert np.array_equal(out.joints[0, 50:], take[50:])
    assert not out.jumps


@needs_model
def test_a_clip_longer_than_a_window_is_edited_in_one_window_around_the_range(pipe, take):
    second = take - take[0, 0] * np.array([1, 0, 1]) + take[-1, 0] * np.array([1, 0, 1])
    long = np.concatenate([take, second]).astype(np.float32)  # 332 frames, 16.6 s
    out = edit_motion(pipe, long, 200, 240, "a person waves with the right hand", seed=0, steps=STEPS)
    assert out.plan.frames == 196 and out.plan.start > 0
    assert np.array_equal(out.joints[0, :200], long[:200])
    np.testing.assert_allclose(pair_distances(out.joints[0, 240:]), pair_distances(long[240:]), atol=1e-4)


@needs_model
def test_an_inbetween_starts_with_a_and_ends_with_b_moved_rigidly(pipe, take):
    b = read_motion(OTHER)
    out = inbetween_motion(pipe, take, b, 40, "a person walks forward", seed=0, steps=STEPS)
    j = out.joints[0]
    assert j.shape == (166 + 40 + 134, 22, 3)
    assert np.array_equal(j[:166], take)
    np.testing.assert_allclose(pair_distances(j[206:]), pair_distances(b), atol=1e-4)
    np.testing.assert_allclose(j[206:, :, 1], b[:, :, 1], atol=1e-5)  # on B's own floor
    # B starts where the generated root ends: its first frame is near the transition's last
    assert np.linalg.norm(j[206, 0] - j[205, 0]) < 0.1
    assert not out.jumps, out.seams


@needs_model
def test_an_extension_keeps_the_input_exactly(pipe, take):
    out = extend_motion(pipe, take, 60, "a person sits down", seed=0, steps=STEPS)
    assert out.joints.shape == (1, 226, 22, 3)
    assert np.array_equal(out.joints[0, :166], take)
    assert out.generated == (166, 226) and not out.jumps


# ---------------------------------------------------------------------------
# The command line


@needs_model
def test_mdd_edit_writes_the_samples_and_the_record(tmp_path, capsys, take):
    out = tmp_path / "out"
    rc = cli.main(["edit", str(TAKE), "--range", "2:5", "--prompt", "a person jumps", "--steps", str(STEPS),
                   "--seed", "0", "--out", str(out), "--format", "npy,bvh", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["generation.json", "sample_00.bvh", "sample_00.npy"]
    joints = np.load(out / "sample_00.npy")
    assert joints.shape == (166, 22, 3) and np.array_equal(joints[:40], take[:40])
    record = json.loads((out / "generation.json").read_text())
    assert (record["command"], record["input"], record["steps"], record["seed"]) == ("edit", str(TAKE), STEPS, 0)
    edit = record["edit"]
    assert edit["generated"]["start_frame"] == 40 and edit["generated"]["end_frame"] == 100
    assert edit["kept_frames"] == 106 and edit["blend_frames"] == BLEND_FRAMES and len(edit["seams"][0]) == 2
    assert "visible jumps: none" in capsys.readouterr().out


@needs_model
def test_mdd_inbetween_and_extend_and_a_long_clip(tmp_path, capsys, take):
    b = read_motion(OTHER)
    common = ["--steps", "2", "--format", "npy", "--quiet"]
    assert cli.main(["inbetween", str(TAKE), str(OTHER), "--seconds", "1.5", "--prompt", "a person walks forward",
                     "--out", str(tmp_path / "ib"), *common]) == 0
    joints = np.load(tmp_path / "ib" / "sample_00.npy")
    assert joints.shape == (166 + 32 + 134, 22, 3) and np.array_equal(joints[:166], take)  # 1.5 s: 8 tokens
    np.testing.assert_allclose(pair_distances(joints[198:]), pair_distances(b), atol=1e-4)
    record = json.loads((tmp_path / "ib" / "generation.json").read_text())
    assert (record["command"], record["A"], record["B"]) == ("inbetween", str(TAKE), str(OTHER))
    assert [k["source"] for k in record["edit"]["kept"]] == ["A", "B"] and "B" in record["edit"]["moved"][0]
    assert cli.main(["extend", str(OTHER), "--seconds", "2", "--prompt", "a person sits down",
                     "--out", str(tmp_path / "ex"), *common]) == 0
    joints = np.load(tmp_path / "ex" / "sample_00.npy")
    assert joints.shape == (174, 22, 3) and np.array_equal(joints[:134], b)
    # a clip longer than one window: edited in the window around the range, and the command says so
    second = take - take[0, 0] * np.array([1, 0, 1]) + take[-1, 0] * np.array([1, 0, 1])
    np.save(tmp_path / "long.npy", np.concatenate([take, second]).astype(np.float32))
    capsys.readouterr()
    assert cli.main(["edit", str(tmp_path / "long.npy"), "--range", "10:12", "--prompt", "a person jumps",
                     "--out", str(tmp_path / "long"), *common]) == 0
    assert "window: the clip is longer than one window" in capsys.readouterr().out
    joints = np.load(tmp_path / "long" / "sample_00.npy")
    assert joints.shape == (332, 22, 3) and np.array_equal(joints[:200], np.load(tmp_path / "long.npy")[:200])


def _bad(tmp_path: Path) -> dict[str, Path]:
    np.save(tmp_path / "flat.npy", np.zeros((50, 3), dtype=np.float32))
    (tmp_path / "junk.bvh").write_text("HIERARCHY\nnonsense\n")
    return {"flat": tmp_path / "flat.npy", "junk": tmp_path / "junk.bvh"}


@pytest.mark.parametrize(("argv", "message"), [
    (["edit", str(TAKE), "--range", "2:12", "--prompt", "a person jumps"], "--range 2:12 s: outside the clip"),
    (["edit", str(TAKE), "--range", "2:2.2", "--prompt", "a person jumps"], "--range 2:2.2 s: too short"),
    (["edit", str(TAKE), "--range", "two:3", "--prompt", "a person jumps"], "--range 'two:3'"),
    (["edit", str(TAKE), "--prompt", "a person jumps"], "give --range"),
    (["edit", str(TAKE), "--range", "2:5"], "give --prompt"),
    (["edit", str(TAKE), "--range", "2:5", "--prompt", " "], "--prompt is empty"),
    (["edit", str(TAKE), "--range", "2:5", "--prompt", "jump", "--samples", "0"], "--samples must be"),
    (["edit", str(TAKE), "--range", "2:5", "--prompt", "jump", "--steps", "1000"], "--steps must be"),
    (["edit", str(SHORT), "--range", "0.2:1", "--prompt", "jump"], "input: 29 frames (1.45 s) is shorter"),
    (["edit", "{flat}", "--range", "0.2:1", "--prompt", "jump"], "flat.npy: expected joints of shape (T, 22, 3)"),
    (["edit", "{junk}", "--range", "0.2:1", "--prompt", "jump"], "junk.bvh"),
    (["edit", "{tmp}/missing.bvh", "--range", "0.2:1", "--prompt", "jump"], "missing.bvh: file not found"),
    (["inbetween", str(TAKE), "--seconds", "2", "--prompt", "walk"], "give B"),
    (["inbetween", str(TAKE), str(OTHER), "--seconds", "9", "--prompt", "walk"], "--seconds 9: longer than"),
    (["inbetween", str(TAKE), str(OTHER), "--prompt", "walk"], "give --seconds"),
    (["extend", str(TAKE), "--seconds", "0.1", "--prompt", "walk"], "--seconds 0.1: too short"),
    (["extend", str(TAKE), "--seconds", "3", "--prompt", "walk", "--format", "fbx"], "--format 'fbx'"),
])  # fmt: skip
def test_bad_arguments_are_one_line_with_exit_code_2_and_no_output(argv, message, tmp_path, capsys):
    files = _bad(tmp_path)
    argv = [a.format(flat=files["flat"], junk=files["junk"], tmp=tmp_path) for a in argv]
    out = tmp_path / "out"
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not out.exists()
