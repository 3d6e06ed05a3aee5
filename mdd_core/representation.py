"""HumanML3D's motion representation: joints <-> 263-D (KIT-ML: 251-D) features.

A re-implementation of HumanML3D's ``motion_representation.ipynb`` (``uniform_skeleton``,
``process_file``, ``recover_root_rot_pos``, ``recover_from_ric``, ``recover_from_rot``)
and ``cal_mean_variance.ipynb`` (REFERENCE §1.3-1.7), with every quirk kept (REFERENCE
Appendix A; SPEC §3: reproduce, never "fix"). The golden fixtures in
``tests/fixtures/humanml3d_repr/`` are the judge.

Precision follows the reference: its quaternion helpers compute in float32, so the
pipeline is float32 after retargeting even for float64 input, and the features are
float32. Recovery runs in float32 too (for float32 features), with the cumulative sums
accumulated in float64 as torch's CPU ``cumsum`` does. On HumanML3D's published pair
012314, :func:`features_to_joints_torch` reproduces ``new_joints`` bit for bit (measured
here; not promised across CPUs) and the numpy :func:`features_to_joints` within 2.4e-7 m
(numpy's float32 sin/cos differ from torch's in the last ulp).

Feature layout for J joints (t2m: J = 22, 263 columns), row t = 0 … T-2:

====================  ===================================================================
0                     root angular velocity about Y: arcsin(y) of r_rot[t+1] r_rot[t]⁻¹
                      (half the yaw change, radians)
1:3                   root linear velocity (x, z), rotated by r_rot[t+1]
3                     root height
4 : 4+3(J-1)          joints 1..J-1 relative to the root's x, z, rotated by r_rot[t]
… : +6(J-1)           6-D local rotations of joints 1..J-1 (first two matrix columns)
… : +3J               joint velocities g[t+1] - g[t], rotated by r_rot[t]
last 4                foot contacts [left ankle, left toe, right ankle, right toe]
====================  ===================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mdd_core import kinematics, rotation
from mdd_core.resources import skeleton_template
from mdd_core.skeleton import KIT, T2M, T2M_LEFT_JOINTS, T2M_RIGHT_JOINTS, SkeletonDef, get_skeleton

if TYPE_CHECKING:
    from collections.abc import Sequence

    import torch

__all__ = [
    "FeatureStages", "joints_to_feature_stages", "joints_to_features", "features_to_joints",
    "features_to_joints_torch", "recover_from_ric", "recover_root", "recover_root_torch", "recover_from_rot",
    "recover_from_rot_torch", "target_offsets", "default_target_joints", "uniform_skeleton",
    "mean_std", "apply_feat_bias", "feature_groups", "mirror_joints", "DEFAULT_TARGET_SKELETON",
    "EVALUATOR_FEAT_BIAS",
]  # fmt: skip

DEFAULT_TARGET_SKELETON = {"t2m": skeleton_template("t2m")}  # found through the package (mdd_core.resources)
SKELETON_ASSETS = DEFAULT_TARGET_SKELETON["t2m"].parent

EVALUATOR_FEAT_BIAS = 5.0  # T2M:options/train_options.py default (REFERENCE §1.6)


# --------------------------------------------------------------------------------------
# Target skeleton


def _check_joints(joints: Any, skeleton: SkeletonDef, name: str, min_frames: int = 1) -> np.ndarray:
    a = np.asarray(joints)
    if a.ndim != 3 or a.shape[1:] != (skeleton.num_joints, 3):
        raise ValueError(
            f"{name}: expected shape (T, {skeleton.num_joints}, 3) for skeleton {skeleton.name!r}, got {a.shape}"
        )
    if a.shape[0] < min_frames:
        raise ValueError(f"{name}: needs at least {min_frames} frames, got {a.shape[0]}")
    if not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or infinite values")
    return a.astype(np.float64, copy=False)


@lru_cache(maxsize=4)
def _load_template(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the target skeleton template is missing from this installation "
                                "(the package carries it as mdd_core/assets/skeleton/; reinstall mdd-motion)")
    data = json.loads(path.read_text(encoding="utf-8"))
    joints = np.asarray(data["rest_joints"], dtype=np.float64)
    joints.setflags(write=False)
    return joints


def default_target_joints(skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """The project's rest frame ``(J, 3)`` whose bone lengths define the target skeleton.

    For t2m its bone lengths are HumanML3D's (``assets/skeleton/``). There is no KIT-ML
    template (the reference's ``03950_gt`` clip is not available): pass ``target_joints0``.
    """
    sk = get_skeleton(skeleton)
    if sk.name not in DEFAULT_TARGET_SKELETON:
        raise ValueError(
            f"skeleton={sk.name!r}: no default target skeleton is available; pass target_joints0 "
            f"(a ({sk.num_joints}, 3) rest frame whose bone lengths define the target skeleton)"
        )
    return _load_template(DEFAULT_TARGET_SKELETON[sk.name])


def target_offsets(target_joints0: Any = None, skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """Target offsets ``(J, 3)`` float32: each bone's length along its raw offset direction.

    ``offset[j] = float32(|p[j] - p[parent(j)]|) * raw_offsets[j]`` (HumanML3D's
    ``Skeleton.get_offsets_joints``). ``target_joints0=None`` uses the default template.
    """
    sk = get_skeleton(skeleton)
    if target_joints0 is None:
        target_joints0 = default_target_joints(sk)
    p = _check_joints(np.asarray(target_joints0)[None], sk, "target_joints0")[0]
    return _bone_offsets(p, sk, "target_joints0")


def _bone_offsets(p: np.ndarray, sk: SkeletonDef, name: str) -> np.ndarray:
    parents = sk.parents
    lengths = np.zeros(sk.num_joints, dtype=np.float32)
    lengths[1:] = np.linalg.norm(p[1:] - p[parents[1:]], axis=-1)
    if np.any(lengths[1:] <= 0):
        bad = [sk.joint_names[j] for j in range(1, sk.num_joints) if lengths[j] <= 0]
        raise ValueError(f"{name}: zero-length bones ending at {bad}")
    return lengths[:, None] * sk.raw_offsets.astype(np.float32)


def uniform_skeleton(joints: np.ndarray, tgt_offsets: np.ndarray, skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """Retarget ``joints`` ``(T, J, 3)`` onto the target bone lengths (float64 out).

    Every bone keeps its direction and gets the target length. The root trajectory is
    scaled by the ratio of the target's to the input's frame-0 leg length, where the leg
    is the two bones ending at ``l_idx1`` and ``l_idx2`` (t2m: the *right* thigh and
    shin), in float32 as the reference.
    """
    sk = get_skeleton(skeleton)
    joints = _check_joints(joints, sk, "joints")
    src_offsets = _bone_offsets(joints[0], sk, "joints (frame 0)")
    src_leg = np.abs(src_offsets[sk.l_idx1]).max() + np.abs(src_offsets[sk.l_idx2]).max()
    tgt_leg = np.abs(tgt_offsets[sk.l_idx1]).max() + np.abs(tgt_offsets[sk.l_idx2]).max()
    scale = np.float64(tgt_leg / src_leg)  # float32 ratio, applied in float64
    quats = kinematics.inverse_kinematics(joints, sk, smooth_forward=False)
    return kinematics.forward_kinematics(quats, joints[:, 0] * scale, np.asarray(tgt_offsets, np.float32), sk)


# --------------------------------------------------------------------------------------
# joints -> features


@dataclass(frozen=True)
class FeatureStages:
    """The intermediate results of :func:`joints_to_features` (as the reference names them)."""

    tgt_offsets: np.ndarray  # (J, 3) float32, the target skeleton
    retargeted: np.ndarray  # (T, J, 3) float64, uniform_skeleton's output (before the floor)
    global_positions: np.ndarray  # (T, J, 3) float32: on the floor, start at XZ origin, facing Z+
    local_positions: np.ndarray  # (T, J, 3) float32: root-XZ-relative, rotated by r_rot
    root_rotation: np.ndarray  # (T, 4) float32 r_rot (smoothed facing -> +Z; frame 0 identity)
    features: np.ndarray  # (T-1, D) float32


def _check_pose(joints: np.ndarray, sk: SkeletonDef) -> None:
    """Refuse frames the IK cannot handle: zero-length bones, no facing direction."""
    parents = sk.parents
    bones = np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]], axis=-1)
    frames, joint = np.nonzero(bones <= 0)
    if len(frames):
        raise ValueError(
            f"joints: zero-length bone ending at {sk.joint_names[joint[0] + 1]!r} "
            f"at frames {np.unique(frames)[:10].tolist()}"
        )
    r_hip, l_hip, sdr_r, sdr_l = sk.face_joint_indx
    shoulders = joints[:, sdr_r] - joints[:, sdr_l]
    # Per-frame IK facing uses (L_hip - R_hip) + shoulders (the reference's quirk); the
    # frame-0 alignment uses (R_hip - L_hip) + shoulders. Either must have a horizontal part.
    checks = (
        ("the hips and shoulders (per-frame facing)", (joints[:, l_hip] - joints[:, r_hip]) + shoulders),
        ("the hips and shoulders (frame-0 facing)", (joints[:1, r_hip] - joints[:1, l_hip]) + shoulders[:1]),
    )
    for what, across in checks:
        flat = np.hypot(across[:, 0], across[:, 2]) <= 1e-12
        if flat.any():
            raise ValueError(f"joints: no facing direction from {what} at frames {np.flatnonzero(flat)[:10].tolist()}")


def joints_to_feature_stages(
    joints: Any,
    target_joints0: Any = None,
    feet_thre: float | None = None,
    skeleton: str | SkeletonDef = "t2m",
) -> FeatureStages:
    """HumanML3D's ``process_file``, returning every stage (see :func:`joints_to_features`)."""
    sk = get_skeleton(skeleton)
    joints = _check_joints(joints, sk, "joints", min_frames=2)
    if feet_thre is None:
        feet_thre = sk.feet_thre
    if not (np.isfinite(feet_thre) and feet_thre > 0):
        raise ValueError(f"feet_thre={feet_thre!r}: expected a positive squared distance per frame")
    tgt = target_offsets(target_joints0, sk)
    _check_pose(joints, sk)

    retargeted = uniform_skeleton(joints, tgt, sk)
    positions = retargeted.copy()
    positions[:, :, 1] -= positions[:, :, 1].min()
    frame0 = positions[0]  # facing is measured before the XZ shift, as the reference
    positions = positions - frame0[0] * np.array([1.0, 0.0, 1.0])

    r_hip, l_hip, sdr_r, sdr_l = sk.face_joint_indx
    across = (frame0[r_hip] - frame0[l_hip]) + (frame0[sdr_r] - frame0[sdr_l])
    across = across / np.sqrt((across**2).sum(axis=-1))
    forward = np.cross(np.array([0, 1, 0]), across)
    forward = forward / np.sqrt((forward**2).sum(axis=-1))
    face = rotation.qbetween(forward.astype(np.float32), np.array([0, 0, 1], dtype=np.float32))
    global_positions = rotation.qrot(face, positions.astype(np.float32))

    # Foot contacts: squared displacement per frame below the threshold, per joint.
    feet = np.array(sk.fid_l + sk.fid_r)
    step = global_positions[1:, feet] - global_positions[:-1, feet]
    sq = step[..., 0] ** 2 + step[..., 1] ** 2 + step[..., 2] ** 2
    contacts = (sq < feet_thre).astype(np.float32)

    quats = kinematics.inverse_kinematics(global_positions, sk, smooth_forward=True)
    cont6d = rotation.quaternion_to_cont6d(quats)
    r_rot = quats[:, 0]
    root_velocity = rotation.qrot(r_rot[1:], global_positions[1:, 0] - global_positions[:-1, 0])
    root_turn = rotation.qmul(r_rot[1:], rotation.qinv(r_rot[:-1]))

    local = global_positions.copy()
    local[..., 0] -= local[:, 0:1, 0]
    local[..., 2] -= local[:, 0:1, 2]
    local = rotation.qrot(r_rot[:, None], local)

    n = len(global_positions)
    local_velocity = rotation.qrot(r_rot[:-1, None], global_positions[1:] - global_positions[:-1])
    features = np.concatenate(
        [
            np.arcsin(root_turn[:, 2:3]),
            root_velocity[:, [0, 2]],
            local[:-1, 0, 1:2],
            local[:-1, 1:].reshape(n - 1, -1),
            cont6d[:-1, 1:].reshape(n - 1, -1),
            local_velocity.reshape(n - 1, -1),
            contacts,
        ],
        axis=-1,
    ).astype(np.float32, copy=False)
    bad = ~np.isfinite(features).all(axis=-1)
    if bad.any():
        raise ValueError(
            f"joints: degenerate pose (a zero-length bone, or hips and shoulders giving no facing direction) "
            f"at frames {np.flatnonzero(bad)[:10].tolist()}"
        )
    return FeatureStages(tgt, retargeted, global_positions, local, r_rot, features)


def joints_to_features(
    joints: Any,
    target_joints0: Any = None,
    feet_thre: float | None = None,
    skeleton: str | SkeletonDef = "t2m",
) -> np.ndarray:
    """HumanML3D features ``(T-1, D)`` float32 of joint positions ``(T, J, 3)``.

    ``joints``: metres, Y up, SMPL-22 order for ``skeleton="t2m"`` (D = 263, 20 fps) or
    KIT-ML's 21 joints for ``"kit"`` (D = 251, 12.5 fps). ``target_joints0`` ``(J, 3)``:
    a rest frame whose bone lengths define the target skeleton; ``None`` uses the
    project's template (t2m only). ``feet_thre``: foot-contact threshold on the squared
    displacement per frame (m² for t2m); ``None`` (the default) means the skeleton's own,
    t2m 0.002 as HumanML3D, kit 0.05.

    Frames 0 … T-2 are returned (the last frame's pose is dropped). See
    :func:`joints_to_feature_stages` for the intermediate stages.
    """
    return joints_to_feature_stages(joints, target_joints0, feet_thre, skeleton).features


# --------------------------------------------------------------------------------------
# features -> joints


def _check_features(features: Any, sk: SkeletonDef) -> None:
    if features.ndim < 2 or features.shape[-1] != sk.feature_dim:
        raise ValueError(
            f"features: expected shape (..., T, {sk.feature_dim}) for skeleton {sk.name!r}, got {tuple(features.shape)}"
        )


def _float_array(x: Any) -> np.ndarray:
    a = np.asarray(x)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float32)


