"""Physical-plausibility metrics on synthetic clips with closed-form answers, and on real motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.evaluation import physics

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "humanml3d_repr"
FPS = 20.0


def _standing(height: float = 0.0) -> np.ndarray:
    """A T-pose (22, 3) whose lowest joints (ankles and toes, level) are at ``height``."""
    from mdd_core.export.joint_rotations import fit_rest_pose

    rest = fit_rest_pose(np.load(FIXTURES / "01_walk_turn.npz")["global_positions"])
    rest[:, 1] += height - rest[:, 1].min()
    return rest


def _translate(pose: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Frames of ``pose`` moved by ``steps`` (T, 3)."""
    return pose[None] + steps[:, None, :]


def _slide(speed_m_s: float, frames: int = 41, height: float = 0.02) -> np.ndarray:
    t = np.arange(frames)[:, None]
    return _translate(_standing(height), t * np.array([[speed_m_s / FPS, 0.0, 0.0]]))


# --------------------------------------------------------------------------------------
# Foot skating


def test_planted_feet_do_not_skate() -> None:
    res = physics.foot_skating(_slide(0.0))
    assert res.ratio == 0.0 and res.mean_distance_m == 0.0 and res.total_distance_m == 0.0
    assert res.skating.shape == (40, 2)


def test_sliding_feet_skate_every_pair() -> None:
    # 1 m/s: even the end pairs' zero-padded 5-pair average (3/5 m/s) is above 0.5 m/s.
    res = physics.foot_skating(_slide(1.0))
    assert res.ratio == 1.0
    assert res.mean_distance_m == pytest.approx(0.05)
    assert res.total_distance_m == pytest.approx(2 * 40 * 0.05)


def test_gmd_window_drops_the_end_pairs_of_a_slow_slide() -> None:
    # 0.7 m/s: the end pairs average 3/5 * 0.7 = 0.42 m/s < 0.5, the next ones 4/5 * 0.7 = 0.56.
    res = physics.foot_skating(_slide(0.7))
    assert res.ratio == pytest.approx(38 / 40)
    assert not res.skating[0].any() and not res.skating[-1].any() and res.skating[1:-1].all()
    assert res.mean_distance_m == pytest.approx(0.035)
    assert res.total_distance_m == pytest.approx(2 * 38 * 0.035)


def test_slow_slide_is_below_the_threshold() -> None:
    assert physics.foot_skating(_slide(0.4)).ratio == 0.0  # 2 cm per frame < 2.5 cm


def test_lifted_feet_are_not_in_contact_unless_the_floor_is_the_lowest_foot() -> None:
    lifted = _slide(1.0, height=0.10)
    assert physics.foot_skating(lifted).ratio == 0.0
    assert physics.foot_skating(lifted, floor="lowest").ratio == 1.0
    assert physics.foot_skating(lifted, floor=0.08).ratio == 1.0


def test_one_sliding_foot_counts_the_pair() -> None:
    clip = _slide(0.0, frames=21)
    clip[:, [7, 10], 2] += np.arange(21)[:, None] * 0.05  # the left ankle and toe slide forward
    res = physics.foot_skating(clip)
    assert res.ratio == 1.0
    assert res.skating[:, 0].all() and not res.skating[:, 1].any()
    assert res.total_distance_m == pytest.approx(20 * 0.05)


# --------------------------------------------------------------------------------------
# Floating and penetration


@pytest.mark.parametrize(("height", "mean", "ratio"), [(0.10, 0.10, 1.0), (0.03, 0.03, 0.0), (0.0, 0.0, 0.0)])
def test_floating_of_a_still_clip(height: float, mean: float, ratio: float) -> None:
    res = physics.floating(_slide(0.0, frames=30, height=height))
    assert res.mean_height_m == pytest.approx(mean, abs=1e-12)
    assert res.ratio == ratio and res.support_frames == 30


def test_moving_feet_are_no_support() -> None:
    steps = np.zeros((40, 3))
    steps[20:, 0] = 0.05 * np.arange(1, 21)  # still for frames 0..19, then 1 m/s
    clip = _translate(_standing(0.10), steps)
    res = physics.floating(clip)
    assert res.support_frames == 19  # frame 19 already moves toward frame 20
    assert res.mean_height_m == pytest.approx(0.10) and res.ratio == 1.0
    assert physics.floating(_slide(1.0, height=0.10)).support_frames == 0


