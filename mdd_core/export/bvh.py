"""BVH writer for SMPL-22 (t2m) joint positions: the hierarchy, OFFSETs and Euler channels.

The file is plain Biovision BVH as Blender, MotionBuilder and the CMU tools read it:
tab indentation, ``ROOT``/``JOINT`` blocks in SMPL-22 joint order, an ``End Site`` below
each leaf (toes, head, wrists), six channels on the root (absolute position, then
rotation) and three rotation channels on every other joint, angles in degrees with the
first written axis outermost (``Zrotation Yrotation Xrotation`` is ``Rz @ Ry @ Rx``).
The root's OFFSET is zero, so readers that add it to the position channels and readers
that replace it agree.

Rotations come from :mod:`mdd_core.export.joint_rotations` (twist resolved from the
neighbouring joints). The default rest pose is a T-pose fitted to the clip, which makes
the file reproduce the input positions exactly for any rigid skeleton (e.g. motion on the
HumanML3D target skeleton); non-rigid input (free joint positions from a generator) is
reproduced bone direction by bone direction with the clip's median bone lengths.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mdd_core import rotation
from mdd_core.export import joint_rotations as jr
from mdd_core.io import atomic_write_text
from mdd_core.skeleton import SMPL22_JOINT_NAMES

UNITS = {"cm": 100.0, "m": 1.0}
ROTATION_ORDERS = ("ZYX", "ZXY", "YXZ", "YZX", "XYZ", "XZY")
# End Site offsets (metres) continuing the leaf's incoming bone: toe tip, top of head, hand.
END_SITE_LENGTHS = {jr.L_FOOT: 0.05, jr.R_FOOT: 0.05, jr.HEAD: 0.10, jr.L_WRIST: 0.08, jr.R_WRIST: 0.08}


@dataclass(frozen=True)
class BVHWriteResult:
    """What :func:`write_bvh` wrote and how well the file reproduces its input.

    Attributes:
        path: the file written.
        frames: number of frames.
        rest: (22, 3) rest pose used for the OFFSETs, metres, pelvis at the origin.
        mean_error_m, max_error_m: distance between the input joints and the joints the
            file's channels give back (forward kinematics before rounding), in metres.
    """

    path: Path
    frames: int
    rest: np.ndarray
    mean_error_m: float
    max_error_m: float


def _check_order(rotation_order: str) -> None:
    if rotation_order not in ROTATION_ORDERS:
        raise ValueError(f"rotation_order={rotation_order!r}: expected one of {list(ROTATION_ORDERS)}")


def _check_options(fps: float, units: str, rotation_order: str) -> None:
    if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: expected a positive frame rate")
    if units not in UNITS:
        raise ValueError(f"units={units!r}: expected one of {sorted(UNITS)}")
    _check_order(rotation_order)


def _rest_pose(rest: Any, joints: np.ndarray) -> np.ndarray:
    if rest is None:
        return jr.fit_rest_pose(joints)
    if isinstance(rest, str):
        if rest != "template":
            raise ValueError(f"rest={rest!r}: expected None (fitted T-pose), 'template' or a (22, 3) array")
        from mdd_core.representation import default_target_joints

        rest = default_target_joints("t2m")
    r = jr.check_joints(np.asarray(rest)[None], "rest")[0]
    bones = np.linalg.norm(r[1:] - r[jr.PARENTS[1:]], axis=-1)
    if np.any(bones < 1e-6):
        bad = [SMPL22_JOINT_NAMES[j + 1] for j in np.flatnonzero(bones < 1e-6)]
        raise ValueError(f"rest: zero-length bones ending at {bad}")
    return r - r[0]


def _children(j: int) -> list[int]:
    return [int(c) for c in np.flatnonzero(jr.PARENTS == j)]


def _hierarchy(rest: np.ndarray, scale: float, rotation_order: str) -> tuple[list[str], list[int]]:
    """The HIERARCHY lines and the joint order of the channel columns (depth first)."""
    rot_channels = " ".join(f"{axis}rotation" for axis in rotation_order)
    lines = ["HIERARCHY"]
    order: list[int] = []

    def num(v: np.ndarray) -> str:
        return " ".join(f"{x * scale:.6f}" for x in v)

    def block(j: int, depth: int) -> None:
        tab = "\t" * depth
        order.append(j)
        parent = jr.PARENTS[j]
        offset = np.zeros(3) if parent < 0 else rest[j] - rest[parent]
        lines.append(f"{tab}{'ROOT' if parent < 0 else 'JOINT'} {SMPL22_JOINT_NAMES[j]}")
        lines.append(f"{tab}{{")
        lines.append(f"{tab}\tOFFSET {num(offset)}")
        if parent < 0:
            lines.append(f"{tab}\tCHANNELS 6 Xposition Yposition Zposition {rot_channels}")
        else:
            lines.append(f"{tab}\tCHANNELS 3 {rot_channels}")
        children = _children(j)
        for c in children:
            block(c, depth + 1)
        if not children:
            bone = rest[j] - rest[parent]
            end = END_SITE_LENGTHS[j] * bone / np.linalg.norm(bone)
            lines.extend([f"{tab}\tEnd Site", f"{tab}\t{{", f"{tab}\t\tOFFSET {num(end)}", f"{tab}\t}}"])
        lines.append(f"{tab}}}")

    block(0, 0)
    return lines, order


def bvh_channels(
    joints: Any, rest: Any = None, rotation_order: str = "ZYX"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Root positions ``(T, 3)``, Euler angles ``(T, 22, 3)`` in degrees and the rest pose ``(22, 3)``.

    Angles are listed in ``rotation_order`` (application order, first axis outermost) and
    kept continuous over time (see :func:`continuous_euler`). Metres throughout.
    """
    _check_order(rotation_order)
    p = jr.check_joints(joints)
    r = _rest_pose(rest, p)
    local = jr.local_rotations(jr.global_rotations(p, r))
    angles = continuous_euler(rotation.matrix_to_euler(local, rotation_order, degrees=True))
    return p[:, 0].copy(), angles, r


