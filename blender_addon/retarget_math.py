"""Retargeting SMPL-22 joint motion onto another skeleton, without ``bpy``.

The target keeps its own proportions: the motion's bone directions (the rotations
``posemath.solve_rotations`` finds against the target's rest) are applied to the
target's bone offsets, and the root path is scaled by the ratio of leg lengths. Where a
foot is in contact (slow and near its lowest height), its ankle is pinned and the leg is
re-solved with two-bone IK, so the longer or shorter legs do not slide. The result is
joint positions in the target's proportions, keyed by the same solver as the SMPL rig.

Bone-name presets map SMPL joints to Mixamo, Rigify (metarig) and Unreal-mannequin bones.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from . import posemath as pm

__all__ = [
    "PRESETS", "match_preset", "check_mapping", "leg_length", "to_target_proportions", "foot_contacts",
    "lock_feet", "retarget_positions", "onto_floor",
]  # fmt: skip

_MIXAMO = (
    "Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftLeg", "RightLeg", "Spine1", "LeftFoot", "RightFoot", "Spine2",
    "LeftToeBase", "RightToeBase", "Neck", "LeftShoulder", "RightShoulder", "Head", "LeftArm", "RightArm",
    "LeftForeArm", "RightForeArm", "LeftHand", "RightHand",
)  # fmt: skip
_RIGIFY = (
    "spine", "thigh.L", "thigh.R", "spine.001", "shin.L", "shin.R", "spine.002", "foot.L", "foot.R", "spine.003",
    "toe.L", "toe.R", "spine.004", "shoulder.L", "shoulder.R", "spine.006", "upper_arm.L", "upper_arm.R",
    "forearm.L", "forearm.R", "hand.L", "hand.R",
)  # fmt: skip
# Unreal Engine 4 mannequin names (also Quaternius' and MPFB's game-engine rigs); sides also as ".l", "_L", ".L".
_UNREAL = (
    "pelvis", "thigh_l", "thigh_r", "spine_01", "calf_l", "calf_r", "spine_02", "foot_l", "foot_r", "spine_03",
    "ball_l", "ball_r", "neck_01", "clavicle_l", "clavicle_r", "head", "upperarm_l", "upperarm_r", "lowerarm_l",
    "lowerarm_r", "hand_l", "hand_r",
)  # fmt: skip
PRESETS: dict[str, dict[str, str]] = {
    "MIXAMO": dict(zip(pm.JOINT_NAMES, _MIXAMO, strict=True)),
    "RIGIFY": dict(zip(pm.JOINT_NAMES, _RIGIFY, strict=True)),
    "UNREAL": dict(zip(pm.JOINT_NAMES, _UNREAL, strict=True)),
}
# HumanML3D's contact test (REFERENCE §59): squared displacement per frame below 0.002 m², i.e. slower than
# sqrt(0.002) m per frame = 0.89 m/s at 20 fps. Slower thresholds (0.25 m/s) miss the feet that skate
# (GMD counts > 0.5 m/s), and pinning them is what the lock is for (benchmarks/foot_lock.py).
CONTACT_SPEED_M_S = float(np.sqrt(0.002) * 20.0)
CONTACT_HEIGHT_M = 0.05
_LEGS = ((pm.L_HIP, pm.L_KNEE, pm.L_ANKLE, pm.L_FOOT), (pm.R_HIP, pm.R_KNEE, pm.R_ANKLE, pm.R_FOOT))


def match_preset(bone_names: Iterable[str], preset: str = "AUTO") -> tuple[str, dict[str, str]]:
    """(preset name, SMPL joint -> bone) for an armature's bones; Mixamo bones may carry any prefix.

    ``preset='AUTO'`` tries every preset and keeps the one matching most bones. Joints
    without a match are left out (``check_mapping`` names them).
    """
    names = set(bone_names)
    tried = PRESETS if preset == "AUTO" else {preset: PRESETS[preset]} if preset in PRESETS else None
    if tried is None:
        raise ValueError(f"preset: {preset!r} is not one of AUTO, {', '.join(PRESETS)}")
    best: tuple[str, dict[str, str]] = ("NONE", {})
    for key, table in tried.items():
        prefixes = {""}
        if key == "MIXAMO":  # "mixamorig:Hips", "mixamorig1:Hips", "Armature_Hips" ...
            prefixes |= {n[: -len("Hips")] for n in names if n.endswith("Hips")}
        tables = [table]
        if key == "UNREAL":
            tables += [{j: _unreal_side(b, side) for j, b in table.items()} for side in (".l", "_L", ".L")]
        for prefix in prefixes:
            for names_of in tables:
                found = {j: prefix + b for j, b in names_of.items() if prefix + b in names}
                if key == "RIGIFY" and "head" not in found:
                    found.update(_rigify_short_neck(names))
                if len(found) > len(best[1]):
                    best = (key, found)
    return best


def _unreal_side(bone: str, side: str) -> str:
    """``thigh_l`` with the side written as ``side`` (".l", "_L", ".L"): ``thigh.l``; unsided names unchanged."""
    if bone[-2:] in ("_l", "_r"):
        letter = bone[-1] if side[1].islower() else bone[-1].upper()
        return bone[:-2] + side[0] + letter
    return bone


def _rigify_short_neck(names: set[str]) -> dict[str, str]:
    """A metarig with a one-bone neck ends its spine at spine.005 (no spine.006): that last bone is the head.

    So it is in an orange-juice-games male base mesh (CC0, tests/data/characters): spine.004 neck, spine.005 head.
    """
    chain = [f"spine.{i:03d}" for i in range(1, 10)]
    last = max((i for i, b in enumerate(chain) if b in names), default=-1)
    return {"head": chain[last]} if last == 4 and "spine.004" in names else {}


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
                  fps: float = 20.0) -> np.ndarray:  # fmt: skip
    """(..., T, 2) bool, left and right: ankle slower than ``speed`` m/s (HumanML3D's contact threshold,
    0.89 m/s) and within ``height`` m of its lowest.

    ``joints_y`` (..., T, 22, 3) are metres, Y up. The speed is the forward difference
    (the last frame repeats the one before), as HumanML3D's contact labels are.
    """
    p = np.asarray(joints_y, dtype=np.float64)
    out = np.zeros(p.shape[:-2] + (2,), dtype=bool)
    if p.shape[-3] < 2:
        return out
    for side, (_, _, ankle, _) in enumerate(_LEGS):
        a = p[..., ankle, :]
        v = np.linalg.norm(np.diff(a, axis=-2), axis=-1) * fps
        v = np.concatenate([v, v[..., -1:]], axis=-1)
        low = a[..., 1] - a[..., 1].min(axis=-1, keepdims=True) < height
        out[..., side] = (v < speed) & low
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def lock_feet(positions: np.ndarray, contacts: np.ndarray, rest: pm.RestPose, *, blend: int = 3) -> np.ndarray:
    """Pin each ankle where its foot is in contact and re-solve hip-knee-ankle by two-bone IK.

    ``positions`` (T, 22, 3) in the target's proportions (armature space), ``contacts``
    (T, 2). An ankle is held at its mean position over each contact run and eased to and
    from it over ``blend`` frames; the foot moves rigidly with it. Thigh and shin keep
    their rest lengths and the knee stays in the leg's current bend plane.
    """
    p = np.array(positions, dtype=np.float64)
    n = len(p)
    r = rest.heads
    for side, (hip, knee, ankle, toe) in enumerate(_LEGS):
        want = p[:, ankle].copy()
        weight = np.zeros(n)
        for a, b in _runs(contacts[:, side]):
            anchor = p[a : b + 1, ankle].mean(axis=0)
            lo, hi = max(0, a - blend), min(n - 1, b + blend)
            t = np.arange(lo, hi + 1)
            w = np.clip(np.minimum((t - (a - blend)) / (blend + 1), ((b + blend) - t) / (blend + 1)), 0.0, 1.0)
            w[(t >= a) & (t <= b)] = 1.0
            better = w > weight[t]
            want[t[better]] = (1 - w[better, None]) * p[t[better], ankle] + w[better, None] * anchor
            weight[t[better]] = w[better]
        moved = weight > 0
        if not moved.any():
            continue
        la, lb = np.linalg.norm(r[knee] - r[hip]), np.linalg.norm(r[ankle] - r[knee])
        h, k = p[moved, hip], p[moved, knee]
        to = want[moved] - h
        d = np.linalg.norm(to, axis=-1, keepdims=True)
        u = to / np.maximum(d, 1e-9)
        d = np.clip(d, abs(la - lb) + 1e-6, la + lb - 1e-6)
        v = (k - h) - np.sum((k - h) * u, -1, keepdims=True) * u
        bad = np.linalg.norm(v, axis=-1, keepdims=True) < 1e-6  # straight leg: keep the old knee direction
        v = np.where(bad, p[moved, knee] - h, v)
        v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
        cos_a = np.clip((la**2 + d**2 - lb**2) / (2 * la * d), -1.0, 1.0)
        new_knee = h + la * (cos_a * u + np.sqrt(1 - cos_a**2) * v)
        new_ankle = h + d * u
        shift = new_ankle - p[moved, ankle]
        p[moved, knee], p[moved, ankle] = new_knee, new_ankle
        p[moved, toe] += shift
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
    ``contacts`` (S, T, 2) pins the feet (``lock_feet``).
    """
    out = to_target_proportions(joints, rest, root_scale * np.asarray(joints)[..., pm.PELVIS, :])
    if floor is not None:
        out = onto_floor(out, rest, *floor)
    if contacts is not None:
        out = np.stack([lock_feet(out[s], contacts[s], rest) for s in range(len(out))])
    return out
