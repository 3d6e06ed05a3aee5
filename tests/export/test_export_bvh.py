"""BVH writer: strict format, round trip through the project's reader, options and errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mdd_core import rotation
from mdd_core.export.bvh import ROTATION_ORDERS, continuous_euler, format_bvh, write_bvh, write_bvh_from_features
from mdd_core.representation import default_target_joints, features_to_joints
from mdd_core.skeleton import SMPL22_JOINT_NAMES

try:
    from mdd_core.mocap.bvh import bvh_world_positions, read_bvh
except ImportError:  # the reader is another module's job
    read_bvh = None

needs_reader = pytest.mark.skipif(read_bvh is None, reason="mdd_core.mocap.bvh (the BVH reader) is not importable")

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "humanml3d_repr"
CASES = ["01_walk_turn", "02_turn_in_place", "03_jump", "04_sit_down", "05_crouch_arms_away", "06_tall_walk"]


def _global(name: str) -> np.ndarray:
    return np.load(FIXTURES / f"{name}.npz")["global_positions"]


def _read_joints(path: Path, units: str = "cm") -> np.ndarray:
    data = read_bvh(path)
    world = bvh_world_positions(data) / (100.0 if units == "cm" else 1.0)
    return world[:, [data.names.index(n) for n in SMPL22_JOINT_NAMES]]


@needs_reader
@pytest.mark.parametrize("name", CASES)
def test_round_trip_through_reader_is_within_a_millimetre(tmp_path: Path, name: str) -> None:
    joints = _global(name)
    result = write_bvh(tmp_path / "clip.bvh", joints)
    back = _read_joints(result.path)
    err = np.linalg.norm(back - joints, axis=-1)
    assert err.max() < 1e-3, err.max()
    assert result.max_error_m < 1e-4
    assert abs(err.max() - result.max_error_m) < 5e-5  # the reported error is the file's


@needs_reader
def test_round_trip_of_real_humanml3d_clip(tmp_path: Path) -> None:
    joints = np.load(FIXTURES / "upstream_012314.npz")["joints"]
    write_bvh(tmp_path / "real.bvh", joints, units="m")
    assert np.abs(_read_joints(tmp_path / "real.bvh", units="m") - joints).max() < 1e-3


@needs_reader
@pytest.mark.parametrize("order", ROTATION_ORDERS)
def test_every_rotation_order_round_trips(tmp_path: Path, order: str) -> None:
    joints = _global("05_crouch_arms_away")[::8]
    write_bvh(tmp_path / "o.bvh", joints, rotation_order=order)
    text = (tmp_path / "o.bvh").read_text()
    assert f"CHANNELS 3 {order[0]}rotation {order[1]}rotation {order[2]}rotation" in text
    assert np.abs(_read_joints(tmp_path / "o.bvh") - joints).max() < 1e-3


@needs_reader
def test_features_round_trip(tmp_path: Path) -> None:
    features = np.load(FIXTURES / "upstream_012314.npz")["features"]
    write_bvh_from_features(tmp_path / "f.bvh", features)
    assert np.abs(_read_joints(tmp_path / "f.bvh") - features_to_joints(features)).max() < 1e-3


def test_format_is_strict_bvh() -> None:
    joints = _global("02_turn_in_place")
    text, _ = format_bvh(joints, fps=20)
    lines = text.split("\n")
    assert "\r" not in text and text.endswith("\n")
    assert lines[0] == "HIERARCHY" and lines[1] == "ROOT pelvis" and lines[2] == "{"
    motion = lines.index("MOTION")
    assert lines[motion + 1] == f"Frames: {len(joints)}"
    assert lines[motion + 2] == "Frame Time: 0.05000000"
    hierarchy = lines[:motion]
    # indentation with tabs only, no trailing blanks
    assert all(not re.match(r"^ +", ln) and ln == ln.rstrip() for ln in hierarchy)
    names = [ln.split()[1] for ln in hierarchy if ln.strip().startswith(("ROOT", "JOINT"))]
    assert sorted(names) == sorted(SMPL22_JOINT_NAMES) and len(names) == 22
    assert sum(ln.strip() == "End Site" for ln in hierarchy) == 5
    channels = [ln.split() for ln in hierarchy if ln.strip().startswith("CHANNELS")]
    assert " ".join(channels[0]) == "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
    assert all(c[1] == "3" for c in channels[1:]) and len(channels) == 22
    assert sum(ln.count("{") for ln in hierarchy) == sum(ln.count("}") for ln in hierarchy) == 22 + 5
    assert hierarchy[3].strip() == "OFFSET 0.000000 0.000000 0.000000"  # root offset zero: no reader ambiguity
    rows = [ln.split() for ln in lines[motion + 3 :] if ln]
    assert len(rows) == len(joints) and all(len(r) == 6 + 21 * 3 for r in rows)
    assert "nan" not in text.lower() and "inf" not in text.lower()


def test_frame_time_has_enough_digits() -> None:
    text, _ = format_bvh(_global("02_turn_in_place")[:5], fps=30)
    assert "Frame Time: 0.03333333\n" in text


def test_units_scale_offsets_and_positions() -> None:
    joints = _global("03_jump")[:10]
    cm, _ = format_bvh(joints, units="cm")
    m, _ = format_bvh(joints, units="m")

    def numbers(text: str, key: str) -> np.ndarray:
        return np.array([[float(v) for v in ln.split()[1:]] for ln in text.split("\n") if ln.strip().startswith(key)])

    np.testing.assert_allclose(numbers(cm, "OFFSET"), 100 * numbers(m, "OFFSET"), atol=2e-4)
    row_cm = np.array(cm.split("\n")[-2].split(), float)
    row_m = np.array(m.split("\n")[-2].split(), float)
    np.testing.assert_allclose(row_cm[:3], 100 * row_m[:3], atol=2e-4)
    np.testing.assert_allclose(row_cm[3:], row_m[3:], atol=1e-6)  # angles do not scale


def _spin(base: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rot = np.zeros((len(angle), 3, 3))
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1], rot[:, 2, 0], rot[:, 2, 2] = c, s, 1, -s, c
    return np.einsum("tab,jb->tja", rot, base - base[0]) + base[0]


def _motion_rows(text: str) -> np.ndarray:
    lines = text.split("\n")
    return np.array([ln.split() for ln in lines[lines.index("MOTION") + 3 :] if ln], float)


def test_angles_do_not_wrap_over_two_full_spins() -> None:
    joints = _spin(_global("02_turn_in_place")[0], np.linspace(0, 4 * np.pi, 80))  # 9.1° per frame
    text, result = format_bvh(joints, rotation_order="YXZ")  # yaw outermost
    rows = _motion_rows(text)
    assert np.abs(np.diff(rows[:, 3:], axis=0)).max() < 10.0  # no ±360° jump between frames
    assert rows[-1, 3] > 700.0  # the root's yaw keeps counting
    assert result.max_error_m < 1e-6


def test_euler_branch_stays_continuous_through_the_middle_axis() -> None:
    yaw = np.deg2rad(np.arange(0.0, 181.0, 7.0))  # about Y, the middle axis of ZYX, past 90°
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.zeros((len(yaw), 1, 3, 3))
    m[:, 0, 0, 0], m[:, 0, 0, 2], m[:, 0, 1, 1], m[:, 0, 2, 0], m[:, 0, 2, 2] = c, s, 1, -s, c
    angles = continuous_euler(rotation.matrix_to_euler(m, "ZYX", degrees=True))
    np.testing.assert_allclose(angles[:, 0, 1], np.degrees(yaw), atol=1e-6)
    np.testing.assert_allclose(angles[:, 0, [0, 2]], 0.0, atol=1e-6)
    np.testing.assert_allclose(rotation.euler_to_matrix(angles, "ZYX", degrees=True), m, atol=1e-12)


def test_template_rest_is_written_as_given_and_reports_its_error() -> None:
    joints = _global("01_walk_turn")
    _, fitted = format_bvh(joints)
    text, template = format_bvh(joints, rest="template")
    rest = default_target_joints()
    np.testing.assert_allclose(template.rest, rest - rest[0])
    knee = 100 * (rest[4] - rest[1])
    assert f"OFFSET {knee[0]:.6f} {knee[1]:.6f} {knee[2]:.6f}".replace("-0.000000", "0.000000") in text
    assert template.max_error_m > 100 * fitted.max_error_m  # HumanML3D's rest has other hip/collar geometry


def test_write_is_atomic_and_errors_name_the_argument(tmp_path: Path) -> None:
    target = tmp_path / "out" / "clip.bvh"
    with pytest.raises(ValueError, match=r"joints: expected SMPL-22 joint positions of shape \(T, 22, 3\)"):
        write_bvh(target, np.zeros((5, 21, 3)))
    with pytest.raises(ValueError, match="fps=0"):
        write_bvh(target, _global("03_jump"), fps=0)
    with pytest.raises(ValueError, match="units='mm'"):
        write_bvh(target, _global("03_jump"), units="mm")
    with pytest.raises(ValueError, match="rotation_order='ZZY'"):
        write_bvh(target, _global("03_jump"), rotation_order="ZZY")
    with pytest.raises(ValueError, match="rest='tpose'"):
        write_bvh(target, _global("03_jump"), rest="tpose")
    assert not target.exists()
    write_bvh(target, _global("03_jump"))
    assert [p.name for p in target.parent.iterdir()] == ["clip.bvh"]  # no temporary file left