def continuous_euler(angles: np.ndarray) -> np.ndarray:
    """Euler angles ``(T, ..., 3)`` (degrees) made continuous over time, each frame the same rotation.

    Every Tait-Bryan rotation has two angle triplets, ``(a, b, c)`` and
    ``(a + 180, 180 - b, c + 180)``, each up to multiples of 360° per angle. Frame by
    frame, the triplet nearest the previous frame's is kept, so that a spin about the
    middle axis (the yaw of a Y-up root in ``ZYX``) does not flip between branches.
    """
    out = np.array(angles, dtype=np.float64)
    alt = out + np.array([180.0, 0.0, 180.0])
    alt[..., 1] = 180.0 - out[..., 1]
    for t in range(1, len(out)):
        prev = out[t - 1]
        best, best_cost = None, None
        for cand in (out[t], alt[t]):
            cand = cand + 360.0 * np.round((prev - cand) / 360.0)
            cost = np.abs(cand - prev).sum(axis=-1)
            if best is None:
                best, best_cost = cand, cost
            else:
                better = cost < best_cost
                best = np.where(better[..., None], cand, best)
                best_cost = np.minimum(cost, best_cost)
        out[t] = best
    return out


def format_bvh(
    joints: Any, fps: float = 20.0, *, rest: Any = None, units: str = "cm", rotation_order: str = "ZYX"
) -> tuple[str, BVHWriteResult]:
    """The BVH text of ``joints`` and its :class:`BVHWriteResult` (``path`` empty). See :func:`write_bvh`."""
    _check_options(fps, units, rotation_order)
    root, angles, r = bvh_channels(joints, rest, rotation_order)
    p = jr.check_joints(joints)
    scale = UNITS[units]
    lines, order = _hierarchy(r, scale, rotation_order)
    columns = [root * scale] + [angles[:, j] for j in order]
    motion = np.concatenate(columns, axis=1)
    lines += ["MOTION", f"Frames: {motion.shape[0]}", f"Frame Time: {1.0 / fps:.8f}"]
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in motion)
    text = "\n".join(lines) + "\n" + body + "\n"

    # The rotations actually written (after the Euler round trip) must give the joints back.
    local = rotation.euler_to_matrix(angles, rotation_order, degrees=True)
    recon = jr.forward_kinematics(local, root, r)
    err = np.linalg.norm(recon - p, axis=-1)
    result = BVHWriteResult(Path(), int(p.shape[0]), r, float(err.mean()), float(err.max()))
    return text.replace("-0.000000", "0.000000"), result


def write_bvh(
    path: str | Path,
    joints: Any,
    fps: float = 20.0,
    *,
    rest: Any = None,
    units: str = "cm",
    rotation_order: str = "ZYX",
) -> BVHWriteResult:
    """Write SMPL-22 joint positions ``(T, 22, 3)`` (metres, Y up) as a BVH file.

    Args:
        path: the file to write (temporary file, then rename).
        joints: HumanML3D/SMPL-22 joint positions, Y up, metres.
        fps: frames per second (``Frame Time: 1/fps``).
        rest: ``None`` for a T-pose fitted to the clip (exact round trip for rigid
            skeletons), ``"template"`` for the HumanML3D target skeleton's rest frame as is,
            or any ``(22, 3)`` rest pose in metres (pelvis moved to the origin).
        units: ``"cm"`` (Blender and most tools expect it) or ``"m"``.
        rotation_order: the Euler order of every joint's channels, e.g. ``"ZYX"``.

    Returns:
        a :class:`BVHWriteResult` with the reconstruction error of the written channels.
    """
    text, result = format_bvh(joints, fps, rest=rest, units=units, rotation_order=rotation_order)
    path = Path(path)
    atomic_write_text(path, text)
    return BVHWriteResult(path, result.frames, result.rest, result.mean_error_m, result.max_error_m)


def write_bvh_from_features(
    path: str | Path,
    features: Any,
    fps: float = 20.0,
    *,
    rest: Any = None,
    units: str = "cm",
    rotation_order: str = "ZYX",
) -> BVHWriteResult:
    """Write HumanML3D features ``(T, 263)`` (not normalised) as BVH, through :func:`features_to_joints`.

    The joints are recovered from the root and RIC columns, as everywhere in the project.
    """
    from mdd_core.representation import features_to_joints

    f = np.asarray(features)
    if f.ndim != 2:
        raise ValueError(f"features: expected one clip of shape (T, 263), got {f.shape}")
    joints = features_to_joints(f, "t2m")
    return write_bvh(path, joints, fps, rest=rest, units=units, rotation_order=rotation_order)