def recover_root(features: Any) -> tuple[np.ndarray, np.ndarray]:
    """Root rotation quaternions ``(..., T, 4)`` and positions ``(..., T, 3)`` from features.

    HumanML3D's ``recover_root_rot_pos``: yaw/2 = cumulative sum of column 0 shifted by
    one frame; positions = cumulative sum of the (x, z) velocities rotated back, y from
    column 3. Float32 features stay float32 (sums accumulated in float64 as torch does).
    """
    f = _float_array(features)
    dtype = f.dtype
    angle = np.zeros(f.shape[:-1], dtype=dtype)
    angle[..., 1:] = f[..., :-1, 0]
    angle = np.cumsum(angle, axis=-1, dtype=np.float64).astype(dtype)
    quat = np.zeros(f.shape[:-1] + (4,), dtype=dtype)
    quat[..., 0] = np.cos(angle)
    quat[..., 2] = np.sin(angle)
    step = np.zeros(f.shape[:-1] + (3,), dtype=dtype)
    step[..., 1:, 0] = f[..., :-1, 1]
    step[..., 1:, 2] = f[..., :-1, 2]
    step = rotation.qrot(rotation.qinv(quat), step)
    pos = np.cumsum(step, axis=-2, dtype=np.float64).astype(dtype)
    pos[..., 1] = f[..., 3]
    return quat, pos


