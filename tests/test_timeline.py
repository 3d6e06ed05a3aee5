"""Timelines on the tiny pipeline: window chaining, exact lengths, one root, seams, bad segments, the CLI."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
import torch
from PIL import Image
from test_pipeline import tiny_pipeline

from mdd_core import cli
from mdd_core.errors import GenerationCancelled
from mdd_core.evaluation.physics import has_visible_jump
from mdd_core.pipeline import MDDPipeline
from mdd_core.representation import features_to_joints
from mdd_core.request import GenerationRequest, check_segments, parse_segment, read_segments
from mdd_core.timeline import decode_timeline, plan_windows, run_request, timeline_seams

# 10 s (50 tokens: two windows), 2.4 s (12 tokens), 3.2 s (16 tokens)
SEGMENTS = [("a person walks forward", 10), ("a person jumps", 2.4), ("a person sits down", 3.2)]
TOTAL_FRAMES = 200 + 48 + 64


@pytest.fixture(scope="module")
def pipe() -> MDDPipeline:
    """The tiny pipeline, its mean features made to walk straight ahead at about 1 m/s (no yaw
    velocity, 5 cm of root z velocity per frame), so that a root reset at a window start would show."""
    pipe = tiny_pipeline()
    pipe.vq_vae.mean[0], pipe.vq_vae.mean[2] = 0.0, 0.05
    return pipe


def generate_timeline(pipe, segments, callback=None, decode="whole", **options):
    """A timeline request of ``(prompt, seconds)`` segments, run on ``pipe``."""
    return run_request(pipe, GenerationRequest.from_segments(segments, limits=pipe.limits, **options), callback,
                       decode=decode)


@pytest.fixture(scope="module")
def timeline(pipe):
    return generate_timeline(pipe, SEGMENTS, samples=2, steps=2, seed=0, overlap=4)


# ---------------------------------------------------------------------------
# Planning (no model)


@pytest.mark.parametrize("overlap", [0, 2, 4, 8, 39])
@pytest.mark.parametrize("tokens", [[10], [49], [50], [10, 10, 10], [300, 10, 97], [12, 150]])
def test_windows_fit_tile_the_timeline_and_align_to_segments(overlap, tokens):
    windows = plan_windows(tokens, overlap)
    starts = np.concatenate([[0], np.cumsum(tokens)])
    done = 0
    for w in windows:
        assert 10 <= w.tokens <= 49 and w.new_tokens >= 1
        assert w.first_new_token == done and w.overlap == min(overlap, done)  # new tokens laid end to end
        assert starts[w.segment] <= w.first_new_token and w.end_token <= starts[w.segment + 1]  # one prompt each
        done = w.end_token
    assert done == sum(tokens)
    firsts = {w.first_new_token for w in windows}
    assert set(starts[:-1].tolist()) <= firsts  # every segment starts a window
    # the fewest windows: a segment that fits one window gets one
    for s, n in enumerate(tokens):
        count = sum(w.segment == s for w in windows)
        room = 49 - (overlap if s or count > 1 else 0)
        assert count == 1 or n > room


def test_plan_rejects_overlap_beyond_a_window():
    with pytest.raises(ValueError, match="overlap_tokens must be 0..39"):
        plan_windows([20], 40)


# ---------------------------------------------------------------------------
# Generation on the tiny pipeline


def test_fixed_tokens_stay_fixed_across_windows(pipe, timeline, monkeypatch):
    out = timeline
    assert [(w.segment, w.overlap, w.tokens) for w in out.windows] == [(0, 0, 25), (0, 4, 29), (1, 4, 16),
                                                                       (2, 4, 20)]
    for prev, w, tokens in zip(out.window_tokens, out.windows[1:], out.window_tokens[1:], strict=False):
        # what the pipeline returned for window k+1 starts with the last tokens of window k
        assert torch.equal(tokens[:, : w.overlap], prev[:, -w.overlap:])
        assert not torch.equal(tokens[:, w.overlap:w.overlap + 4], tokens[:, : w.overlap])  # and goes on anew
    assert torch.equal(out.tokens, torch.cat([out.window_tokens[0]] + [t[:, 4:] for t in out.window_tokens[1:]], 1))
    assert not torch.equal(out.tokens[0], out.tokens[1])  # the samples differ
    # each window asked the pipeline for its segment's prompt, with its overlap fixed and nothing else
    calls = []
    original = MDDPipeline.__call__

    def spy(self, prompt, frames=None, samples=1, *args, **kwargs):
        calls.append((prompt, frames, None if kwargs["fixed_mask"] is None else kwargs["fixed_mask"].sum(1).tolist()))
        return original(self, prompt, frames, samples, *args, **kwargs)

    monkeypatch.setattr(MDDPipeline, "__call__", spy)
    again = generate_timeline(pipe, SEGMENTS, samples=2, steps=2, seed=0, overlap=4)
    assert calls == [("a person walks forward", 100, None), ("a person walks forward", 116, [4, 4]),
                     ("a person jumps", 64, [4, 4]), ("a person sits down", 80, [4, 4])]
    assert torch.equal(again.tokens, out.tokens)  # the same seed repeats the whole timeline


def test_lengths_are_exact_and_boundaries_in_frames(timeline):
    out = timeline
    assert out.joints.shape == (2, TOTAL_FRAMES, 22, 3) and out.features.shape == (2, TOTAL_FRAMES, 263)
    assert out.tokens.shape == (2, TOTAL_FRAMES // 4) and out.total_frames == TOTAL_FRAMES
    assert out.segment_starts == [0, 200, 248] and [s.end_frame for s in out.segments] == [200, 248, 312]
    assert out.seam_frames == [100, 200, 248] and out.fps == 20.0
    info = json.loads(json.dumps(out.describe()))
    assert [s["start_s"] for s in info["segments"]] == [0.0, 10.0, 12.4] and info["frames"] == TOTAL_FRAMES
    assert [w["new_from_frame"] for w in info["windows"]] == [0, 100, 200, 248]
    assert len(info["seams"]) == 2 and len(info["seams"][0]) == 3


def test_seeds_repeat_and_differ(pipe, timeline):
    other = generate_timeline(pipe, SEGMENTS, samples=2, steps=2, seed=1, overlap=4)
    assert not torch.equal(other.tokens, timeline.tokens)
    drawn = generate_timeline(pipe, SEGMENTS[1:], steps=1)
    assert isinstance(drawn.seed, int)
    assert torch.equal(generate_timeline(pipe, SEGMENTS[1:], steps=1, seed=drawn.seed).tokens, drawn.tokens)


def test_one_decoding_pass_and_the_root_continues_across_windows(pipe, timeline):
    out = timeline
    decoded = pipe.vq_vae.denormalize(pipe.vq_vae.decode(out.tokens)).numpy()
    np.testing.assert_allclose(out.features, decoded, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out.joints, features_to_joints(out.features), rtol=1e-5, atol=1e-5)
    root = out.joints[:, :, 0][..., [0, 2]]
    steps = np.linalg.norm(np.diff(root, axis=1), axis=-1)  # (S, T-1) metres per frame
    inside = np.delete(steps, [s - 1 for s in out.seam_frames], axis=1)
    for s in out.seam_frames:
        far = np.linalg.norm(root[:, s - 1], axis=-1)
        assert (far > 3 * inside.max()).all()  # a reset to the origin here would stand out ...
        assert (steps[:, s - 1] <= inside.max() * 1.5).all()  # ... and the root just takes its next step
    # the same windows joined per window would restart every window at the origin
    per_window = features_to_joints(out.features[:, 100:200])
    assert np.allclose(per_window[:, 0, 0, [0, 2]], 0.0)


def test_seams_are_measured_and_a_jump_fails(pipe, timeline):
    out = timeline
    assert [len(row) for row in out.seams] == [3, 3] and [s.frame for s in out.seams[0]] == [100, 200, 248]
    assert out.jumps == [] and not has_visible_jump(out.joints[0], out.seam_frames, out.fps)
    # an artificial jump: everything from the second seam on moved 5 cm sideways
    jumped = out.joints.copy()
    jumped[1, 200:, :, 0] += 0.05
    rows = timeline_seams(jumped, out.seam_frames, out.fps)
    assert [s.jump for s in rows[0]] == [False, False, False] and [s.jump for s in rows[1]] == [False, True, False]
    assert rows[1][1].acceleration_ratio > 2.0
    # a smooth synthetic walk passes at the same seams, and fails with a 3 cm pop
    t = np.arange(TOTAL_FRAMES)[:, None] / 20.0
    walk = np.zeros((TOTAL_FRAMES, 22, 3))
    walk[..., 0] = 0.05 * np.sin(2 * np.pi * 1.0 * t + np.arange(22))
    walk[..., 1] = 0.9 + 0.03 * np.cos(2 * np.pi * 2.0 * t)
    walk[..., 2] = 1.2 * t
    assert not has_visible_jump(walk, out.seam_frames)
    walk[248:, :, 2] += 0.03
    assert has_visible_jump(walk, out.seam_frames)
    # a pop in an otherwise still clip: infinite ratios, written to JSON as null
    still = np.zeros((2, TOTAL_FRAMES, 22, 3))
    still[:, 200:] += 0.05
    info = dataclasses.replace(out, seams=timeline_seams(still, out.seam_frames, out.fps)).describe()
    assert [(j["sample"], j["frame"], j["seconds"]) for j in info["jumps"]] == [(0, 200, 10.0), (1, 200, 10.0)]
    assert info["seams"][0][1]["acceleration_ratio"] is None and json.dumps(info, allow_nan=False)
    # the cross-faded decoding is measured the same way
    faded = decode_timeline(pipe.vq_vae, out.windows, out.window_tokens, "crossfade")
    assert faded.shape == out.features.shape
    np.testing.assert_allclose(faded[:, :84], out.features[:, :84], atol=1e-4)  # window 0 before its fixed end
    assert len(timeline_seams(features_to_joints(faded), out.seam_frames, 20.0)[0]) == 3


def test_no_overlap_and_one_window(pipe):
    out = generate_timeline(pipe, SEGMENTS[1:], steps=1, seed=0, overlap=0)
    assert [w.overlap for w in out.windows] == [0, 0] and out.total_frames == 112
    single = generate_timeline(pipe, [("a person jumps", 2)], steps=1, seed=0)
    assert single.total_frames == 40 and single.seam_frames == [] and single.seams == [[]]


def test_progress_counts_all_windows_and_cancel(pipe):
    seen = []
    generate_timeline(pipe, SEGMENTS[1:], steps=2, seed=0, callback=lambda i, n: seen.append((i, n)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    with pytest.raises(GenerationCancelled):
        generate_timeline(pipe, SEGMENTS[1:], steps=2, seed=0, callback=lambda i, n: i < 3)


# ---------------------------------------------------------------------------
# Bad input: one line naming the segment


@pytest.mark.parametrize(("segments", "message"), [
    ([("walk", 4), ("  ", 3)], r"segment 2 \('  ', 3 s\): the prompt is empty"),
    ([("walk", 1.5)], r"segment 1 \('walk', 1.5 s\): shorter than the model's minimum of 2 s"),
    ([("walk", 4), ("jump", 2.3)], r"segment 2 .*46 frames is not a whole number of 4-frame tokens .* 2.2 or 2.4 s"),
    ([("walk", float("nan"))], r"segment 1 .*the duration must be a number"),
    ([("walk", "5")], r"segment 1 .*the duration must be a number"),
    ([("walk", 300), ("run", 300.2)], r"the timeline is 600.2 s; at most 600 s"),
    ([("walk",)], r"segment 1: expected \(prompt, seconds\)"),
    ([{"prompt": "walk", "secs": 3}], r"segment 1: expected keys 'prompt' and 'seconds'"),
    ([], "segments must be a non-empty list"),
    ("walk:3", "segments must be a non-empty list"),
])  # fmt: skip
def test_bad_segments_name_the_segment(segments, message):
    with pytest.raises(ValueError, match=message) as info:
        check_segments(segments)
    assert "\n" not in str(info.value)


def test_segments_accept_float32_and_mappings():
    parts = check_segments([{"prompt": "walk", "seconds": np.float32(2.4)}, ("run", np.int64(3))])
    assert [(s.start_frame, s.end_frame) for s in parts] == [(0, 48), (48, 108)]


def test_bad_generation_arguments(pipe):
    with pytest.raises(ValueError, match="overlap must be a whole number of tokens 0..39, got 2.0"):
        generate_timeline(pipe, SEGMENTS, overlap=2.0)
    with pytest.raises(ValueError, match="overlap must be a whole number of tokens 0..39, got 40"):
        generate_timeline(pipe, SEGMENTS, overlap=40, steps=1)
    with pytest.raises(ValueError, match="decode must be one of"):
        generate_timeline(pipe, SEGMENTS, decode="blend")
    with pytest.raises(ValueError, match=r"segment 2 \('walk walk .*'\): the prompt has .* tokens"):
        generate_timeline(pipe, [("walk", 3), ("walk " * 600, 3)], steps=1)


def test_parse_and_read_segments(tmp_path):
    assert parse_segment("a person turns: then walks:4.5") == ("a person turns: then walks", 4.5)
    with pytest.raises(ValueError, match="expected PROMPT:SECONDS"):
        parse_segment("a person walks")
    (tmp_path / "t.tsv").write_text("# walk then jump\na person walks\t10\n\na person jumps:5\n")
    assert read_segments(tmp_path / "t.tsv") == [("a person walks", 10.0), ("a person jumps", 5.0)]
    (tmp_path / "t.json").write_text(json.dumps([{"prompt": "walk", "seconds": 3}, ["jump", 2]]))
    assert read_segments(tmp_path / "t.json") == [("walk", 3), ("jump", 2)]
    (tmp_path / "bad.tsv").write_text("walk\t3\njump\n")
    with pytest.raises(ValueError, match=r"bad.tsv:2: timeline segment 'jump'"):
        read_segments(tmp_path / "bad.tsv")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        read_segments(tmp_path / "bad.json")


# ---------------------------------------------------------------------------
# mdd generate --timeline


@pytest.fixture(scope="module")
def model(tmp_path_factory, pipe):
    folder = tmp_path_factory.mktemp("timeline") / "model"
    pipe.save_pretrained(folder)
    return folder


def test_cli_timeline_writes_every_format(model, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(["generate", "--timeline", "a person walks forward:3", "a person jumps:2.4", "--model", str(model),
                   "--samples", "2", "--steps", "2", "--seed", "3", "--overlap", "2", "--out", str(out),
                   "--format", "npy,bvh,gif,png", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["generation.json", "preview.gif", "preview.png", "sample_00.bvh",
                                                     "sample_00.npy", "sample_01.bvh", "sample_01.npy",
                                                     "timeline.json"]
    joints = np.load(out / "sample_01.npy")
    assert joints.shape == (108, 22, 3) and np.isfinite(joints).all()
    info = json.loads((out / "timeline.json").read_text())
    assert [(s["prompt"], s["start_frame"], s["end_frame"]) for s in info["segments"]] == [
        ("a person walks forward", 0, 60), ("a person jumps", 60, 108)]
    assert info["overlap_tokens"] == 2 and info["seam_frames"] == [60]
    record = json.loads((out / "generation.json").read_text())
    assert record["seed"] == 3 and len(record["tokens"][0]) == 27 and record["segments"][1]["seconds"] == 2.4
    with Image.open(out / "preview.gif") as gif:
        assert gif.n_frames == 108
    text = capsys.readouterr().out
    assert "2 sample(s) of 108 frames (5.4 s), 2 segment(s) in 2 window(s)" in text and "visible jumps: none" in text
    # the same timeline from a file gives the same motion
    (tmp_path / "t.tsv").write_text("a person walks forward\t3\na person jumps\t2.4\n")
    again = tmp_path / "again"
    assert cli.main(["generate", "--timeline", str(tmp_path / "t.tsv"), "--model", str(model), "--samples", "2",
                     "--steps", "2", "--seed", "3", "--overlap", "2", "--out", str(again), "--format", "npy",
                     "--quiet"]) == 0
    assert np.array_equal(np.load(again / "sample_01.npy"), joints)


@pytest.mark.parametrize(("argv", "message"), [
    (["--timeline", "walk:4", "jump:1.5"], r"--timeline: segment 2 \('jump', 1.5 s\): shorter than"),
    (["--timeline", "walk:4", "jump:2.3"], r"--timeline: segment 2 .* not a whole number of 4-frame tokens"),
    (["--timeline", "walk:4", ":3"], r"--timeline: segment 2 \('', 3.0 s\): the prompt is empty"),
    (["--timeline", "walk"], "timeline segment 'walk': expected PROMPT:SECONDS"),
    (["--timeline", "missing.tsv"], "--timeline missing.tsv: file not found"),
    (["walk", "--timeline", "walk:4"], "either a prompt or --timeline"),
    (["--timeline", "walk:4", "--length", "4"], "drop --seconds/--frames"),
    (["--timeline", "walk:4", "--overlap", "40"], r"--overlap must be a whole number of tokens 0..39"),
    (["--timeline", "walk:100", "--samples", "2"], "--format gif: 2 sample.* x 2000 frames"),
])  # fmt: skip
def test_cli_timeline_errors_are_one_line(model, tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    rc = cli.main(["generate", *argv, "--model", str(model), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert re.search(message, err), err
    assert not (tmp_path / "o").exists()
