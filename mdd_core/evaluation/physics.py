"""Physical-plausibility metrics on recovered joint positions (numpy only).

Inputs are SMPL-22 (t2m) joints ``(T, 22, 3)`` in metres, Y up, at ``fps`` frames per
second (HumanML3D: 20). Heights are measured from a floor: ``floor=0.0`` (HumanML3D puts
its floor at y = 0, the lowest foot joint of the source clip), a number, or
``"lowest"`` = the lowest foot joint (ankles and toes) over the clip, which judges a clip
that floats or sinks as a whole by its contacts alone.

* foot skating (GMD, Karunratanakul et al. 2023): :func:`foot_skating`;
* floating: :func:`floating` — the lowest foot joint above the floor while a foot stands still;
* ground penetration: :func:`ground_penetration` — the lowest joint below the floor;
* jitter: :func:`jitter` — mean joint acceleration;
* seams of chained windows: :func:`seam_statistics`, :func:`has_visible_jump`.

Each function documents its exact definition; all are vectorised over frames and joints.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.ndimage import uniform_filter1d

from mdd_core.skeleton import get_skeleton

L_ANKLE, R_ANKLE, L_TOE, R_TOE = 7, 8, 10, 11
SKATING_FEET = (L_TOE, R_TOE)  # GMD uses the toe joints (SMPL "foot")
FOOT_JOINTS = (L_ANKLE, R_ANKLE, L_TOE, R_TOE)
CONTACT_HEIGHT_M = 0.05  # GMD: a foot below 5 cm is in contact
SKATE_SPEED_M_S = 0.5  # GMD: 2.5 cm per frame at 20 fps
SKATE_WINDOW = 5  # GMD: frames of the moving average of the foot speed


def _check(joints: Any, min_frames: int, name: str = "joints") -> np.ndarray:
    a = np.asarray(joints)
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[1] < max(FOOT_JOINTS) + 1:
        raise ValueError(f"{name}: expected SMPL-22 joint positions of shape (T, 22, 3), got {a.shape}")
    if a.shape[0] < min_frames:
        raise ValueError(f"{name}: needs at least {min_frames} frames, got {a.shape[0]}")
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite numbers")
    return a.astype(np.float64)


def _check_fps(fps: float) -> float:
    if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: expected a positive frame rate")
    return float(fps)


def floor_height(joints: Any, floor: float | str = 0.0) -> float:
    """The floor's y: ``floor`` itself, or for ``"lowest"`` the lowest ankle/toe y of the clip."""
    if isinstance(floor, str):
        if floor != "lowest":
            raise ValueError(f"floor={floor!r}: expected a height in metres or 'lowest'")
        return float(_check(joints, 1)[:, FOOT_JOINTS, 1].min())
    if not (isinstance(floor, int | float) and np.isfinite(floor)):
        raise ValueError(f"floor={floor!r}: expected a height in metres or 'lowest'")
    return float(floor)


# --------------------------------------------------------------------------------------
# Foot skating


@dataclass(frozen=True)
class SkatingResult:
    """Foot skating of one clip (see :func:`foot_skating`).

    Attributes:
        ratio: fraction of the ``T - 1`` frame pairs in which at least one foot skates.
        mean_distance_m: mean horizontal distance a skating foot slides in one frame pair,
            over all (foot, pair) skating events; 0 when nothing skates.
        total_distance_m: horizontal distance slid by both feet while skating, summed.
        skating: ``(T - 1, F)`` per pair and foot.
    """

    ratio: float
    mean_distance_m: float
    total_distance_m: float
    skating: np.ndarray


