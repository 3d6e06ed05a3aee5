"""Rotations from joint positions: exact positions, true twist where it is observable, no flips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core import rotation
from mdd_core.export import joint_rotations as jr

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "humanml3d_repr"
CLIPS = ["01_walk_turn", "03_jump", "05_crouch_arms_away"]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle of the rotation a^T b (..., 3, 3), degrees."""
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _world(local: np.ndarray) -> np.ndarray:
    world = local.copy()
    for j in range(1, jr.NUM_JOINTS):
        world[:, j] = world[:, jr.PARENTS[j]] @ local[:, j]
    return world


def _random_rotation(rng: np.random.Generator, n: int, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.deg2rad(rng.uniform(0, max_deg, size=(n, 1)))
    return rotation.quaternion_to_matrix(rotation.axis_angle_to_quaternion(axis * angle))


def _hinge(axis: np.ndarray, degrees: np.ndarray) -> np.ndarray:
    return rotation.quaternion_to_matrix(rotation.axis_angle_to_quaternion(axis * np.deg2rad(degrees)[:, None]))


def _synthetic_motion(rest: np.ndarray, bend_deg: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Joints and true world rotations of a skeleton whose knees and elbows are pure hinges."""
    rng = np.random.default_rng(seed)
    n = len(bend_deg)
    local = np.broadcast_to(np.eye(3), (n, jr.NUM_JOINTS, 3, 3)).copy()
    local[:, jr.PELVIS] = _random_rotation(rng, n, 180.0)
    for j in (jr.SPINE1, jr.SPINE2, jr.SPINE3, jr.NECK, jr.L_COLLAR, jr.R_COLLAR, jr.L_ANKLE, jr.R_ANKLE):
        local[:, j] = _random_rotation(rng, n, 15.0)
    for j in (jr.L_HIP, jr.R_HIP, jr.L_SHOULDER, jr.R_SHOULDER):
        local[:, j] = _random_rotation(rng, n, 40.0)
    for root, (child, _, kind) in jr.HINGE_ROOTS.items():
        local[:, child] = _hinge(jr._rest_hinge_axis(rest, root, kind), bend_deg)
    root_pos = rng.normal(size=(n, 3))
    return jr.forward_kinematics(local, root_pos, rest), _world(local)


@pytest.mark.parametrize("name", CLIPS)
def test_fitted_rest_reproduces_fixture_positions(name: str) -> None:
    joints = np.load(FIXTURES / f"{name}.npz")["global_positions"].astype(np.float64)
    rest = jr.fit_rest_pose(joints)
    world = jr.global_rotations(joints, rest)
    np.testing.assert_allclose(np.swapaxes(world, -1, -2) @ world, np.broadcast_to(np.eye(3), world.shape), atol=1e-12)
    assert np.all(np.linalg.det(world) > 0.999)
    back = jr.forward_kinematics(jr.local_rotations(world), joints[:, 0], rest)
    assert np.abs(back - joints).max() < 1e-5  # metres


def test_fitted_rest_is_a_t_pose() -> None:
    joints = np.load(FIXTURES / "01_walk_turn.npz")["global_positions"]
    rest = jr.fit_rest_pose(joints)
    up = np.array([0.0, 1.0, 0.0])
    for parent, child in [(jr.PELVIS, jr.SPINE1), (jr.SPINE1, jr.SPINE2), (jr.SPINE3, jr.NECK), (jr.NECK, jr.HEAD)]:
        np.testing.assert_allclose(jr._unit(rest[child] - rest[parent]), up, atol=1e-9)
    np.testing.assert_allclose(jr._unit(rest[jr.L_ANKLE] - rest[jr.L_KNEE]), -up, atol=1e-12)
    np.testing.assert_allclose(jr._unit(rest[jr.L_ELBOW] - rest[jr.L_SHOULDER]), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(jr._unit(rest[jr.R_WRIST] - rest[jr.R_ELBOW]), [-1, 0, 0], atol=1e-12)
    lengths = jr.bone_lengths(joints.astype(np.float64))
    np.testing.assert_allclose(np.linalg.norm(rest[1:] - rest[jr.PARENTS[1:]], axis=-1), lengths[1:], rtol=1e-5)


def test_hinged_limbs_get_their_true_twist() -> None:
    joints0 = np.load(FIXTURES / "01_walk_turn.npz")["global_positions"]
    rest = jr.fit_rest_pose(joints0)
    bend = np.random.default_rng(1).uniform(25.0, 110.0, size=40)
    joints, true_world = _synthetic_motion(rest, bend)
    world = jr.global_rotations(joints, rest)
    for j in (jr.PELVIS, jr.SPINE3, jr.L_HIP, jr.R_HIP, jr.L_KNEE, jr.R_KNEE,
              jr.L_SHOULDER, jr.R_SHOULDER, jr.L_ELBOW, jr.R_ELBOW):  # fmt: skip
        err = _angle_deg(world[:, j], true_world[:, j]).max()
        assert err < 1e-4, (jr.T2M.joint_names[j], err)
    back = jr.forward_kinematics(jr.local_rotations(world), joints[:, 0], rest)
    assert np.abs(back - joints).max() < 1e-9


def test_straightening_limb_keeps_rotations_continuous() -> None:
    """Through a straight knee/elbow the twist is unobservable: the blend must not flip."""
    joints0 = np.load(FIXTURES / "01_walk_turn.npz")["global_positions"]
    rest = jr.fit_rest_pose(joints0)
    t = np.linspace(0.0, 1.0, 200)
    bend = 45.0 * np.abs(np.cos(2 * np.pi * t))  # 45° -> 0° -> 45° -> 0° -> 45°
    n = len(t)
    local = np.broadcast_to(np.eye(3), (n, jr.NUM_JOINTS, 3, 3)).copy()
    swing_axis = np.array([1.0, 0.0, 0.3]) / np.linalg.norm([1.0, 0.0, 0.3])
    for root, (child, _, kind) in jr.HINGE_ROOTS.items():
        local[:, root] = _hinge(swing_axis, 30.0 * np.sin(2 * np.pi * t))
        local[:, child] = _hinge(jr._rest_hinge_axis(rest, root, kind), bend)
    joints = jr.forward_kinematics(local, np.zeros((n, 3)), rest)
    world = jr.global_rotations(joints, rest)
    step = _angle_deg(world[1:], world[:-1])  # per-frame change of every joint
    assert step.max() < 5.0


def test_swing_handles_opposite_and_equal_directions() -> None:
    a = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 2.0, 3.0]])
    b = np.array([[0.0, -1.0, 0.0], [0.0, 2.0, 0.0], [-3.0, 1.0, 0.5]])
    r = jr.swing(a, b)
    np.testing.assert_allclose(np.einsum("nab,nb->na", r, jr._unit(a)), jr._unit(b), atol=1e-12)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(r[1], np.eye(3), atol=1e-12)


def test_bad_joints_are_refused() -> None:
    with pytest.raises(ValueError, match=r"joints: expected SMPL-22 joint positions of shape \(T, 22, 3\)"):
        jr.fit_rest_pose(np.zeros((10, 21, 3)))
    bad = np.zeros((3, 22, 3))
    bad[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match="joints: expected finite numbers"):
        jr.global_rotations(bad, np.zeros((22, 3)))
