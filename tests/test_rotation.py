"""Rotation helpers: identities between quaternions, matrices, 6-D and Euler angles, checked against scipy."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mdd_core import rotation as rot

TAIT_BRYAN = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q


def scipy_quat(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])  # scipy is scalar-last


def test_quaternion_to_matrix_matches_scipy_and_qrot():
    q = random_quats(64)
    m = rot.quaternion_to_matrix(q)
    np.testing.assert_allclose(m, scipy_quat(q).as_matrix(), atol=1e-12)
    v = np.random.default_rng(1).normal(size=(64, 3))
    np.testing.assert_allclose(rot.qrot(q, v), (m @ v[..., None])[..., 0], atol=1e-12)
    # Non-unit quaternions give the same rotation (the matrix normalises).
    np.testing.assert_allclose(rot.quaternion_to_matrix(3.0 * q), m, atol=1e-12)


def test_qmul_is_composition_and_qinv_inverts():
    q, r = random_quats(32, 2), random_quats(32, 3)
    np.testing.assert_allclose(
        rot.quaternion_to_matrix(rot.qmul(q, r)), rot.quaternion_to_matrix(q) @ rot.quaternion_to_matrix(r), atol=1e-12
    )
    identity = rot.qmul(q, rot.qinv(q))
    np.testing.assert_allclose(identity, np.tile([1.0, 0, 0, 0], (32, 1)), atol=1e-12)
    # Broadcasting: one quaternion against many.
    np.testing.assert_allclose(rot.qmul(q[:1], r), rot.qmul(np.repeat(q[:1], 32, 0), r), atol=0)


def test_matrix_to_quaternion_round_trip_including_half_turns():
    q = random_quats(200, 4)
    q[0] = [0.0, 1.0, 0.0, 0.0]  # 180° about x
    q[1] = [1e-9, 0.0, np.sqrt(0.5), np.sqrt(0.5)]  # almost 180° about (0, 1, 1)
    q[2] = [1.0, 0.0, 0.0, 0.0]
    back = rot.matrix_to_quaternion(rot.quaternion_to_matrix(q))
    assert np.all(back[:, 0] >= 0)
    canonical = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(back, canonical, atol=1e-9)


def test_cont6d_layout_is_first_two_columns_and_round_trips():
    q = random_quats(50, 5)
    m = rot.quaternion_to_matrix(q)
    d6 = rot.quaternion_to_cont6d(q)
    np.testing.assert_array_equal(d6, np.concatenate([m[..., :, 0], m[..., :, 1]], -1))
    np.testing.assert_allclose(rot.cont6d_to_matrix(d6), m, atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_cont6d(m), d6, atol=0)
    # Gram-Schmidt turns any non-degenerate 6-D vector into a rotation.
    noisy = rot.cont6d_to_matrix(d6 * 2.0 + np.random.default_rng(6).normal(scale=0.1, size=d6.shape))
    np.testing.assert_allclose(noisy @ np.swapaxes(noisy, -1, -2), np.broadcast_to(np.eye(3), noisy.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(noisy), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.cont6d_to_quaternion(d6), np.where(q[:, :1] < 0, -q, q), atol=1e-9)


def test_qbetween_rotates_first_direction_onto_second():
    rng = np.random.default_rng(7)
    u, v = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    q = rot.qbetween(u, v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    moved = rot.qrot(q, u / np.linalg.norm(u, axis=-1, keepdims=True))
    np.testing.assert_allclose(moved, v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-12)
    # Shortest arc: the rotation axis is perpendicular to both.
    np.testing.assert_allclose((q[:, 1:] * u).sum(-1), 0.0, atol=1e-12)


@pytest.mark.parametrize("order", TAIT_BRYAN + [o.lower() for o in TAIT_BRYAN])
def test_euler_orders_match_scipy(order):
    angles = np.random.default_rng(8).uniform(-np.pi, np.pi, size=(40, 3))
    angles[:, 1] /= 2.0  # keep the middle angle in scipy's canonical range
    expected = Rotation.from_euler(order, angles)
    q = rot.euler_to_quaternion(angles, order)
    np.testing.assert_allclose(rot.quaternion_to_matrix(q), expected.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.euler_to_matrix(angles, order), expected.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_to_euler(q, order), expected.as_euler(order), atol=1e-9)
    np.testing.assert_allclose(rot.quaternion_to_euler(q, order), angles, atol=1e-9)
    deg = rot.euler_to_quaternion(np.rad2deg(angles), order, degrees=True)
    np.testing.assert_allclose(deg, q, atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_to_euler(q, order, degrees=True), np.rad2deg(angles), atol=1e-7)


@pytest.mark.parametrize("order", ["ZXY", "zyx", "XYZ"])
def test_euler_gimbal_lock_reconstructs_the_rotation(order):
    angles = np.array([[0.3, np.pi / 2, -0.4], [1.1, -np.pi / 2, 0.7]])
    m = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(m, order)
    np.testing.assert_allclose(rot.euler_to_matrix(back, order), m, atol=1e-7)


@pytest.mark.parametrize("order", ["XYX", "ZXz", "XY", "ABC", 3])
def test_euler_rejects_unsupported_orders(order):
    with pytest.raises(ValueError, match="order="):
        rot.euler_to_quaternion(np.zeros(3), order)


def test_axis_angle_matches_scipy():
    rv = np.random.default_rng(9).normal(size=(30, 3))
    rv[0] = 0.0
    q = rot.axis_angle_to_quaternion(rv)
    np.testing.assert_allclose(rot.quaternion_to_matrix(q), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)


def test_numpy_keeps_float32_and_promotes_integers():
    q32 = random_quats(4).astype(np.float32)
    assert rot.qmul(q32, q32).dtype == np.float32
    assert rot.qrot(q32, np.ones((4, 3), np.float32)).dtype == np.float32
    assert rot.quaternion_to_cont6d(q32).dtype == np.float32
    assert rot.qbetween(np.array([1, 0, 0]), np.array([0, 1, 0])).dtype == np.float64


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="v: expected shape"):
        rot.qrot(np.zeros((2, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="m: expected shape"):
        rot.matrix_to_quaternion(np.zeros((2, 3)))


def test_torch_variants_equal_numpy_and_have_gradients():
    q, r = random_quats(16, 10), random_quats(16, 11)
    v = np.random.default_rng(12).normal(size=(16, 3))
    t = torch.from_numpy
    np.testing.assert_allclose(rot.qmul_torch(t(q), t(r)).numpy(), rot.qmul(q, r), atol=1e-12)
    np.testing.assert_allclose(rot.qrot_torch(t(q), t(v)).numpy(), rot.qrot(q, v), atol=1e-12)
    np.testing.assert_allclose(rot.qinv_torch(t(q)).numpy(), rot.qinv(q), atol=0)
    np.testing.assert_allclose(rot.qnormalize_torch(t(3 * q)).numpy(), q, atol=1e-12)
    np.testing.assert_allclose(
        rot.qbetween_torch(t(v), t(v[::-1].copy())).numpy(), rot.qbetween(v, v[::-1]), atol=1e-12
    )
    np.testing.assert_allclose(rot.quaternion_to_matrix_torch(t(q)).numpy(), rot.quaternion_to_matrix(q), atol=1e-12)
    d6 = rot.quaternion_to_cont6d(q)
    np.testing.assert_allclose(rot.quaternion_to_cont6d_torch(t(q)).numpy(), d6, atol=1e-12)
    np.testing.assert_allclose(rot.cont6d_to_matrix_torch(t(d6)).numpy(), rot.cont6d_to_matrix(d6), atol=1e-12)
    m = rot.quaternion_to_matrix(q)
    np.testing.assert_allclose(rot.matrix_to_cont6d_torch(t(m)).numpy(), d6, atol=0)

    x = t(d6 + 0.05).requires_grad_(True)
    rot.cont6d_to_matrix_torch(x).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