def foot_skating(
    joints: Any,
    fps: float = 20.0,
    *,
    floor: float | str = 0.0,
    height_threshold: float = CONTACT_HEIGHT_M,
    speed_threshold: float = SKATE_SPEED_M_S,
    window: int = SKATE_WINDOW,
    feet: tuple[int, ...] = SKATING_FEET,
) -> SkatingResult:
    """GMD's foot skating ratio, with the floor made explicit.

    For each foot joint (default the toes, 10 and 11) and each frame pair ``(t, t+1)``:

    * horizontal speed ``v_t = |xz_{t+1} - xz_t| * fps`` (m/s);
    * ``v̄_t``: ``v`` averaged over ``window`` pairs centred on ``t``, zero-padded at both
      ends (``scipy.ndimage.uniform_filter1d(mode="constant")``, as GMD);
    * contact: the foot's height above the floor is below ``height_threshold`` (5 cm) at
      both ``t`` and ``t + 1``;
    * the foot skates when in contact with ``v_t > speed_threshold`` and
      ``v̄_t > speed_threshold`` (0.5 m/s = 2.5 cm per frame at 20 fps).

    The ratio counts pairs where either foot skates, over ``T - 1``. GMD measures heights
    from y = 0 (``floor=0.0``); ``floor="lowest"`` measures them from the clip's lowest
    foot joint instead.
    """
    fps = _check_fps(fps)
    p = _check(joints, 2)
    if not (isinstance(window, int) and window >= 1):
        raise ValueError(f"window={window!r}: expected a positive whole number of frames")
    y0 = floor_height(p, floor)
    f = p[:, list(feet)]  # (T, F, 3)
    step = np.linalg.norm(f[1:, :, [0, 2]] - f[:-1, :, [0, 2]], axis=-1)  # (T-1, F) metres per frame
    speed = step * fps
    mean_speed = uniform_filter1d(speed, size=window, axis=0, mode="constant", origin=0)
    low = (f[..., 1] - y0) < height_threshold
    contact = low[:-1] & low[1:]
    skating = contact & (speed > speed_threshold) & (mean_speed > speed_threshold)
    slid = step[skating]
    return SkatingResult(
        ratio=float(np.any(skating, axis=1).mean()),
        mean_distance_m=float(slid.mean()) if slid.size else 0.0,
        total_distance_m=float(slid.sum()),
        skating=skating,
    )


# --------------------------------------------------------------------------------------
# Floating and penetration