def test_penetration_of_a_sunken_clip() -> None:
    res = physics.ground_penetration(_slide(0.0, frames=10, height=-0.03))
    assert res.mean_depth_m == pytest.approx(0.03) and res.max_depth_m == pytest.approx(0.03) and res.ratio == 1.0


def test_penetration_of_a_sinking_clip() -> None:
    t = np.arange(50)
    clip = _translate(_standing(0.02), np.stack([0 * t, -0.001 * t, 0 * t], axis=1).astype(float))
    res = physics.ground_penetration(clip)
    assert res.mean_depth_m == pytest.approx(0.001 * sum(range(1, 30)) / 50)
    assert res.max_depth_m == pytest.approx(0.029)
    assert res.ratio == pytest.approx(28 / 50)  # deeper than 1 mm from frame 22 on
    assert physics.ground_penetration(clip, floor="lowest").max_depth_m == 0.0


# --------------------------------------------------------------------------------------
# Jitter


def test_constant_velocity_has_no_jitter() -> None:
    assert physics.jitter(_slide(1.3)) == pytest.approx(0.0, abs=1e-9)


def test_smooth_and_jerky_motion() -> None:
    t = np.arange(100)
    amplitude, omega = 0.1, 2 * np.pi * 0.5  # 10 cm at 0.5 Hz
    x = amplitude * np.sin(omega * t / FPS)
    smooth = _translate(_standing(), np.stack([x, 0 * x, 0 * x], axis=1))
    expected = amplitude * (2 - 2 * np.cos(omega / FPS)) * FPS**2 * np.abs(np.sin(omega * t[1:-1] / FPS)).mean()
    assert physics.jitter(smooth) == pytest.approx(expected, rel=1e-9)

    jerky = smooth.copy()
    jerky[:, 20, 0] += 0.01 * (-1.0) ** t  # one wrist shaking ±1 cm on top
    assert physics.jitter(jerky) > physics.jitter(smooth) + 0.5


def test_shaking_joint_has_closed_form_jitter() -> None:
    t = np.arange(30)
    clip = _slide(0.0, frames=30)
    clip[:, 20, 0] += 0.01 * (-1.0) ** t  # |p(t+1) - 2 p(t) + p(t-1)| = 4 cm on one joint of 22
    acc = physics.accelerations(clip)
    np.testing.assert_allclose(acc[:, 20], 0.04 * FPS**2)
    assert physics.jitter(clip) == pytest.approx(0.04 * FPS**2 / 22)


# --------------------------------------------------------------------------------------
# Seams


