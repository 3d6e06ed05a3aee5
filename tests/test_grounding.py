"""Timelines on the floor (issue 22): the shift, the re-encoding with the default VQ-VAE, and a chained
timeline of the default model against single windows of the same prompts and seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mdd_core.evaluation.physics import FOOT_JOINTS, floating, lowest_foot, physics_metrics
from mdd_core.grounding import MIN_SUPPORT_FRAMES, floor_shift, ground_window, shift_height
from mdd_core.pipeline import MDDPipeline
from mdd_core.representation import features_to_joints
from mdd_core.request import GenerationRequest
from mdd_core.resources import DEFAULT_MODEL_DIR
from mdd_core.timeline import LEAVES_FLOOR_M, floor_summary, run_request

needs_model = pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "model_index.json").is_file(),
                                 reason=f"no default model in {DEFAULT_MODEL_DIR}")
README_TIMELINE = [("a person walks forward", 10), ("a person jumps", 5), ("a person sits down", 15)]
# a walk of the default model ("a person walks forward", 84 frames, seed 0), then a code that floats
WALK = [161, 108, 385, 396, 386, 278, 308, 391, 278, 94, 94, 94, 15, 389, 389, 15, 15, 15, 389, 389, 292]
FLOATING_CODE = 47


@pytest.fixture(scope="module")
def pipe() -> MDDPipeline:
    pipe = MDDPipeline.from_pretrained()
    pipe.set_progress_bar_config(disable=True)
    return pipe


# ---------------------------------------------------------------------------
# The shift (no model)


def test_a_still_foot_in_the_air_is_shifted_down_and_a_flight_is_not():
    n = 60
    heights = np.full(n, 0.03)
    heights[30:] = 0.03 + np.concatenate([np.linspace(0.0, 0.6, 10), np.full(20, 0.6)])  # rises, then stands 0.6 m up
    support = np.ones(n, dtype=bool)
    shift = floor_shift(heights, support, floor=0.03)
    assert np.all(shift[:28] == 0)  # the frames on the floor stay
    np.testing.assert_allclose(shift[45:], 0.6, atol=1e-9)  # the standing frames go down to the floor
    assert np.all(np.diff(shift) >= -1e-12) and np.abs(np.diff(shift)).max() < 0.1  # one smooth ramp
    # the same heights with moving feet (a jump's flight) are left alone
    moving = np.zeros(n, dtype=bool)
    moving[40:40 + MIN_SUPPORT_FRAMES - 1] = True
    assert not floor_shift(heights, moving, floor=0.03).any()
    # sunk below the floor: raised, and a stretch that comes back down ends at 0
    sunk = np.where((np.arange(n) > 20) & (np.arange(n) < 40), -0.3, 0.03)
    raise_ = floor_shift(sunk, support, floor=0.03)
    assert raise_.min() < -0.25 and raise_[:18].max() == 0 and raise_[44:].max() == 0
    # frames before `start` belong to the window before: never moved
    assert not floor_shift(heights, support, floor=0.03, start=n).any()


def test_a_flight_longer_than_any_jump_is_lowered_as_a_whole():
    n = 80
    heights = np.full(n, 0.03)
    bounce = 0.35 + 0.2 * np.sin(np.linspace(0, 4 * np.pi, 40))  # 2 s of feet moving, never below 0.15 m
    heights[20:60] = bounce
    moving = np.zeros(n, dtype=bool)
    assert not floor_shift(heights, moving, floor=0.03).any()  # no limit: a flight, left alone
    shift = floor_shift(heights, moving, floor=0.03, max_flight=20)
    lowered = heights - shift
    assert abs(lowered[25:55].min() - 0.03) < 0.02  # its lowest moment meets the floor ...
    np.testing.assert_allclose(np.diff(lowered[25:55]), np.diff(heights[25:55]), atol=1e-9)  # ... its shape kept
    assert np.abs(shift[:15]).max() < 1e-9 and np.abs(shift[65:]).max() < 1e-9
    short = np.full(n, 0.03)
    short[30:45] = 0.5  # 0.75 s in the air: a jump
    assert not floor_shift(short, moving, floor=0.03, max_flight=20).any()


def test_shift_height_moves_every_joint_and_nothing_else():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(40, 263)).astype(np.float32) * 0.1
    offset = np.linspace(0.0, 0.5, 40)
    before, after = features_to_joints(features), features_to_joints(shift_height(features, offset))
    np.testing.assert_allclose(after[..., 1], before[..., 1] - offset[:, None], atol=1e-5)
    np.testing.assert_allclose(after[..., [0, 2]], before[..., [0, 2]], atol=1e-6)
    vy = slice(4 + 9 * 21 + 1, 4 + 9 * 21 + 66, 3)  # joint velocities' y: lose the offset's change
    change = np.broadcast_to(-np.diff(offset)[:, None], (39, 22))
    np.testing.assert_allclose(shift_height(features, offset)[:-1, vy] - features[:-1, vy], change, atol=1e-6)
    with pytest.raises(ValueError, match="offset"):
        shift_height(features, offset[:-1])


def test_lowest_foot_is_what_floating_measures():
    rng = np.random.default_rng(1)
    joints = rng.normal(size=(30, 22, 3)) * 0.02 + 0.5
    heights, support = lowest_foot(joints)
    assert heights.shape == support.shape == (30,)
    np.testing.assert_allclose(heights, joints[:, FOOT_JOINTS, 1].min(axis=1))
    f = floating(joints)
    assert f.support_frames == int(support.sum())


# ---------------------------------------------------------------------------
# The default model's codes


@needs_model
def test_a_floating_tail_is_re_encoded_on_the_floor(pipe):
    vq = pipe.vq_vae
    tokens = torch.tensor([WALK + [FLOATING_CODE] * 10, WALK + WALK[:10]])
    heights = [lowest_foot(features_to_joints(f))[0] for f in vq.denormalize(vq.decode(tokens)).numpy()]
    assert heights[0][-30:].min() > 0.3 and heights[1].max() < 0.2  # the code stands 0.3+ m up, the walk does not
    floors = [np.zeros(0), np.zeros(0)]
    grounded, report = ground_window(vq, pipe.skeleton, pipe.fps, tokens, 0, floors)
    assert torch.equal(grounded[1], tokens[1]) and report[1].tokens == 0  # nothing to do on the floor
    assert report[0].shift_m > 0.3 and report[0].tokens >= 10
    assert torch.equal(grounded[0, : len(WALK) - 4], tokens[0, : len(WALK) - 4])  # the walk itself is kept
    after = lowest_foot(features_to_joints(vq.denormalize(vq.decode(grounded[:1])).numpy()[0]))[0]
    assert np.abs(after[-40:] - report[0].floor_m).max() < 0.1  # the tail now stands on the walk's floor
    assert floors[0].size > 0 and np.median(floors[0]) < 0.1  # the floor seen so far, for the next window


@needs_model
@pytest.mark.slow
def test_the_readme_timeline_stays_on_the_floor_as_single_windows_do(pipe):
    """Seed 5 (window 0 sampled with the request's seed): chained as sampled, the "sits down" segment
    floats 0.69 m with the default model of issue 18; issue 22 measured 0.45-0.76 m with the model and
    seeding of its time. The reference is single windows of the same prompts at seed 0, which stand on
    the floor (seeds 0-11 chained ungrounded: only seed 5 leaves it with this model; the benchmark
    compares over many seeds and prompt lists)."""
    fps = pipe.fps
    singles = {p: pipe(p, frames=196, samples=1, seed=0).joints[0] for p, _ in README_TIMELINE if "jump" not in p}
    limit = max(physics_metrics(j, fps).floating_m for j in singles.values()) + 0.05

    def worst(out):  # the largest floating_m over the segments that are not a jump
        return max(physics_metrics(out.joints[0, s.start_frame:s.end_frame], fps).floating_m
                   for s in out.segments if "jump" not in s.prompt)

    chained = run_request(pipe, GenerationRequest.from_segments(README_TIMELINE, seed=5), ground=False)
    assert worst(chained) > limit and chained.off_floor  # the chain as sampled leaves the floor ...
    assert "windows off the floor (> 0.15 m): sample 0 window " in floor_summary(chained)
    out = run_request(pipe, GenerationRequest.from_segments(README_TIMELINE, seed=5))
    assert worst(out) <= limit and not out.off_floor  # ... grounded, it stands as single windows do
    assert "windows off the floor (> 0.15 m): none" in floor_summary(out)
    assert not out.jumps  # and the grounding added no visible jump at a seam
    info = json.loads(json.dumps(out.describe()))
    assert len(info["physics"]["windows"][0]) == len(out.windows) and len(info["physics"]["segments"][0]) == 3
    assert info["physics"]["windows"][0][-1]["floating_m"] <= LEAVES_FLOOR_M and info["off_floor"] == []
    assert any(g["tokens"] for row in info["grounding"] for g in row["samples"])