def lowest_foot(
    joints: Any, fps: float = 20.0, *, speed_threshold: float = SKATE_SPEED_M_S, feet: tuple[int, ...] = FOOT_JOINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the y of the lowest foot joint (ankles and toes) and whether it is a support frame:
    that joint moves slower than ``speed_threshold`` (3-D speed, m/s, forward difference; backward at
    the last frame), i.e. a foot stands still and carries the body. Both ``(T,)``."""
    fps = _check_fps(fps)
    p = _check(joints, 2)
    f = p[:, list(feet)]
    lowest = np.argmin(f[..., 1], axis=1)  # (T,)
    rows = np.arange(len(p))
    point = f[rows, lowest]  # (T, 3) the lowest foot joint of each frame
    ahead = f[np.minimum(rows + 1, len(p) - 1), lowest]
    behind = f[np.maximum(rows - 1, 0), lowest]
    step = np.where((rows < len(p) - 1)[:, None], ahead - point, point - behind)
    return point[:, 1], np.linalg.norm(step, axis=-1) * fps < speed_threshold


@dataclass(frozen=True)
class FloatingResult:
    """Floating of one clip (see :func:`floating`).

    Attributes:
        mean_height_m: mean height of the lowest foot joint above the floor over the
            support frames (0 where it is at or below the floor); 0 without support frames.
        ratio: fraction of the support frames whose lowest foot joint is higher than
            ``height_threshold``, i.e. a foot stands still in the air.
        support_frames: number of support frames.
    """

    mean_height_m: float
    ratio: float
    support_frames: int


def floating(
    joints: Any,
    fps: float = 20.0,
    *,
    floor: float | str = 0.0,
    height_threshold: float = CONTACT_HEIGHT_M,
    speed_threshold: float = SKATE_SPEED_M_S,
    feet: tuple[int, ...] = FOOT_JOINTS,
) -> FloatingResult:
    """Height of the lowest foot joint above the floor in the frames where it should touch it.

    Frame ``t`` is a support frame when the lowest of the foot joints (ankles and toes)
    moves slower than ``speed_threshold`` (3-D speed, m/s, forward difference; backward
    at the last frame): a foot that stands still carries the body. Over the support
    frames, ``mean_height_m`` averages ``max(h_t, 0)`` with ``h_t`` that joint's height
    above the floor, and ``ratio`` counts ``h_t > height_threshold``. Flight phases
    (moving feet) do not count; the one or two frames at the apex of a vertical jump do.
    """
    p = _check(joints, 2)
    y0 = floor_height(p, floor)
    lowest_y, support = lowest_foot(p, fps, speed_threshold=speed_threshold, feet=feet)
    height = lowest_y - y0
    n = int(support.sum())
    if n == 0:
        return FloatingResult(0.0, 0.0, 0)
    return FloatingResult(
        mean_height_m=float(np.maximum(height[support], 0.0).mean()),
        ratio=float((height[support] > height_threshold).mean()),
        support_frames=n,
    )


@dataclass(frozen=True)
class PenetrationResult:
    """Ground penetration of one clip (see :func:`ground_penetration`)."""

    mean_depth_m: float  # mean over all frames (0 in frames above the floor)
    max_depth_m: float
    ratio: float  # fraction of frames deeper than the tolerance


def ground_penetration(joints: Any, *, floor: float | str = 0.0, tolerance: float = 0.001) -> PenetrationResult:
    """Depth of the lowest joint below the floor: ``d_t = max(0, floor - min_j y_tj)`` over all
    22 joints; mean over all frames, maximum, and the fraction of frames with ``d_t > tolerance``
    (1 mm, above float noise)."""
    p = _check(joints, 1)
    depth = np.maximum(floor_height(p, floor) - p[..., 1].min(axis=1), 0.0)
    return PenetrationResult(float(depth.mean()), float(depth.max()), float((depth > tolerance).mean()))


# --------------------------------------------------------------------------------------
# Jitter


def accelerations(joints: Any, fps: float = 20.0) -> np.ndarray:
    """Joint acceleration magnitudes ``(T - 2, J)`` in m/s²: ``|p_{t+1} - 2 p_t + p_{t-1}| * fps²``."""
    fps = _check_fps(fps)
    p = _check(joints, 3)
    return np.linalg.norm(p[2:] - 2.0 * p[1:-1] + p[:-2], axis=-1) * fps**2


def jitter(joints: Any, fps: float = 20.0) -> float:
    """Mean joint acceleration magnitude (m/s²) over interior frames and all joints."""
    return float(accelerations(joints, fps).mean())


# --------------------------------------------------------------------------------------
# Seams between chained windows


@dataclass(frozen=True)
class SeamStatistics:
    """Motion at one seam compared with the frames inside the windows (see :func:`seam_statistics`).

    Attributes:
        frame: the seam's frame (the first frame of the later window).
        speed: the largest joint speed over the seam pair ``(frame - 1, frame)``, m/s.
        acceleration: the largest joint acceleration at ``frame - 1`` and ``frame``, m/s².
        speed_z, acceleration_z: z-scores against the inside-window distribution.
        speed_ratio, acceleration_ratio: ratios to the inside-window 95th percentile.
        jump: whether the seam has a visible jump (see :func:`seam_statistics`).
    """

    frame: int
    speed: float
    acceleration: float
    speed_z: float
    acceleration_z: float
    speed_ratio: float
    acceleration_ratio: float
    jump: bool


def seam_frames(window_lengths: Any) -> list[int]:
    """Seam frames of windows laid end to end: the first frame of every window but the first."""
    lengths = [int(n) for n in window_lengths]
    if any(n < 1 for n in lengths):
        raise ValueError(f"window_lengths={lengths}: every window needs at least one frame")
    return [int(s) for s in np.cumsum(lengths)[:-1]]


def _z(x: float, inside: np.ndarray) -> float:
    sd = float(inside.std())
    if sd > 0:
        return (x - float(inside.mean())) / sd
    return 0.0 if x == float(inside.mean()) else float(np.inf)


def _ratio(x: float, reference: float) -> float:
    if reference > 0:
        return x / reference
    return 0.0 if x == 0 else float(np.inf)


def seam_statistics(
    joints: Any,
    seams: Any,
    fps: float = 20.0,
    *,
    ratio_threshold: float = 2.0,
    min_jump_m: float = 0.01,
) -> list[SeamStatistics]:
    """Joint speed and acceleration at each seam against the rest of the clip.

    Per frame, the signal is the largest value over the joints: speed over each frame pair,
    acceleration (second difference) at each interior frame. A seam at frame ``s`` owns the
    pair ``(s-1, s)`` and the accelerations at ``s-1`` and ``s``; every other pair and frame
    forms the inside-window distribution. A seam has a visible jump when its acceleration
    exceeds ``ratio_threshold`` times the inside 95th percentile *and* ``min_jump_m * fps²``
    (the acceleration that a sudden displacement of ``min_jump_m``, 1 cm, adds), so that a
    tiny step in an almost still clip is not flagged.
    """
    fps = _check_fps(fps)
    p = _check(joints, 4)
    n = len(p)
    seam_list = sorted({int(s) for s in np.atleast_1d(np.asarray(seams, dtype=np.int64))})
    bad = [s for s in seam_list if not 1 <= s <= n - 1]
    if bad:
        raise ValueError(f"seams={bad}: a seam frame must lie in 1..{n - 1} for a clip of {n} frames")
    speed = np.linalg.norm(p[1:] - p[:-1], axis=-1).max(axis=1) * fps  # pair t = (t, t+1)
    acc = np.zeros(n)
    acc[1:-1] = accelerations(p, fps).max(axis=1)  # frame t; ends have none
    seam_pairs = np.array([s - 1 for s in seam_list])
    seam_acc_frames = np.array(sorted({t for s in seam_list for t in (s - 1, s) if 1 <= t <= n - 2}), dtype=np.int64)
    inside_speed = np.delete(speed, seam_pairs)
    acc_mask = np.zeros(n, dtype=bool)
    acc_mask[1:-1] = True
    acc_mask[seam_acc_frames] = False
    inside_acc = acc[acc_mask]
    if inside_speed.size == 0 or inside_acc.size == 0:
        raise ValueError(f"seams={seam_list}: no frames are left inside the windows of a {n}-frame clip")
    speed_p95 = float(np.percentile(inside_speed, 95))
    acc_p95 = float(np.percentile(inside_acc, 95))
    min_acceleration = min_jump_m * fps**2
    out = []
    for s in seam_list:
        v = float(speed[s - 1])
        frames = [t for t in (s - 1, s) if 1 <= t <= n - 2]
        a = float(acc[frames].max()) if frames else 0.0
        a_ratio = _ratio(a, acc_p95)
        out.append(SeamStatistics(
            frame=s, speed=v, acceleration=a,
            speed_z=_z(v, inside_speed), acceleration_z=_z(a, inside_acc),
            speed_ratio=_ratio(v, speed_p95), acceleration_ratio=a_ratio,
            jump=bool(a_ratio > ratio_threshold and a > min_acceleration),
        ))  # fmt: skip
    return out


def has_visible_jump(joints: Any, seams: Any, fps: float = 20.0, **options: float) -> bool:
    """True when any seam has a visible jump (:func:`seam_statistics`)."""
    return any(s.jump for s in seam_statistics(joints, seams, fps, **options))


# --------------------------------------------------------------------------------------
# Summary for evaluation tables


@dataclass(frozen=True)
class PhysicsMetrics:
    """The plausibility figures of one clip (or the mean over clips)."""

    skating_ratio: float
    skating_distance_m: float  # mean slide per skating foot and frame pair
    floating_m: float
    floating_ratio: float
    penetration_mean_m: float
    penetration_max_m: float
    jitter_m_s2: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def in_metres(joints: Any, skeleton: str = "t2m") -> tuple[np.ndarray, tuple[int, ...], tuple[int, ...]]:
    """Joints of ``skeleton`` in metres (KIT-ML's are millimetres), its toe joints and its foot joints."""
    sk = get_skeleton(skeleton)
    p = np.asarray(joints, dtype=np.float64)
    if p.ndim != 3 or p.shape[1] != sk.num_joints:
        raise ValueError(f"joints: expected (T, {sk.num_joints}, 3) for skeleton {sk.name!r}, got {p.shape}")
    toes = (sk.fid_l[1], sk.fid_r[1])
    return p * sk.metres_per_unit, toes, (*sk.fid_l, *sk.fid_r)


def physics_metrics(joints: Any, fps: float = 20.0, *, floor: float | str = 0.0,
                    skeleton: str = "t2m") -> PhysicsMetrics:
    """All plausibility metrics of one clip with the default thresholds (GMD's for skating).

    ``joints`` are in ``skeleton``'s unit and converted to metres first, so the thresholds (5 cm,
    0.5 m/s, 1 mm) mean the same on HumanML3D and KIT-ML; ``floor`` is in metres."""
    joints, toes, feet = in_metres(joints, skeleton)
    if floor == "lowest":  # this skeleton's ankles and toes, not SMPL-22's indices
        floor = float(joints[:, list(feet), 1].min())
    skating = foot_skating(joints, fps, floor=floor, feet=toes)
    floats = floating(joints, fps, floor=floor, feet=feet)
    depth = ground_penetration(joints, floor=floor)
    return PhysicsMetrics(
        skating_ratio=skating.ratio,
        skating_distance_m=skating.mean_distance_m,
        floating_m=floats.mean_height_m,
        floating_ratio=floats.ratio,
        penetration_mean_m=depth.mean_depth_m,
        penetration_max_m=depth.max_depth_m,
        jitter_m_s2=jitter(joints, fps),
    )


def mean_physics_metrics(clips: Any, fps: float = 20.0, *, floor: float | str = 0.0,
                         skeleton: str = "t2m") -> PhysicsMetrics:
    """Per-clip metrics averaged over clips (each clip counts once, as GMD averages its ratio);
    ``penetration_max_m`` is the maximum over clips."""
    rows = [physics_metrics(c, fps, floor=floor, skeleton=skeleton) for c in clips]
    if not rows:
        raise ValueError("clips: expected at least one clip")
    values = {k: float(np.mean([r.as_dict()[k] for r in rows])) for k in rows[0].as_dict()}
    values["penetration_max_m"] = max(r.penetration_max_m for r in rows)
    return PhysicsMetrics(**values)