def features_to_joints(features: Any, skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """Joint positions ``(..., T, J, 3)`` from features ``(..., T, D)`` (HumanML3D's ``recover_from_ric``).

    Uses only the root and RIC columns. The result is in the canonical frame of the
    features (floor at 0, start at the XZ origin, facing +Z at frame 0).
    """
    sk = get_skeleton(skeleton)
    f = _float_array(features)
    _check_features(f, sk)
    quat, pos = recover_root(f)
    j = sk.num_joints
    ric = f[..., 4 : 4 + 3 * (j - 1)].reshape(f.shape[:-1] + (j - 1, 3))
    ric = rotation.qrot(rotation.qinv(quat)[..., None, :], ric)
    ric[..., 0] += pos[..., None, 0]
    ric[..., 2] += pos[..., None, 2]
    return np.concatenate([pos[..., None, :], ric], axis=-2)


def recover_from_ric(features: Any, joints_num: int = 22) -> np.ndarray:
    """HumanML3D's name and signature for :func:`features_to_joints` (22 joints: t2m, 21: kit)."""
    by_joints = {T2M.num_joints: "t2m", KIT.num_joints: "kit"}
    if joints_num not in by_joints:
        raise ValueError(f"joints_num={joints_num!r}: expected 22 (t2m) or 21 (kit)")
    return features_to_joints(features, by_joints[joints_num])


def recover_root_torch(features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch version of :func:`recover_root` (differentiable)."""
    import torch

    zeros = torch.zeros_like(features[..., :1, 0])
    angle = torch.cumsum(torch.cat([zeros, features[..., :-1, 0]], dim=-1), dim=-1)
    quat = torch.stack([angle.cos(), torch.zeros_like(angle), angle.sin(), torch.zeros_like(angle)], dim=-1)
    vel = features[..., :-1, 1:3]
    step = torch.stack([vel[..., 0], torch.zeros_like(vel[..., 0]), vel[..., 1]], dim=-1)
    step = torch.cat([torch.zeros_like(step[..., :1, :]), step], dim=-2)
    step = rotation.qrot_torch(rotation.qinv_torch(quat), step)
    pos = torch.cumsum(step, dim=-2)
    pos = torch.stack([pos[..., 0], features[..., 3], pos[..., 2]], dim=-1)
    return quat, pos


def features_to_joints_torch(features: torch.Tensor, skeleton: str | SkeletonDef = "t2m") -> torch.Tensor:
    """Torch version of :func:`features_to_joints` (differentiable, any device)."""
    import torch

    sk = get_skeleton(skeleton)
    _check_features(features, sk)
    quat, pos = recover_root_torch(features)
    j = sk.num_joints
    ric = features[..., 4 : 4 + 3 * (j - 1)].reshape(features.shape[:-1] + (j - 1, 3))
    ric = rotation.qrot_torch(rotation.qinv_torch(quat)[..., None, :], ric)
    root_xz = torch.stack([pos[..., 0], torch.zeros_like(pos[..., 1]), pos[..., 2]], dim=-1)
    return torch.cat([pos[..., None, :], ric + root_xz[..., None, :]], dim=-2)


def recover_from_rot(features: Any, skeleton: str | SkeletonDef = "t2m", target_joints0: Any = None) -> np.ndarray:
    """Joint positions ``(..., T, J, 3)`` by FK of the 6-D rotation columns (HumanML3D's ``recover_from_rot``).

    The root rotation comes from column 0 (as in :func:`recover_root`); bone lengths from
    ``target_joints0`` (default: the template). This ignores the RIC columns, so it shows
    what the rotation features alone encode (they carry no twist).
    """
    sk = get_skeleton(skeleton)
    f = _float_array(features)
    _check_features(f, sk)
    quat, pos = recover_root(f)
    j = sk.num_joints
    start = 4 + 3 * (j - 1)
    cont6d = np.concatenate(
        [
            rotation.quaternion_to_cont6d(quat)[..., None, :],
            f[..., start : start + 6 * (j - 1)].reshape(f.shape[:-1] + (j - 1, 6)),
        ],
        axis=-2,
    )
    return kinematics.forward_kinematics_cont6d(cont6d, pos, target_offsets(target_joints0, sk), sk)


def recover_from_rot_torch(
    features: torch.Tensor, skeleton: str | SkeletonDef = "t2m", target_joints0: Any = None
) -> torch.Tensor:
    """Torch version of :func:`recover_from_rot` (differentiable)."""
    import torch

    sk = get_skeleton(skeleton)
    _check_features(features, sk)
    quat, pos = recover_root_torch(features)
    j = sk.num_joints
    start = 4 + 3 * (j - 1)
    joint6d = features[..., start : start + 6 * (j - 1)].reshape(features.shape[:-1] + (j - 1, 6))
    cont6d = torch.cat([rotation.quaternion_to_cont6d_torch(quat)[..., None, :], joint6d], dim=-2)
    offsets = torch.from_numpy(target_offsets(target_joints0, sk))
    return kinematics.forward_kinematics_cont6d_torch(cont6d, pos, offsets, sk)


# --------------------------------------------------------------------------------------
# Normalisation statistics


def feature_groups(skeleton: str | SkeletonDef = "t2m") -> list[tuple[int, int]]:
    """Column ranges of the seven feature groups: root rot, root lin, root y, ric, rot6d, vel, feet."""
    j = get_skeleton(skeleton).num_joints
    bounds = [0, 1, 3, 4, 4 + 3 * (j - 1), 4 + 9 * (j - 1), 4 + 9 * (j - 1) + 3 * j, 8 + 9 * (j - 1) + 3 * j]
    return list(zip(bounds[:-1], bounds[1:], strict=False))


def mean_std(
    features: np.ndarray | Sequence[np.ndarray],
    skeleton: str | SkeletonDef = "t2m",
    feat_bias: float | None = None,
    feat_bias_applications: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """``Mean`` and ``Std`` ``(D,)`` float32 as HumanML3D's ``cal_mean_variance.ipynb``.

    ``features`` is one array ``(N, D)`` (or ``(..., D)``) or a sequence of per-clip
    arrays ``(T_i, D)`` (concatenated in the given order). Mean is per column; Std is the
    population std per column, then replaced by its average within each of the seven
    groups (:func:`feature_groups`). No epsilon.

    ``feat_bias`` (e.g. :data:`EVALUATOR_FEAT_BIAS`) additionally applies the evaluator's
    weighting to Std, see :func:`apply_feat_bias`.
    """
    sk = get_skeleton(skeleton)
    if isinstance(features, np.ndarray):
        parts = [features]
    else:
        parts = list(features)
        if not parts:
            raise ValueError("features: no arrays given")
    arrays = []
    for i, part in enumerate(parts):
        a = np.asarray(part, dtype=np.float32)
        if a.ndim < 1 or a.shape[-1] != sk.feature_dim:
            raise ValueError(f"features[{i}]: expected shape (..., {sk.feature_dim}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"features[{i}]: contains NaN or infinite values")
        arrays.append(a.reshape(-1, sk.feature_dim))
    data = np.concatenate(arrays, axis=0)
    if len(data) == 0:
        raise ValueError("features: no frames")
    mean = data.mean(axis=0)
    std = data.std(axis=0)
    for start, stop in feature_groups(sk):
        std[start:stop] = std[start:stop].mean()
    if feat_bias is not None:
        std = apply_feat_bias(std, feat_bias, feat_bias_applications, sk)
    return mean, std


def apply_feat_bias(
    std: np.ndarray,
    feat_bias: float = EVALUATOR_FEAT_BIAS,
    applications: int = 1,
    skeleton: str | SkeletonDef = "t2m",
) -> np.ndarray:
    """The evaluator's feature weighting: Std of the root (columns 0:4) and the 4 foot contacts ÷ ``feat_bias``.

    Text-to-motion's datasets divide those 8 columns by ``feat_bias`` (5) to weight them
    more after normalisation. As coded the division is in place on one array shared by
    the train and the val dataset, so the saved ``meta/std.npy`` is effectively divided
    twice (÷25; REFERENCE §1.6, Appendix A.13). ``applications`` makes that explicit:
    the divisor is ``feat_bias ** applications`` (1 = as intended, 2 = as coded). Which
    factor the released evaluator files carry is unverified: prefer the shipped files.
    """
    sk = get_skeleton(skeleton)
    std = np.array(std, dtype=np.float32)
    if std.shape != (sk.feature_dim,):
        raise ValueError(f"std: expected shape ({sk.feature_dim},), got {std.shape}")
    if not (feat_bias > 0 and applications >= 0):
        raise ValueError(f"feat_bias={feat_bias!r}, applications={applications!r}: expected > 0 and >= 0")
    divisor = np.float32(feat_bias) ** applications
    std[0:4] = std[0:4] / divisor
    std[-4:] = std[-4:] / divisor
    return std


# --------------------------------------------------------------------------------------
# Mirroring


def _mirror_pairs(sk: SkeletonDef) -> tuple[tuple[int, ...], tuple[int, ...]]:
    if sk.name == "t2m":
        return T2M_RIGHT_JOINTS, T2M_LEFT_JOINTS
    if sk.name == "kit":
        # Not in the reference code (HumanML3D mirrors SMPL only); paired by KIT's symmetric
        # chains: right arm (5, 6, 7) <-> left arm (8, 9, 10), right leg 11..15 <-> left leg 16..20.
        return (5, 6, 7, 11, 12, 13, 14, 15), (8, 9, 10, 16, 17, 18, 19, 20)
    raise ValueError(f"skeleton={sk.name!r}: no left/right joint pairs known")


def mirror_joints(joints: Any, skeleton: str | SkeletonDef = "t2m") -> np.ndarray:
    """Left-right mirror of joint positions ``(..., J, 3)`` (HumanML3D's ``swap_left_right``).

    Negates x and swaps the left and right joints; HumanML3D's ``M`` clips are made this way.
    """
    sk = get_skeleton(skeleton)
    a = np.array(joints, dtype=np.result_type(np.asarray(joints).dtype, np.float32))
    if a.ndim < 2 or a.shape[-2:] != (sk.num_joints, 3):
        raise ValueError(f"joints: expected shape (..., {sk.num_joints}, 3) for skeleton {sk.name!r}, got {a.shape}")
    right, left = _mirror_pairs(sk)
    a[..., 0] *= -1
    a[..., list(right) + list(left), :] = a[..., list(left) + list(right), :]
    return a
