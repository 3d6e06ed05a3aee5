"""The bpy-free pose math: exact joints, twist against ground truth, helpers."""

from __future__ import annotations

import numpy as np
import pytest
from addon_helpers import CASES, fixture_motion

from blender_addon import posemath as pm
from mdd_core.representation import default_target_joints


def _bone_rot(heads: np.ndarray) -> np.ndarray:
    """Some rest orientation per bone with Y along the bone (the solver must not depend on roll)."""
    rng = np.random.default_rng(3)
    rots = np.zeros((22, 3, 3))
    for j in range(22):
        c = pm.PRIMARY_CHILD[j]
        tail = heads[c] if c >= 0 else pm.to_blender(pm.leaf_tail(pm.from_blender(heads), j))
        f = pm.frame_from(tail - heads[j], rng.normal(size=3))  # columns: bone, x, z'
        rots[j] = np.stack([f[:, 1], f[:, 0], -f[:, 2]], axis=-1)  # (x, y = bone, z), right-handed
    return rots


def _rest(rest_y: np.ndarray) -> pm.RestPose:
    heads = pm.to_blender(rest_y)
    return pm.RestPose(heads, _bone_rot(heads))


def _fk_error(joints_y: np.ndarray, rest: pm.RestPose, with_locations: bool) -> np.ndarray:
    p = pm.to_blender(joints_y)
    ch = pm.solve_pose(p, rest)
    locs = ch.locations if with_locations else np.where(np.arange(22)[:, None] == 0, ch.locations, 0.0)
    return np.linalg.norm(pm.forward_kinematics(rest, ch.quaternions, locs) - p, axis=-1)


@pytest.mark.parametrize("case", CASES + ("upstream_012314",))
def test_fitted_rig_reproduces_joints_with_rotations_only(case):
    joints = fixture_motion(case)
    rest = _rest(pm.fit_rest_joints(joints))
    assert _fk_error(joints, rest, with_locations=False).max() < 1e-5  # 0.01 mm


def test_template_rig_needs_locations_on_hips_and_collars_then_is_exact():
    joints = fixture_motion("01_walk_turn")
    rest = _rest(pm.tpose_rest_joints(pm.bone_lengths(default_target_joints())))
    ch = pm.solve_pose(pm.to_blender(joints), rest)
    assert {pm.JOINT_NAMES[j] for j in np.flatnonzero(ch.residual > 1e-4)} == {"L_hip", "R_hip", "L_collar", "R_collar"}
    assert _fk_error(joints, rest, with_locations=False).max() > 0.05
    assert _fk_error(joints, rest, with_locations=True).max() < 1e-9


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    half = np.asarray(angle)[..., None] / 2
    return pm.quat_to_matrix(np.concatenate([np.cos(half), np.sin(half) * pm.frame_from(axis, axis + 1)[..., 0]], -1))


