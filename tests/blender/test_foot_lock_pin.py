"""Foot lock on a walk whose root outruns its steps (``benchmarks/foot_lock.py``'s "sliding" input): the
touching joint holds still, the rig keeps its bone lengths, the hips are left alone, and ``foot_lock=False``
is the plain retarget."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from addon_helpers import fixture_motion  # noqa: E402

from blender_addon import posemath as pm  # noqa: E402
from blender_addon import retarget  # noqa: E402
from blender_addon import retarget_math as rm  # noqa: E402

LEGS = ((pm.L_HIP, pm.L_KNEE, pm.L_ANKLE, pm.L_FOOT), (pm.R_HIP, pm.R_KNEE, pm.R_ANKLE, pm.R_FOOT))


@pytest.fixture
def target(bpy_scene, foot_lock_bench):
    return foot_lock_bench.mixamo_rig(foot_lock_bench.target_rest())


def _retarget(foot_lock_bench, obj, joints, **kw):
    retarget.retarget_motion(obj, joints, name=f"walk {sorted(kw)}", **kw)
    return foot_lock_bench.evaluated_joints(obj, range(1, len(joints) + 1))


def _touching(contacts):
    """Per side, the joint that holds at each frame (ankle, toe, or -1), as ``lock_feet`` picks it."""
    out = []
    for side, (_, _, ankle, toe) in enumerate(LEGS):
        ac, tc = rm._filled(contacts[:, 2 * side], 2), rm._filled(contacts[:, 2 * side + 1], 2)
        out.append(np.where(ac, ankle, np.where(tc, toe, -1)))
    return out


@pytest.mark.parametrize("case", ["upstream_012314", "01_walk_turn"])
def test_the_touching_joint_holds_still_on_a_sliding_walk(foot_lock_bench, target, case):
    walk = foot_lock_bench.sliding(fixture_motion(case), 1.3)
    plain = _retarget(foot_lock_bench, target, walk, foot_lock=False)
    locked = _retarget(foot_lock_bench, target, walk, foot_lock=True)
    rest = foot_lock_bench.target_rest()
    assert np.abs(pm.bone_lengths(locked) - pm.bone_lengths(rest)).max() < 1e-5  # the rig's own bone lengths
    for hip in (pm.PELVIS, pm.L_HIP, pm.R_HIP, pm.SPINE1):  # the lock moves no hip: no jump is added
        assert np.abs(locked[:, hip] - plain[:, hip]).max() < 1e-6
    step = {k: np.linalg.norm(np.diff(p[:, pm.PELVIS], axis=0), axis=-1) for k, p in (("lock", locked), ("off", plain))}
    assert np.all(step["lock"] <= step["off"] + 1e-6)  # no frame where the hips jump more than the motion's own
    moved = {True: [], False: []}
    held = []
    for (hip, knee, ankle, _), holder in zip(LEGS, _touching(rm.foot_contacts(walk, toes=True)), strict=True):
        leg = np.linalg.norm(rest[knee] - rest[hip]) + np.linalg.norm(rest[ankle] - rest[knee])
        reached = np.linalg.norm(locked[:, ankle] - locked[:, hip], axis=-1) < leg - 1e-4
        for t in range(1, len(walk)):
            j = holder[t]
            if j < 0 or holder[t - 1] < 0:
                continue
            for lock, p in ((True, locked), (False, plain)):
                step = float(np.linalg.norm(p[t, j, [0, 2]] - p[t - 1, j, [0, 2]]))
                moved[lock].append(step)
                if lock and reached[t] and reached[t - 1]:  # held, unless the leg is stretched toward the pin
                    assert step < 1e-4, (case, t, pm.JOINT_NAMES[j], step)
                    held.append(t)
    assert len(held) > 0.2 * len(moved[True])  # 27% (01_walk_turn: straight legs) to 95% (real walk)
    assert max(moved[True]) < 0.05 and max(moved[True]) < 0.7 * max(moved[False])  # m per frame, while held
    assert sum(moved[True]) < 0.2 * sum(moved[False]) and sum(moved[False]) > 1.0  # metres slid in contact


def test_model_contacts_are_used_and_kept_only_where_the_foot_is_low(foot_lock_bench, target):
    walk = fixture_motion("upstream_012314")
    model = rm.foot_contacts(walk, toes=True, speed=np.inf, height=1.0)  # "in contact" everywhere, even in the air
    kept = rm.grounded(model, walk)
    assert kept.mean() < 0.8 * model.mean()
    assert np.array_equal(kept, rm.foot_contacts(walk, toes=True, speed=np.inf))
    a = _retarget(foot_lock_bench, target, walk, contacts=model)
    b = _retarget(foot_lock_bench, target, walk, contacts=kept)
    assert np.abs(a - b).max() < 1e-6  # flags on a raised foot are dropped
    ankles = rm.foot_contacts(walk)  # (T, 2): the ankles only, as before
    c = _retarget(foot_lock_bench, target, walk, contacts=ankles)
    assert np.abs(c - a).max() > 1e-3
    with pytest.raises(ValueError, match="flags"):
        retarget.retarget_motion(target, walk, name="bad", contacts=np.zeros((len(walk), 3), dtype=bool))


def test_foot_lock_off_is_the_plain_retarget(foot_lock_bench, target):
    walk = foot_lock_bench.sliding(fixture_motion("01_walk_turn"), 1.3)
    off = _retarget(foot_lock_bench, target, walk, foot_lock=False)
    ignored = _retarget(foot_lock_bench, target, walk, foot_lock=False, contacts=np.ones((len(walk), 4), dtype=bool))
    assert np.abs(off - ignored).max() < 1e-9  # contacts are ignored without the lock
    for j in range(1, pm.NUM_JOINTS):  # every bone points where the motion's does
        if pm.PARENTS[j] in (pm.PELVIS, pm.SPINE3) and j not in (pm.SPINE1, pm.NECK):
            continue  # hips and collars sit where the target's own pelvis/chest put them
        d, w = off[:, j] - off[:, pm.PARENTS[j]], walk[:, j] - walk[:, pm.PARENTS[j]]
        cos = np.sum(d * w, -1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(w, axis=-1)
        assert cos.min() > 1 - 1e-8, pm.JOINT_NAMES[j]


def test_lock_feet_hands_over_from_heel_to_toe_and_catches_up_in_the_air():
    """Numpy only: a foot rolling heel -> toe while its source slides forward; then a swing and a second step."""
    from blender_addon.rig import template_rest_joints

    heads = template_rest_joints()
    rest = pm.RestPose(heads, np.broadcast_to(np.eye(3), (22, 3, 3)).copy())
    pose = heads.copy()
    legs = {j for leg in LEGS for j in leg[1:]}
    pose[[j for j in range(22) if j not in legs]] -= [0.0, 0.06, 0.0]  # crouch 6 cm: the knees bend forward
    for hip, knee, ankle, _ in LEGS:
        la, lb = np.linalg.norm(heads[knee] - heads[hip]), np.linalg.norm(heads[ankle] - heads[knee])
        d = np.linalg.norm(pose[ankle] - pose[hip])
        cos_a = (la**2 + d**2 - lb**2) / (2 * la * d)
        pose[knee] = pose[hip] + la * np.array([0.0, -cos_a, np.sqrt(1 - cos_a**2)])
    n = 40
    p = np.broadcast_to(pose, (n, 22, 3)).copy()
    slide = np.linspace(0.0, 0.4, n)[:, None]  # the whole body drifts forward 1 cm per frame
    p[:, :, 2] += slide
    contacts = np.zeros((n, 4), dtype=bool)
    contacts[0:8, 0] = True  # left heel down, then the toe alone, swing, and a second step
    contacts[5:14, 1] = True
    contacts[26:36, 0] = contacts[26:36, 1] = True
    out = rm.lock_feet(p, contacts, rest)
    ankle, toe = out[:, pm.L_ANKLE], out[:, pm.L_FOOT]
    assert np.abs(np.diff(ankle[0:8, [0, 2]], axis=0)).max() < 1e-9  # the heel holds
    assert np.abs(np.diff(toe[7:14, [0, 2]], axis=0)).max() < 1e-9  # then the toe, from where it is
    assert np.abs(np.diff(toe[26:36, [0, 2]], axis=0)).max() < 1e-9
    speed = np.linalg.norm(np.diff(toe, axis=0), axis=-1)
    assert speed.max() < 0.05  # the catch-up is spread over the swing: no burst
    assert np.abs(out[:, pm.R_ANKLE] - p[:, pm.R_ANKLE]).max() == 0  # no contact: untouched
    lengths = pm.bone_lengths(out)
    assert np.abs(lengths - pm.bone_lengths(p)).max() < 1e-9


def test_contacts_from_features_reads_the_last_four_columns():
    from mdd_core.representation import joints_to_features

    walk = fixture_motion("01_walk_turn")
    features = joints_to_features(walk)  # (T - 1, 263): the last row is missing
    got = rm.contacts_from_features(features, len(walk))
    assert got.shape == (len(walk), 4) and got.dtype == bool
    assert np.array_equal(got[:-1], features[:, -4:] > 0.5) and np.array_equal(got[-1], got[-2])
    # HumanML3D's labels (speed only) agree with the add-on's own test wherever the foot is low
    mine = rm.foot_contacts(walk, toes=True)[:-1]
    low = rm.foot_contacts(walk, toes=True, speed=np.inf)[:-1]
    assert (got[:-1] & low == mine).mean() > 0.9
    generated = np.concatenate([features, features[-1:]])  # a generated clip: T rows, continuous values
    assert np.array_equal(rm.contacts_from_features(generated * 0.8, len(walk))[:-1], features[:, -4:] * 0.8 > 0.5)
