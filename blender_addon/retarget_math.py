"""Retargeting SMPL-22 joint motion onto another skeleton, without ``bpy``.

The target keeps its own proportions: the motion's bone directions (the rotations
``posemath.solve_rotations`` finds against the target's rest) are applied to the
target's bone offsets, and the root path is scaled by the ratio of leg lengths. Where a
foot is in contact (the model's contact labels, or slow and near its lowest height), the
touching joint (ankle, then toe) is held still, the foot catches up during the swing, and the
leg is re-solved with two-bone IK, so the longer or shorter legs do not slide. The result is
joint positions in the target's proportions, keyed by the same solver as the SMPL rig.

Which bone is which joint is ``bone_names``' job.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from . import posemath as pm

__all__ = [
    "check_mapping", "leg_length", "to_target_proportions", "foot_contacts",
    "contacts_from_features", "grounded", "lock_feet", "retarget_positions", "onto_floor",
]  # fmt: skip

# HumanML3D's contact test (REFERENCE §59): squared displacement per frame below 0.002 m², i.e. slower than
# sqrt(0.002) m per frame = 0.89 m/s at 20 fps. Slower thresholds (0.25 m/s) miss the feet that skate
# (GMD counts > 0.5 m/s), and pinning them is what the lock is for (benchmarks/foot_lock.py).
CONTACT_SPEED_M_S = float(np.sqrt(0.002) * 20.0)
CONTACT_HEIGHT_M = 0.05
_LEGS = ((pm.L_HIP, pm.L_KNEE, pm.L_ANKLE, pm.L_FOOT), (pm.R_HIP, pm.R_KNEE, pm.R_ANKLE, pm.R_FOOT))


def check_mapping(mapping: Mapping[str, str], parents: Mapping[str, str | None]) -> None:
    """Raise ValueError naming every problem of ``mapping`` (SMPL joint -> bone) for an armature.

    ``parents`` maps each bone of the armature to its parent (None for roots). Every SMPL
    joint needs a bone, each bone once, and the nearest mapped ancestor of each joint's
    bone must be its SMPL parent's bone (unmapped bones in between are left unposed).
    """
    problems = []
    missing = [j for j in pm.JOINT_NAMES if not mapping.get(j)]
    if missing:
        problems.append(f"unmapped required bones: {', '.join(missing)}")
    absent = sorted({b for j, b in mapping.items() if b and b not in parents})
    if absent:
        problems.append(f"bones not in the armature: {', '.join(absent)}")
    used = [b for b in mapping.values() if b]
    dupes = sorted({b for b in used if used.count(b) > 1})
    if dupes:
        problems.append(f"bones mapped twice: {', '.join(dupes)}")
    if not problems:
        owner = {b: j for j, b in mapping.items()}
        for j, name in enumerate(pm.JOINT_NAMES):
            anc = parents[mapping[name]]
            while anc is not None and anc not in owner:
                anc = parents[anc]
            want = pm.JOINT_NAMES[pm.PARENTS[j]] if pm.PARENTS[j] >= 0 else None
            got = owner.get(anc) if anc is not None else None
            if got != want:
                where = f"under {mapping[want]!r} ({want})" if want else "outside every other mapped bone"
                problems.append(f"bone {mapping[name]!r} ({name}) must be {where}")
    if problems:
        raise ValueError("bone mapping: " + "; ".join(problems))


def leg_length(joints: np.ndarray) -> float:
    """Mean hip-knee-ankle length of both legs, median over frames, of joints (..., 22, 3)."""
    p = np.asarray(joints, dtype=np.float64).reshape(-1, pm.NUM_JOINTS, 3)
    total = sum(np.linalg.norm(p[:, b] - p[:, a], axis=-1) for hip, knee, ankle, _ in _LEGS
                for a, b in ((hip, knee), (knee, ankle)))  # fmt: skip
    return float(np.median(total) / 2)


def to_target_proportions(joints: np.ndarray, rest: pm.RestPose, root: np.ndarray) -> np.ndarray:
    """Joint positions (..., 22, 3) with the motion's rotations on ``rest``'s offsets, pelvis at ``root``."""
    g = pm.solve_rotations(joints, rest)
    r = rest.heads
    out = np.zeros(np.shape(joints))
    out[..., pm.PELVIS, :] = root
    for j in range(1, pm.NUM_JOINTS):
        par = pm.PARENTS[j]
        out[..., j, :] = out[..., par, :] + np.einsum("...ik,k->...i", g[..., par, :, :], r[j] - r[par])
    return out


def foot_contacts(joints_y: np.ndarray, *, speed: float = CONTACT_SPEED_M_S, height: float = CONTACT_HEIGHT_M,
                  fps: float = 20.0, toes: bool = False) -> np.ndarray:  # fmt: skip
    """(..., T, 2) bool, left and right ankle: slower than ``speed`` m/s (HumanML3D's contact threshold,
    0.89 m/s) and within ``height`` m of its lowest. ``toes=True`` adds the toes by the same test:
    (..., T, 4) in the features' order [L ankle, L toe, R ankle, R toe].

    ``joints_y`` (..., T, 22, 3) are metres, Y up. The speed is the forward difference
    (the last frame repeats the one before), as HumanML3D's contact labels are.
    """
    p = np.asarray(joints_y, dtype=np.float64)
    tested = [j for leg in _LEGS for j in (leg[2], leg[3])] if toes else [leg[2] for leg in _LEGS]
    out = np.zeros(p.shape[:-2] + (len(tested),), dtype=bool)
    if p.shape[-3] < 2:
        return out
    for col, joint in enumerate(tested):
        a = p[..., joint, :]
        v = np.linalg.norm(np.diff(a, axis=-2), axis=-1) * fps
        v = np.concatenate([v, v[..., -1:]], axis=-1)
        low = a[..., 1] - a[..., 1].min(axis=-1, keepdims=True) < height
        out[..., col] = (v < speed) & low
    return out


def contacts_from_features(features: np.ndarray, frames: int | None = None, *, threshold: float = 0.5) -> np.ndarray:
    """(..., T, 4) bool foot contacts [L ankle, L toe, R ankle, R toe] from HumanML3D features (..., R, 263).

    The model predicts them as the last four feature columns (0/1 in the data, continuous when
    generated, so ``threshold`` splits them). Features of a clip have T - 1 rows (encoded from
    joints) or T (generated); ``frames`` = T repeats the last row where one is missing.
    """
    f = np.asarray(features, dtype=np.float64)
    out = f[..., -4:] > threshold
    if frames is not None and out.shape[-2] < frames:
        pad = np.repeat(out[..., -1:, :], frames - out.shape[-2], axis=-2)
        out = np.concatenate([out, pad], axis=-2)
    return out[..., :frames, :] if frames is not None else out


def grounded(contacts: np.ndarray, joints_y: np.ndarray, *, height: float = CONTACT_HEIGHT_M) -> np.ndarray:
    """``contacts`` (..., T, 4) or (..., T, 2) kept only where that joint is within ``height`` m of its lowest.

    HumanML3D's contact labels test speed only, so the model also flags slow feet in the air (70% of
    the joint-frames of 20 generated walks are "in contact", 37% once low); pinning those cost legs 10°.
    """
    c = np.asarray(contacts, dtype=bool)
    low = foot_contacts(joints_y, speed=np.inf, height=height, toes=c.shape[-1] == 4)
    return c & low


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def _filled(mask: np.ndarray, gap: int) -> np.ndarray:
    """``mask`` with False runs of at most ``gap`` frames between True ones filled (contact flicker)."""
    out = mask.copy()
    runs = _runs(mask)
    for (_, b), (a, _) in zip(runs[:-1], runs[1:], strict=True):
        if a - b - 1 <= gap:
            out[b + 1 : a] = True
    return out


def _foot_offsets(src: np.ndarray, ankle_c: np.ndarray, toe_c: np.ndarray, height: np.ndarray,
                  lift: np.ndarray) -> np.ndarray:  # fmt: skip
    """(T, 3) horizontal translation of one foot (ankle and toe rigidly) that holds it still where it touches.

    ``src`` (T, 2, 3): the ankle and toe; ``ankle_c``, ``toe_c`` (T,): their contacts; ``height``, ``lift``: the
    up direction (``onto_floor``). During a contact run the touching joint (the ankle while it is down,
    else the toe: heel strike, then roll onto the toe) keeps one horizontal position, handing over
    where the other joint is at that moment so nothing jumps; the run's offsets are centred (mean
    zero) to stretch the leg least. Between runs the offset is eased from one to the next over the
    whole swing, so the foot catches up in the air: the old lock released it over 3 frames while still
    low, a burst that GMD counts as skating. Heights stay the motion's: contacts are within 5 cm of the
    floor already, and pulling nearly straight generated stance legs lower (onto the rest's floor)
    stretched them out of reach; holding the ankle's height too (at its median, first or highest over
    the hold) carried the rolling foot and the swing lower. On ``benchmarks/foot_lock.py --generated 20``
    (Mixamo-like rig) those gave skating 0.060 with 17° of leg error (onto the floor), 0.033 and 7.6°
    (onto it within the leg's reach), 0.036-0.059 and 5.3-6.0° (ankle height held), against 0.031 and
    4.7° for this.
    """
    n = len(src)
    offsets = np.zeros((n, 3))
    runs = _runs(ankle_c | toe_c)
    if not runs:
        return offsets

    def horiz(v: np.ndarray) -> np.ndarray:
        return v - (v @ height)[..., None] * lift

    for a, b in runs:
        k = np.where(ankle_c[a : b + 1], 0, 1)  # 0 ankle, 1 toe: the joint that holds
        pinned = src[np.arange(a, b + 1), k]  # (L, 3)
        anchor = horiz(pinned[0])
        g = np.zeros((b - a + 1, 3))
        for i in range(b - a + 1):
            if i and k[i] != k[i - 1]:  # hand over: the new joint's current (offset) position
                anchor = horiz(src[a + i - 1, k[i]]) + g[i - 1]
            g[i] = anchor - horiz(pinned[i])
        g -= g.mean(axis=0)
        offsets[a : b + 1] = g
    for (_, b), (a, _) in zip(runs[:-1], runs[1:], strict=True):
        t = (np.arange(b + 1, a) - b) / (a - b)
        s = (3 * t**2 - 2 * t**3)[:, None]  # smoothstep: no speed step at either end
        offsets[b + 1 : a] = (1 - s) * offsets[b] + s * offsets[a]
    offsets[: runs[0][0]] = offsets[runs[0][0]]  # held before the first and after the last contact
    offsets[runs[-1][1] + 1 :] = offsets[runs[-1][1]]
    return offsets


def _two_bone_ik(p: np.ndarray, want: np.ndarray, hip: int, knee: int, ankle: int, la: float,
                 lb: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(knee, ankle) (T, 3) placing the ankle at ``want`` from the fixed hip, thigh ``la`` and shin ``lb`` long,
    the knee in the leg's current bend plane; out of reach, the leg points at ``want``."""
    h, k = p[:, hip], p[:, knee]
    to = want - h
    d = np.linalg.norm(to, axis=-1, keepdims=True)
    u = to / np.maximum(d, 1e-9)
    d = np.clip(d, abs(la - lb) + 1e-6, la + lb - 1e-6)
    v = (k - h) - np.sum((k - h) * u, -1, keepdims=True) * u
    bad = np.linalg.norm(v, axis=-1, keepdims=True) < 1e-6  # straight leg: keep the old knee direction
    v = np.where(bad, k - h, v)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    cos_a = np.clip((la**2 + d**2 - lb**2) / (2 * la * d), -1.0, 1.0)
    return h + la * (cos_a * u + np.sqrt(1 - cos_a**2) * v), h + d * u


def lock_feet(positions: np.ndarray, contacts: np.ndarray, rest: pm.RestPose, *, gap: int = 2,
              floor: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:  # fmt: skip
    """Hold each foot still where it is in contact and re-solve hip-knee-ankle by two-bone IK.

    ``positions`` (T, 22, 3) in the target's proportions (armature space). ``contacts`` (T, 4):
    [L ankle, L toe, R ankle, R toe] (the model's own, or ``foot_contacts(..., toes=True)``), or (T, 2):
    the ankles only. Gaps of up to ``gap`` frames inside a contact are closed. ``floor`` = (height,
    lift) as ``onto_floor``'s says which way is up (default: armature Y); feet are held horizontally. The foot
    moves rigidly with its ankle (its rotation is the motion's); hips and everything above stay as they
    are; thigh and shin keep their rest lengths and the knee stays in the leg's current bend plane.
    """
    p = np.array(positions, dtype=np.float64)
    c = np.asarray(contacts, dtype=bool)
    if c.shape[-1] == 2:  # ankles only: the toe never holds on its own
        c = np.stack([c[:, 0], np.zeros_like(c[:, 0]), c[:, 1], np.zeros_like(c[:, 1])], axis=-1)
    height, lift = floor if floor is not None else (np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    height, lift = np.asarray(height, dtype=np.float64), np.asarray(lift, dtype=np.float64)
    r = rest.heads
    for side, (hip, knee, ankle, toe) in enumerate(_LEGS):
        ac, tc = _filled(c[:, 2 * side], gap), _filled(c[:, 2 * side + 1], gap)
        la, lb = np.linalg.norm(r[knee] - r[hip]), np.linalg.norm(r[ankle] - r[knee])
        shift = _foot_offsets(p[:, [ankle, toe]], ac, tc, height, lift)
        moved = np.abs(shift).max(axis=-1) > 0
        if not moved.any():
            continue
        new_knee, new_ankle = _two_bone_ik(p[moved], p[moved, ankle] + shift[moved], hip, knee, ankle, la, lb)
        p[moved, toe] += new_ankle - p[moved, ankle]
        p[moved, knee], p[moved, ankle] = new_knee, new_ankle
    return p


_FEET = (pm.L_ANKLE, pm.R_ANKLE, pm.L_FOOT, pm.R_FOOT)


def onto_floor(positions: np.ndarray, rest: pm.RestPose, height: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """Shift each sample (S, T, 22, 3) so its lowest foot joint over the clip is as low as the rest's.

    The target's legs hang from its own hips, which sit higher or lower on its pelvis than
    SMPL's, so a pelvis placed by leg length alone leaves the feet off the floor (18 cm on
    Rigify's metarig). ``height`` (3,) gives a point's height (``p @ height``, e.g. world Z
    of an armature-space point) and ``lift`` (3,) the displacement raising it by one unit.
    """
    p = np.asarray(positions, dtype=np.float64)
    feet = list(_FEET)
    low = (p[..., feet, :] @ height).min(axis=(-1, -2))  # (S,)
    delta = float((rest.heads[feet] @ height).min()) - low
    return p + delta[:, None, None, None] * np.asarray(lift, dtype=np.float64)


def retarget_positions(
    joints: np.ndarray, rest: pm.RestPose, *, root_scale: float, contacts: np.ndarray | None = None,
    floor: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """Target-proportion joints (S, T, 22, 3) for motion ``joints`` (S, T, 22, 3), both armature space.

    The pelvis path is ``root_scale`` times the motion's (about the armature origin);
    ``floor`` = (height, lift) puts the feet on the rest's floor (``onto_floor``);
    ``contacts`` (S, T, 4) or (S, T, 2) pins the feet (``lock_feet``).
    """
    out = to_target_proportions(joints, rest, root_scale * np.asarray(joints)[..., pm.PELVIS, :])
    if floor is not None:
        out = onto_floor(out, rest, *floor)
    if contacts is not None:
        out = np.stack([lock_feet(out[s], contacts[s], rest, floor=floor) for s in range(len(out))])
    return out