def _random_rot(rng: np.random.Generator, n: int, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    return _axis_angle(axis / np.linalg.norm(axis, axis=-1, keepdims=True), np.radians(rng.uniform(0, max_deg, n)))


def test_twist_of_hips_shoulders_and_hinges_matches_ground_truth():
    """Synthetic FK: random 3-DOF pelvis/spine/hips/shoulders (with twist), hinge knees/elbows bent >= 25°."""
    rng = np.random.default_rng(0)
    n = 200
    rest = _rest(pm.tpose_rest_joints(pm.bone_lengths(default_target_joints())))
    r = rest.heads
    g = np.zeros((n, 22, 3, 3))
    for j in range(22):
        gp = g[:, pm.PARENTS[j]] if pm.PARENTS[j] >= 0 else np.eye(3)
        if j in (pm.L_KNEE, pm.R_KNEE, pm.L_ELBOW, pm.R_ELBOW):
            upper = pm.PARENTS[j]
            flex = -1.0 if j in (pm.L_KNEE, pm.R_KNEE) else 1.0
            h0 = pm._rest_hinge(rest, upper, j, pm.PRIMARY_CHILD[j], flex)
            local = _axis_angle(np.broadcast_to(h0, (n, 3)), np.radians(rng.uniform(25, 120, n)))
            g[:, j] = gp @ local
        elif j in pm.LEAVES or j in (pm.L_ANKLE, pm.R_ANKLE, pm.NECK, pm.L_COLLAR, pm.R_COLLAR):
            g[:, j] = gp  # the solver's choice for bones whose twist positions cannot show
        else:
            g[:, j] = gp @ _random_rot(rng, n, 60.0)
    p = np.zeros((n, 22, 3))
    p[:, 0] = r[0] + rng.normal(size=(n, 3)) * 0.1
    for j in range(1, 22):
        par = pm.PARENTS[j]
        p[:, j] = p[:, par] + np.einsum("nik,k->ni", g[:, par], r[j] - r[par])
    solved = pm.solve_rotations(p, rest)
    for j in (
        pm.PELVIS,
        pm.SPINE3,
        pm.L_HIP,
        pm.R_HIP,
        pm.L_SHOULDER,
        pm.R_SHOULDER,
        pm.L_KNEE,
        pm.R_KNEE,
        pm.L_ELBOW,
        pm.R_ELBOW,
    ):
        err = np.abs(solved[:, j] - g[:, j]).max()
        assert err < 1e-6, (pm.JOINT_NAMES[j], err)


def test_straight_limb_falls_back_to_no_twist_continuously():
    rest = _rest(pm.tpose_rest_joints(pm.bone_lengths(default_target_joints())))
    p = np.broadcast_to(rest.heads, (3, 22, 3)).copy()
    g = pm.solve_rotations(p, rest)
    assert np.allclose(g, np.eye(3), atol=1e-9)  # the rest pose solves to identity everywhere


def test_rotation_helpers():
    rng = np.random.default_rng(1)
    half_turns = _axis_angle(np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]), np.full(4, np.pi))
    m = np.concatenate([_random_rot(rng, 50, 179.0), half_turns])  # every branch of Shepperd's method
    q = pm.matrix_to_quat(m)
    assert np.allclose(pm.quat_to_matrix(q), m, atol=1e-12) and np.all(q[:, 0] >= 0)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    s = pm.swing(a, b)
    assert np.allclose(np.einsum("nij,nj->ni", s, a / np.linalg.norm(a, axis=-1, keepdims=True)),
                       b / np.linalg.norm(b, axis=-1, keepdims=True), atol=1e-12)  # fmt: skip
    assert np.allclose(pm.swing(a, -a) @ (a / np.linalg.norm(a, axis=-1, keepdims=True))[..., None],
                       -(a / np.linalg.norm(a, axis=-1, keepdims=True))[..., None], atol=1e-9)  # fmt: skip
    qs = np.stack([q[0], -q[0], q[0]])
    assert np.all(np.sum(pm.continuous_quats(qs)[1:] * pm.continuous_quats(qs)[:-1], -1) > 0)
    p = rng.normal(size=(4, 3))
    assert np.allclose(pm.from_blender(pm.to_blender(p)), p)
    assert np.allclose(pm.to_blender([0.0, 1.0, 0.0]), [0, 0, 1]) and np.allclose(
        pm.to_blender([0, 0, 1.0]), [0, -1, 0]
    )


def test_linear_handles_point_a_third_to_the_neighbours():
    frames = np.arange(1, 5, dtype=float)
    left, right = pm.linear_handles(frames, np.array([0.0, 3.0, 3.0, 0.0]))
    assert np.allclose(right[0], [1 + 1 / 3, 1.0]) and np.allclose(left[1], [2 - 1 / 3, 2.0])
    assert np.allclose(left[0], [1 - 1 / 3, -1.0])  # mirrored neighbour at the ends


def test_fit_rest_and_in_place():
    joints = fixture_motion("04_sit_down")
    rest = pm.fit_rest_joints(joints)
    assert np.allclose(pm.bone_lengths(rest)[1:], np.median(pm.bone_lengths(joints), 0)[1:])
    assert rest[:, 1].min() == 0.0 and rest[pm.L_HIP, 0] > 0 > rest[pm.R_HIP, 0]
    ip = pm.in_place(joints)
    assert np.allclose(ip[:, 0, [0, 2]], 0) and np.allclose(ip[:, :, 1], joints[:, :, 1])


def test_check_joints_names_the_problem():
    with pytest.raises(ValueError, match=r"motion: expected shape"):
        pm.check_joints(np.zeros((5, 21, 3)), name="motion")
    bad = np.zeros((2, 22, 3))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        pm.check_joints(bad)
    assert pm.check_joints(np.zeros((4, 22, 3))).shape == (1, 4, 22, 3)
