"""Inverse and forward kinematics over a :class:`~mdd_core.skeleton.SkeletonDef`'s chains.

Semantics are HumanML3D's ``common/skeleton.py`` (REFERENCE §1.3, Appendix A.6-A.8):

* local rotations are stored at the *child* joint of each bone, computed with
  ``qbetween`` from the raw offset direction, so they have no twist;
* every chain starts again from the root rotation, including the arm chains that start at
  spine3 (HumanML3D issue #119);
* the root rotation maps the body's facing direction onto +Z, from the across vector
  ``(J[l_hip] - J[r_hip]) + (J[r_sdr] - J[l_sdr])`` (the hip term's sign is the reference's
  unpacking quirk), optionally Gaussian-smoothed over time, and frame 0's root rotation
  is forced to identity.

Everything is vectorised over frames; loops run over chains and joints only. Rotations are
computed in float32, as the reference does (its numpy helpers cast to float32 torch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d

from mdd_core import rotation as rot
from mdd_core.skeleton import SkeletonDef

if TYPE_CHECKING:
    import torch

FORWARD_SMOOTH_SIGMA = 20.0  # frames; HumanML3D's smooth_forward=True


def root_facing_rotation(joints: np.ndarray, skeleton: SkeletonDef, smooth_forward: bool) -> np.ndarray:
    """Per-frame root quaternions ``(T, 4)`` float32 that turn the facing direction to +Z.

    ``joints`` is ``(T, J, 3)``. Frame 0 is forced to the identity (as the reference).
    """
    # face_joint_indx is (r_hip, l_hip, r_sdr, l_sdr); the reference unpacks it as
    # (l_hip, r_hip, r_sdr, l_sdr), so the hip term points from R_hip to L_hip.
    a, b, sdr_r, sdr_l = skeleton.face_joint_indx
    across = (joints[:, b] - joints[:, a]) + (joints[:, sdr_r] - joints[:, sdr_l])
    across = across / np.sqrt((across**2).sum(axis=-1))[:, None]
    # Y × across, promoted to float64 as numpy's cross with an integer Y axis is.
    forward = np.cross(np.array([[0, 1, 0]]), across, axis=-1)
    if smooth_forward:
        forward = gaussian_filter1d(forward, FORWARD_SMOOTH_SIGMA, axis=0, mode="nearest")
    forward = forward / np.sqrt((forward**2).sum(axis=-1))[..., None]
    target = np.zeros_like(forward, dtype=np.float32)
    target[:, 2] = 1.0
    root_quat = rot.qbetween(forward.astype(np.float32), target)
    root_quat[0] = (1.0, 0.0, 0.0, 0.0)
    return root_quat


def inverse_kinematics(joints: np.ndarray, skeleton: SkeletonDef, smooth_forward: bool = False) -> np.ndarray:
    """Local joint quaternions ``(T, J, 4)`` float32 of positions ``(T, J, 3)``.

    Index 0 holds the root rotation (:func:`root_facing_rotation`); index ``c`` holds the
    rotation of the bone ``parent(c) -> c`` relative to the chain's running rotation.
    """
    n_frames, n_joints = joints.shape[:2]
    raw = skeleton.raw_offsets.astype(np.float32)
    root_quat = root_facing_rotation(joints, skeleton, smooth_forward)
    quats = np.zeros((n_frames, n_joints, 4), dtype=np.float32)
    quats[:, 0] = root_quat
    for chain in skeleton.kinematic_chains:
        running = root_quat
        for parent, child in zip(chain[:-1], chain[1:], strict=False):
            v = joints[:, child] - joints[:, parent]
            v = v / np.sqrt((v**2).sum(axis=-1))[:, None]
            q = rot.qbetween(np.broadcast_to(raw[child], v.shape), v.astype(np.float32))
            local = rot.qmul(rot.qinv(running), q)
            quats[:, child] = local
            running = rot.qmul(running, local)
    return quats


def forward_kinematics(
    quats: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray, skeleton: SkeletonDef
) -> np.ndarray:
    """Joint positions ``(T, J, 3)`` from local quaternions ``(T, J, 4)``.

    Each bone vector is ``qrot(R, offsets[c])`` with ``R`` the product of the rotations
    from the root down the chain; it is computed in the quaternions' precision and added
    to the parent's position in ``root_pos``'s precision (as the reference).
    """
    positions = np.zeros(quats.shape[:-1] + (3,), dtype=np.result_type(root_pos, np.float32))
    positions[:, 0] = root_pos
    for chain in skeleton.kinematic_chains:
        running = quats[:, 0]
        for parent, child in zip(chain[:-1], chain[1:], strict=False):
            running = rot.qmul(running, quats[:, child])
            bone = rot.qrot(running, np.broadcast_to(offsets[child], running.shape[:-1] + (3,)))
            positions[:, child] = bone + positions[:, parent]
    return positions


def forward_kinematics_cont6d(
    cont6d: np.ndarray, root_pos: np.ndarray, offsets: np.ndarray, skeleton: SkeletonDef
) -> np.ndarray:
    """Joint positions ``(..., J, 3)`` from local 6-D rotations ``(..., J, 6)`` (numpy)."""
    mats = rot.cont6d_to_matrix(cont6d)
    offsets = np.asarray(offsets, dtype=mats.dtype)
    joints = [None] * cont6d.shape[-2]
    joints[0] = np.asarray(root_pos, dtype=mats.dtype)
    for chain in skeleton.kinematic_chains:
        running = mats[..., 0, :, :]
        for parent, child in zip(chain[:-1], chain[1:], strict=False):
            running = running @ mats[..., child, :, :]
            joints[child] = (running @ offsets[child][:, None])[..., 0] + joints[parent]
    return np.stack(joints, axis=-2)


def forward_kinematics_cont6d_torch(
    cont6d: torch.Tensor, root_pos: torch.Tensor, offsets: torch.Tensor, skeleton: SkeletonDef
) -> torch.Tensor:
    """Joint positions ``(..., J, 3)`` from local 6-D rotations ``(..., J, 6)`` (torch, differentiable)."""
    import torch

    mats = rot.cont6d_to_matrix_torch(cont6d)
    offsets = offsets.to(dtype=mats.dtype, device=mats.device)
    joints: list[torch.Tensor | None] = [None] * cont6d.shape[-2]
    joints[0] = root_pos.to(mats.dtype)
    for chain in skeleton.kinematic_chains:
        running = mats[..., 0, :, :]
        for parent, child in zip(chain[:-1], chain[1:], strict=False):
            running = running @ mats[..., child, :, :]
            joints[child] = (running @ offsets[child][:, None])[..., 0] + joints[parent]
    return torch.stack(joints, dim=-2)


def rest_pose(offsets: np.ndarray, skeleton: SkeletonDef, root: np.ndarray | None = None) -> np.ndarray:
    """Rest joint positions ``(J, 3)``: each joint at its parent plus its offset vector."""
    offsets = np.asarray(offsets, dtype=np.float64)
    parents = skeleton.parents
    joints = np.zeros((skeleton.num_joints, 3))
    if root is not None:
        joints[0] = root
    for chain in skeleton.kinematic_chains:
        for child in chain[1:]:
            joints[child] = joints[parents[child]] + offsets[child]
    return joints
