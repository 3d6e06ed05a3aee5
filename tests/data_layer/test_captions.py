"""Captions from CMU descriptions and from the motion itself."""

from __future__ import annotations

import numpy as np
import pytest

from mdd_core.data.captions import describe_motion, normalise_cmu_description, swap_left_right


@pytest.mark.parametrize(
    ("description", "expected"),
    [
        ("walk", "a person walks."),
        ("run/jog", "a person runs or jogs."),
        ("playground - climb, sit, dangle legs", "a person climbs, sits and dangles legs on a playground."),
        ("soccer - kick ball", "a person kicks ball while playing soccer."),
        ("elephant (human subject)", "a person moves like an elephant."),
        ("JumpForward", "a person jumps forward."),
        ("synchronized walk (2 subjects - subject B)", "a person performs synchronized walk."),
        ("Unknown", None),
        ("clean", None),
    ],
)
def test_normalise_cmu_description(description: str, expected: str | None) -> None:
    assert normalise_cmu_description(description) == expected


def test_swap_left_right_keeps_case_and_other_words() -> None:
    assert swap_left_right("Left hand up, then the right leg") == "Right hand up, then the left leg"
    assert swap_left_right("turns clockwise") == "turns counterclockwise"
    assert swap_left_right("a person leftover") == "a person leftover"


def _standing_person(frames: int) -> np.ndarray:
    """A crude rest pose facing +Z with its left side at +X (HumanML3D's convention)."""
    pose = np.zeros((22, 3))
    pose[:, 1] = 0.9
    pose[1] = (0.1, 0.9, 0)  # L_hip
    pose[2] = (-0.1, 0.9, 0)  # R_hip
    pose[16] = (0.2, 1.4, 0)  # L_shoulder
    pose[17] = (-0.2, 1.4, 0)  # R_shoulder
    pose[15] = (0, 1.6, 0)  # head
    pose[20] = (0.25, 0.9, 0)  # L_wrist
    pose[21] = (-0.25, 0.9, 0)  # R_wrist
    for j in (7, 8, 10, 11):  # ankles and feet on the floor
        pose[j] = (0.1 if j in (7, 10) else -0.1, 0.05, 0.1 if j > 9 else 0)
    return np.repeat(pose[None], frames, axis=0)


def _yaw(joints: np.ndarray, radians: np.ndarray) -> np.ndarray:
    c, s = np.cos(radians)[:, None], np.sin(radians)[:, None]
    x, z = joints[..., 0], joints[..., 2]
    out = joints.copy()
    out[..., 0] = c * x + s * z
    out[..., 2] = -s * x + c * z
    return out


def test_describe_motion_speed_direction_and_turn() -> None:
    frames = 100
    standing = _standing_person(frames)
    assert describe_motion(standing)[0] == "a person stands in place."

    walk = standing.copy()
    walk[..., 2] += np.linspace(0, 6.0, frames)[:, None]  # 6 m in 4.95 s: 1.2 m/s along +Z (forward)
    assert describe_motion(walk)[0] == "a person walks forward."
    back = standing.copy()
    back[..., 2] -= np.linspace(0, 6.0, frames)[:, None]
    assert describe_motion(back)[0] == "a person walks backward."
    side = standing.copy()
    side[..., 0] += np.linspace(0, 6.0, frames)[:, None]  # toward +X = the person's left
    assert describe_motion(side)[0] == "a person walks sideways to the left."

    # Turning toward +X (the person's left) by 90 degrees while standing.
    turn = _yaw(standing, np.linspace(0, np.pi / 2, frames))
    assert describe_motion(turn)[0] == "a person stands in place and turns left."
    assert "turns right" in describe_motion(_yaw(standing, np.linspace(0, -np.pi / 2, frames)))[0]


def test_describe_motion_jump_crouch_and_arm() -> None:
    frames = 60
    base = _standing_person(frames)
    jump = base.copy()
    jump[25:35, :, 1] += 0.3
    assert "jumps" in describe_motion(jump)[0]
    crouch = base.copy()
    crouch[20:40, [0, 1, 2], 1] = 0.4
    assert "crouches down" in describe_motion(crouch)[0]
    wave = base.copy()
    wave[20:30, 21, 1] = 1.8
    assert "raises the right arm above the head" in describe_motion(wave)[0]


def test_describe_motion_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="joints"):
        describe_motion(np.zeros((10, 21, 3)))
