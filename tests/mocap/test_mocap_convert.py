"""Conversion to SMPL-22 at 20 fps: cross-format agreement on the same takes, rates, windows, axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.mocap.convert import (
    figure_height,
    import_file,
    load_motion,
    move_to_origin,
    resample,
    split_windows,
    to_smpl22,
    window_bounds,
)
from mdd_core.skeleton import SMPL22_JOINT_NAMES, T2M

DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"
CMU = DATA / "cmu"
BANDAI = DATA / "bandai_namco"
J = SMPL22_JOINT_NAMES.index


def joints20(path: Path, **kw) -> np.ndarray:
    motion = load_motion(path, **kw)
    return resample(to_smpl22(motion), motion.fps)


def bone_angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    parents = T2M.parents[1:]
    va, vb = a[:, 1:] - a[:, parents], b[:, 1:] - b[:, parents]
    cos = (va * vb).sum(-1) / np.linalg.norm(va, axis=-1) / np.linalg.norm(vb, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# Same take in two forms, after conversion to SMPL-22 metres at 20 fps. Measured mean per-joint
# distances: MB 1.8 mm, Max 0.35 mm, amc2bvh 3 mm (the cgspeed files lose the thorax length; the
# rig repair approximates it, see rigs.py), Daz 72 mm (a different, fixed 1.6 m figure).
CROSS = [
    ("02_03.amc", "bvh_mb/02_03.bvh", 29, 0.005),
    ("131_01.amc.xz", "bvh_max/131_01.bvh.xz", 166, 0.002),
    ("16_02.amc.xz", "bvh_daz/16_02.bvh.xz", 78, 0.006),
]


@pytest.mark.parametrize(("amc", "bvh", "frames", "bound_m"), CROSS, ids=[c[1] for c in CROSS])
def test_bvh_agrees_with_the_amc_of_the_same_take(amc: str, bvh: str, frames: int, bound_m: float) -> None:
    a, b = joints20(CMU / amc), joints20(CMU / bvh)
    assert a.shape == b.shape == (frames, 22, 3)
    distance = np.linalg.norm(a - b, axis=-1)
    assert distance.mean() < bound_m, distance.mean()
    assert distance.max() < 3 * bound_m


def test_daz_agrees_with_the_amc_of_the_same_take() -> None:
    """Daz files are retargeted to another figure: compare loosely, and bone directions."""
    a, b = joints20(CMU / "02_03.amc"), joints20(CMU / "bvh_daz" / "02_03.bvh")
    assert a.shape == b.shape == (29, 22, 3)
    distance = np.linalg.norm(a - b, axis=-1)
    assert distance.mean() < 0.09, distance.mean()  # measured 72 mm
    relative = np.linalg.norm((a - a[:, :1]) - (b - b[:, :1]), axis=-1)
    assert relative.mean() < 0.07, relative.mean()  # measured 60 mm
    assert bone_angles_deg(a, b).mean() < 16.0  # measured 13.2 degrees


def test_tpose_frame_dropped_only_where_the_rig_has_one() -> None:
    amc = load_motion(CMU / "02_03.amc")
    mb, daz = load_motion(CMU / "bvh_mb" / "02_03.bvh"), load_motion(CMU / "bvh_daz" / "02_03.bvh")
    assert amc.num_frames == mb.num_frames == daz.num_frames == 173  # the BVH files have 174 rows
    assert mb.dropped_tpose and daz.dropped_tpose and not amc.dropped_tpose
    mx = load_motion(CMU / "bvh_max" / "131_01.bvh.xz")
    assert mx.num_frames == load_motion(CMU / "131_01.amc.xz").num_frames == 994 and not mx.dropped_tpose
    kept = load_motion(CMU / "bvh_mb" / "02_03.bvh", drop_tpose=False)
    assert kept.num_frames == 174


def test_60_fps_take_is_strided_by_3() -> None:
    motion = load_motion(CMU / "93_06.amc")
    assert (motion.fps, motion.fps_source, motion.num_frames) == (60.0, "table", 402)
    full = to_smpl22(motion)
    low = resample(full, motion.fps)
    assert low.shape == (134, 22, 3)  # HumanML3D's largest end_frame for 93_06 is 134 = ceil(402 / 3)
    np.testing.assert_array_equal(low, full[::3])
    taken = import_file(CMU / "93_06.amc")
    assert taken.joints.shape == (134, 22, 3) and taken.windows == [(0, 134)]
    wrong = import_file(CMU / "93_06.amc", fps=120)  # what the BVH header would claim
    assert wrong.joints.shape == (67, 22, 3)


def test_fps_sources() -> None:
    mb = CMU / "bvh_mb" / "02_03.bvh"
    assert load_motion(mb).fps_source == "table"
    assert (load_motion(mb, fps=60).fps, load_motion(mb, fps=60).fps_source) == (60.0, "argument")
    assert load_motion(mb, fps_table={}).fps_source == "header"
    bandai = load_motion(BANDAI / "dataset-1_dash_normal_001.bvh")
    assert (bandai.fps, bandai.fps_source) == (30.0, "header")
    from mdd_core.errors import MotionFormatError

    with pytest.raises(MotionFormatError, match=r"02_03.amc: the frame rate is unknown"):
        load_motion(CMU / "02_03.amc", fps_table={})


def test_resample_modes() -> None:
    x = np.arange(10, dtype=np.float64).reshape(10, 1, 1) * np.ones((1, 2, 3))
    np.testing.assert_array_equal(resample(x, 120), x[::6])
    lin = resample(x, 30)  # 20 fps from 30: source times 0, 1.5, 3, ... up to frame 9
    np.testing.assert_allclose(lin[:, 0, 0], [0, 1.5, 3, 4.5, 6, 7.5, 9])
    with pytest.raises(ValueError, match="not a whole multiple"):
        resample(x, 30, mode="stride")
    np.testing.assert_allclose(resample(x, 60, mode="linear"), x[::3])
    with pytest.raises(ValueError, match="mode='cubic'"):
        resample(x, 60, mode="cubic")


def test_bandai_30_fps_linear() -> None:
    motion = load_motion(BANDAI / "dataset-2_raise-up-both-hands_normal_001.bvh")
    full = to_smpl22(motion)
    low = resample(full, motion.fps)
    assert len(low) == (len(full) - 1) * 2 // 3 + 1
    np.testing.assert_allclose(low[2], full[3])
    np.testing.assert_allclose(low[1], 0.5 * (full[1] + full[2]))


def test_windows() -> None:
    assert window_bounds(39) == []
    assert window_bounds(40) == [(0, 40)]
    assert window_bounds(196) == [(0, 196)]
    assert window_bounds(200) == [(0, 100), (100, 200)]
    assert window_bounds(500) == [(0, 167), (167, 333), (333, 500)]
    assert window_bounds(500, placement="consecutive") == [(0, 196), (196, 392), (392, 500)]
    assert window_bounds(420, placement="consecutive") == [(0, 196), (196, 392)]  # 28-frame rest dropped
    for n in range(40, 1200, 7):
        bounds = window_bounds(n)
        assert bounds[0][0] == 0 and bounds[-1][1] == n
        assert all(40 <= e - s <= 196 for s, e in bounds)
        assert all(a[1] == b[0] for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    x = np.zeros((450, 22, 3))
    assert [len(w) for w in split_windows(x)] == [150, 150, 150]
    with pytest.raises(ValueError):
        window_bounds(100, max_len=30, min_len=40)


# foreign/ holds files that need import options by design (tests/mocap/test_mocap_foreign.py)
TAKES = sorted(p for p in DATA.rglob("*") if p.name.endswith((".bvh", ".bvh.xz", ".amc", ".amc.xz"))
               and "foreign" not in p.relative_to(DATA).parts)


def anatomical_forward(joints: np.ndarray) -> np.ndarray:
    """Horizontal forward per frame from anatomy, not from the left/right labels.

    The toe directions (ankle -> toe base) plus the way the knees stick out of the hip-ankle
    lines, both legs.
    """

    def unit(v: np.ndarray) -> np.ndarray:
        return v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-12)

    forward = np.zeros_like(joints[:, 0])
    for side in ("L", "R"):
        hip, knee, ankle, toe = (joints[:, J(f"{side}_{n}")] for n in ("hip", "knee", "ankle", "foot"))
        forward += unit(toe - ankle) + unit(knee - 0.5 * (hip + ankle))
    forward[:, 1] = 0.0
    return forward


def left_is_left(joints: np.ndarray) -> np.ndarray:
    """Per frame: +1 where the labelled left side is at up x forward (a right-handed, unmirrored person)."""
    left = (joints[:, J("L_hip")] - joints[:, J("R_hip")]) + (joints[:, J("L_shoulder")] - joints[:, J("R_shoulder")])
    return np.sign(np.einsum("tc,tc->t", np.cross([0.0, 1.0, 0.0], anatomical_forward(joints)), left))


@pytest.mark.parametrize("path", TAKES, ids=lambda p: p.name)
def test_people_are_not_mirrored(path: Path) -> None:
    """Left = up x forward; equivalently, turned to face +Z, the left hip has the larger x."""
    joints = to_smpl22(load_motion(path))
    assert left_is_left(joints).mean() > 0.9
    f = anatomical_forward(joints)[0]
    f /= np.linalg.norm(f)
    angle = np.arctan2(f[0], f[2])
    c, s = np.cos(-angle), np.sin(-angle)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    assert np.allclose((turn @ f)[[0, 2]], [0, 1], atol=1e-9)
    faced = joints[0] @ turn.T
    assert faced[J("L_hip"), 0] > faced[J("R_hip"), 0]


def test_the_handedness_check_sees_a_mirror() -> None:
    joints = to_smpl22(load_motion(CMU / "02_03.amc"))
    mirrored = joints * np.array([-1.0, 1.0, 1.0])
    assert left_is_left(mirrored).mean() < -0.9


@pytest.mark.parametrize("path", TAKES, ids=lambda p: p.name)
def test_metres_y_up(path: Path) -> None:
    joints = to_smpl22(load_motion(path))
    assert 1.4 <= figure_height(joints[0]) <= 2.1
    assert np.all(joints[:, J("head"), 1] - joints[:, J("pelvis"), 1] > 0.2)
    above = joints[:, J("head"), 1] > joints[:, J("L_ankle"), 1]
    assert above.mean() > 0.95


def test_move_to_origin() -> None:
    joints = to_smpl22(load_motion(CMU / "02_03.amc"))
    moved = move_to_origin(joints)
    np.testing.assert_allclose(moved[0, 0, [0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(moved[..., 1], joints[..., 1])
    np.testing.assert_allclose(moved - moved[:, :1], joints - joints[:, :1], atol=1e-12)