def _wavy(frames: int = 120, seed: int = 0) -> np.ndarray:
    """Every joint on its own smooth sinusoid (a few cm, about 1 Hz)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / FPS
    amp = rng.uniform(0.02, 0.08, size=(1, 22, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, 22, 3))
    freq = rng.uniform(0.7, 1.3, size=(1, 22, 3))
    return _standing()[None] + amp * np.sin(2 * np.pi * freq * t + phase)


def test_continuous_seams_are_not_flagged() -> None:
    stats = physics.seam_statistics(_wavy(), [40, 80])
    assert [s.frame for s in stats] == [40, 80]
    assert not any(s.jump for s in stats)
    assert all(s.acceleration_ratio < 1.5 and s.speed_ratio < 1.5 for s in stats)
    assert not physics.has_visible_jump(_wavy(), physics.seam_frames([40, 40, 40]))


def test_a_jump_at_a_seam_is_flagged() -> None:
    clip = _wavy()
    clip[80:] += np.array([0.05, 0.0, 0.0])  # the later window starts 5 cm off
    first, second = physics.seam_statistics(clip, [40, 80])
    assert not first.jump
    assert second.jump and second.acceleration_ratio > 3.0 and second.acceleration_z > 5.0
    assert second.speed > 0.05 * FPS * 0.8  # the 5 cm step dominates the seam pair's speed
    assert physics.has_visible_jump(clip, [40, 80])


def test_tiny_step_in_a_still_clip_is_not_visible() -> None:
    still = _slide(0.0, frames=60)
    tiny = still.copy()
    tiny[30:] += 0.002  # 2 mm
    (stat,) = physics.seam_statistics(tiny, [30])
    assert stat.acceleration_ratio == np.inf and not stat.jump
    big = still.copy()
    big[30:, :, 0] += 0.02  # 2 cm
    assert physics.has_visible_jump(big, [30])


def test_seam_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match=r"seams=\[0\]"):
        physics.seam_statistics(_wavy(), [0])
    with pytest.raises(ValueError, match=r"seams=\[120\]"):
        physics.seam_statistics(_wavy(), [40, 120])
    with pytest.raises(ValueError, match="every window needs at least one frame"):
        physics.seam_frames([40, 0])
    assert physics.seam_frames([10, 20, 5]) == [10, 30]


# --------------------------------------------------------------------------------------
# Real motion and the summary


def test_real_clip_stands_on_humanml3d_floor() -> None:
    joints = np.load(FIXTURES / "upstream_012314.npz")["joints"]
    assert physics.floor_height(joints, "lowest") == pytest.approx(0.0, abs=1e-6)
    metrics = physics.physics_metrics(joints)
    assert metrics.penetration_max_m < 1e-6
    assert 0.0 <= metrics.skating_ratio < 0.3 and metrics.floating_m < 0.03 and 0.0 < metrics.jitter_m_s2 < 20.0


def test_mean_metrics_over_clips() -> None:
    clips = [_slide(1.0), _slide(0.0, height=-0.03)]
    mean = physics.mean_physics_metrics(clips)
    assert mean.skating_ratio == pytest.approx(0.5)
    assert mean.penetration_max_m == pytest.approx(0.03)
    assert mean.penetration_mean_m == pytest.approx(0.015)
    names = (
        "skating_ratio skating_distance_m floating_m floating_ratio penetration_mean_m penetration_max_m jitter_m_s2"
    )
    assert set(mean.as_dict()) == set(names.split())


def test_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match=r"joints: expected SMPL-22 joint positions of shape \(T, 22, 3\)"):
        physics.jitter(np.zeros((10, 22)))
    with pytest.raises(ValueError, match="joints: needs at least 3 frames"):
        physics.jitter(np.zeros((2, 22, 3)))
    with pytest.raises(ValueError, match="floor='ground'"):
        physics.foot_skating(_slide(1.0), floor="ground")
    with pytest.raises(ValueError, match="fps=0"):
        physics.floating(_slide(1.0), fps=0)


def _kit_slide(speed_m_s: float, fps: float = 12.5, frames: int = 30) -> np.ndarray:
    """KIT-ML joints (T, 21, 3) in millimetres: feet (14, 15, 19, 20) 20 mm above y = 0, the rest at 1 m."""
    pose = np.zeros((21, 3))
    pose[:, 1] = 1000.0
    pose[[14, 15, 19, 20], 1] = 20.0
    t = np.arange(frames)[:, None]
    return pose[None] + (t * np.array([[speed_m_s * 1000.0 / fps, 0.0, 0.0]]))[:, None, :]


def test_kit_millimetres_are_metres_to_the_metrics() -> None:
    sliding = physics.physics_metrics(_kit_slide(1.0), 12.5, skeleton="kit")
    assert sliding.skating_ratio > 0.8  # 2 cm high counts as contact: the unit was converted
    assert sliding.skating_distance_m == pytest.approx(0.08)
    assert sliding.jitter_m_s2 == pytest.approx(0.0, abs=1e-9)
    planted = physics.mean_physics_metrics([_kit_slide(0.0)], 12.5, skeleton="kit")
    assert planted.skating_ratio == 0.0
    assert planted.floating_m == pytest.approx(0.02)
    lowest = physics.physics_metrics(_kit_slide(0.0), 12.5, skeleton="kit", floor="lowest")
    assert lowest.floating_m == pytest.approx(0.0)  # KIT's feet, not SMPL-22's indices 7, 8, 10, 11
    with pytest.raises(ValueError, match=r"expected \(T, 21, 3\) for skeleton 'kit'"):
        physics.physics_metrics(_slide(1.0), skeleton="kit")
