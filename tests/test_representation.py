"""HumanML3D features: the golden fixtures (tests/fixtures/humanml3d_repr, README there), round trips, KIT, stats."""

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch

from mdd_core import kinematics, rotation
from mdd_core import representation as rep
from mdd_core.skeleton import KIT, T2M

FIXTURES = Path(__file__).parent / "fixtures" / "humanml3d_repr"
CASES = ["01_walk_turn", "02_turn_in_place", "03_jump", "04_sit_down", "05_crouch_arms_away", "06_tall_walk"]
GROUP_NAMES = ["root_rot", "root_lin", "root_y", "ric", "rot6d", "local_vel", "contacts"]
# Tolerances of the fixtures' README, per feature group.
FEATURE_ATOL = {"root_rot": 1e-5, "root_lin": 1e-5, "root_y": 1e-5, "ric": 1e-5, "rot6d": 5e-5, "local_vel": 1e-5}


@cache
def load(name: str) -> dict:
    with np.load(FIXTURES / f"{name}.npz") as data:
        return {k: data[k] for k in data.files}


@cache
def stages(name: str) -> rep.FeatureStages:
    case = load(name)
    return rep.joints_to_feature_stages(case["joints"], case["target_joints0"], float(case["feet_thre"]))


def facing(frame: np.ndarray) -> np.ndarray:
    """Step 4 of the fixtures' README: the facing direction of one frame (22, 3)."""
    across = (frame[2] - frame[1]) + (frame[17] - frame[16])
    forward = np.cross([0.0, 1.0, 0.0], across)
    return forward / np.linalg.norm(forward)


@pytest.mark.parametrize("name", CASES)
def test_fixture_case_matches_reference(name):
    case, got = load(name), stages(name)
    assert got.features.shape == case["features"].shape and got.features.dtype == np.float32
    for group, (start, stop) in zip(GROUP_NAMES, rep.feature_groups(), strict=True):
        if group == "contacts":
            np.testing.assert_array_equal(got.features[:, start:stop], case["features"][:, start:stop])
        else:
            np.testing.assert_allclose(
                got.features[:, start:stop], case["features"][:, start:stop], rtol=0, atol=FEATURE_ATOL[group],
                err_msg=f"{name}: feature group {group}",
            )  # fmt: skip
    np.testing.assert_allclose(got.tgt_offsets, case["tgt_offsets"], rtol=0, atol=1e-6)
    for key in ("retargeted", "global_positions", "local_positions"):
        np.testing.assert_allclose(getattr(got, key), case[key], rtol=0, atol=1e-5, err_msg=f"{name}: {key}")
    assert got.global_positions.dtype == np.float32 and got.retargeted.dtype == np.float64
    # Recovery, from the reference's features and from ours.
    np.testing.assert_allclose(rep.features_to_joints(case["features"]), case["recovered"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(rep.features_to_joints(got.features), case["recovered"], rtol=0, atol=1e-5)


def test_every_case_uses_the_same_target_skeleton_and_the_template_has_its_bone_lengths():
    first = load(CASES[0])
    for name in CASES[1:] + ["upstream_012314"]:
        np.testing.assert_array_equal(load(name)["target_joints0"], first["target_joints0"])
    for name in CASES:
        np.testing.assert_array_equal(load(name)["tgt_offsets"], first["tgt_offsets"])
    np.testing.assert_array_equal(rep.target_offsets(), first["tgt_offsets"])  # the default template
    np.testing.assert_array_equal(rep.target_offsets(first["target_joints0"]), first["tgt_offsets"])
    # The template file is consistent: its rest joints are FK of its recorded bone lengths.
    doc = json.loads(rep.DEFAULT_TARGET_SKELETON["t2m"].read_text())
    lengths = np.array([0.0] + [doc["bone_lengths"][n] for n in T2M.joint_names[1:]])
    rest = kinematics.rest_pose(lengths[:, None] * T2M.raw_offsets, T2M, root=np.asarray(doc["rest_joints"][0]))
    np.testing.assert_allclose(rest, rep.default_target_joints(), atol=1e-15)


@pytest.mark.parametrize("name", CASES)
def test_default_template_gives_the_same_features_as_humanml3ds_target(name):
    case = load(name)
    np.testing.assert_array_equal(rep.joints_to_features(case["joints"]), stages(name).features)


def test_mean_std_matches_reference():
    ref = load("mean_std")
    features = [load(Path(f).stem)["features"] for f in ref["file_order"]]
    mean, std = rep.mean_std(features)
    assert mean.dtype == np.float32 and std.dtype == np.float32
    np.testing.assert_allclose(mean, ref["Mean"], rtol=0, atol=2e-5)
    np.testing.assert_allclose(std, ref["Std"], rtol=1e-5, atol=0)
    # One concatenated array gives the same result.
    mean2, std2 = rep.mean_std(np.concatenate(features))
    np.testing.assert_array_equal(mean2, mean)
    np.testing.assert_array_equal(std2, std)


def test_feature_groups_are_the_constant_blocks_of_humanml3ds_published_std():
    std = load("humanml3d_dataset_mean_std")["Std"]
    groups = rep.feature_groups()
    assert groups[-1][1] == 263
    for start, stop in groups:
        assert np.all(std[start:stop] == std[start])
    values = [std[start] for start, _ in groups]
    assert len(set(values)) == 7  # neighbouring groups differ, so the boundaries are real


def test_feat_bias_divides_root_and_contact_std_only():
    std = np.linspace(1.0, 2.0, 263, dtype=np.float32)
    once = rep.apply_feat_bias(std, 5.0)
    twice = rep.apply_feat_bias(std, 5.0, applications=2)
    weighted = np.r_[0:4, 259:263]
    np.testing.assert_allclose(once[weighted], std[weighted] / 5, rtol=1e-7)
    np.testing.assert_allclose(twice[weighted], std[weighted] / 25, rtol=1e-7)
    rest = np.setdiff1d(np.arange(263), weighted)
    np.testing.assert_array_equal(once[rest], std[rest])
    np.testing.assert_array_equal(twice[rest], std[rest])
    features = [load(n)["features"] for n in CASES[:2]]
    _, plain = rep.mean_std(features)
    _, biased = rep.mean_std(features, feat_bias=rep.EVALUATOR_FEAT_BIAS)
    np.testing.assert_array_equal(biased, rep.apply_feat_bias(plain))


def test_upstream_012314_recovery_equals_published_joints():
    case = load("upstream_012314")
    np.testing.assert_allclose(rep.features_to_joints(case["features"]), case["joints"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(rep.recover_from_ric(case["features"], 22), rep.features_to_joints(case["features"]))
    got = rep.features_to_joints_torch(torch.from_numpy(case["features"])).numpy()
    np.testing.assert_allclose(got, case["joints"], rtol=0, atol=1e-6)


def test_upstream_012314_reprocessed_reproduces_published_features():
    # The fixtures' README: frames 0-88 are out of reach of the re-dropped last frame.
    case = load("upstream_012314")
    got = rep.joints_to_features(case["joints"].astype(np.float64), case["target_joints0"])[:89]
    expected = case["features"][:89]
    for group, (start, stop) in zip(GROUP_NAMES, rep.feature_groups(), strict=True):
        if group == "contacts":
            np.testing.assert_array_equal(got[:, start:stop], expected[:, start:stop])
        else:
            np.testing.assert_allclose(got[:, start:stop], expected[:, start:stop], rtol=0, atol=FEATURE_ATOL[group])


@pytest.mark.parametrize("name", CASES + ["upstream_012314"])
def test_round_trip_gives_the_canonically_placed_positions(name):
    case = load(name)
    got = rep.joints_to_feature_stages(case["joints"].astype(np.float64))  # default template
    canonical = got.global_positions
    assert abs(canonical[..., 1].min()) < 1e-6  # floor at 0
    np.testing.assert_allclose(canonical[0, 0, [0, 2]], 0.0, atol=1e-6)  # start at the XZ origin
    np.testing.assert_allclose(facing(canonical[0].astype(np.float64)), [0.0, 0.0, 1.0], atol=1e-6)  # faces +Z
    bones = np.linalg.norm(canonical[:, 1:] - canonical[:, T2M.parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(np.abs(got.tgt_offsets[1:]).max(-1), bones.shape), atol=1e-5)
    np.testing.assert_allclose(rep.features_to_joints(got.features), canonical[:-1], rtol=0, atol=1e-4)


@pytest.mark.parametrize("name", ["01_walk_turn", "03_jump"])
def test_recover_from_rot_reproduces_the_positions(name):
    got = stages(name)
    np.testing.assert_allclose(rep.recover_from_rot(got.features), got.global_positions[:-1], rtol=0, atol=1e-4)
    torch_out = rep.recover_from_rot_torch(torch.from_numpy(got.features)).numpy()
    np.testing.assert_allclose(torch_out, got.global_positions[:-1], rtol=0, atol=1e-4)


def test_recovery_batched_torch_and_differentiable():
    a, b = load("02_turn_in_place")["features"], load("03_jump")["features"][:39]
    batch = np.stack([a, b])
    out = rep.features_to_joints(batch)
    assert out.shape == (2, 39, 22, 3)
    np.testing.assert_array_equal(out[0], rep.features_to_joints(a))
    np.testing.assert_array_equal(out[1], rep.features_to_joints(b))
    x = torch.from_numpy(batch).requires_grad_(True)
    joints = rep.features_to_joints_torch(x)
    np.testing.assert_allclose(joints.detach().numpy(), out, rtol=0, atol=1e-5)
    joints.square().sum().backward()
    assert torch.isfinite(x.grad).all()
    assert x.grad[..., 4:67].abs().sum() > 0 and x.grad[..., 67:].abs().sum() == 0  # RIC recovery reads 0:67 only


def synthetic_motion(skeleton, lengths: np.ndarray, n_frames: int, seed: int) -> np.ndarray:
    """Smooth random joint angles, FK on a skeleton with the given bone lengths, a turning root."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_frames)[:, None, None]
    amp = rng.uniform(0.05, 0.4, size=(1, skeleton.num_joints, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, skeleton.num_joints, 3))
    angles = amp * np.sin(2 * np.pi * 1.5 * t + phase)
    angles[:, 0] = [0.0, 0.0, 0.0]
    angles[:, 0, 1] = 1.2 * t[:, 0, 0] + 0.3  # root yaw
    quats = rotation.euler_to_quaternion(angles, "YXZ")
    root = np.stack([0.8 * t[:, 0, 0], 1.0 + 0.02 * np.sin(6 * t[:, 0, 0]), 1.5 * t[:, 0, 0]], -1)
    return kinematics.forward_kinematics(quats, root, lengths[:, None] * skeleton.raw_offsets, skeleton)


def kit_lengths() -> np.ndarray:
    lengths = np.full(KIT.num_joints, 0.25)
    lengths[[5, 8]] = 0.2  # shoulders wider than hips (0.1) so the facing estimate is well defined
    lengths[[11, 16]] = 0.1
    lengths[[14, 15, 19, 20]] = 0.08
    lengths[0] = 0.0
    return lengths


def test_kit_features_have_251_dims_and_round_trip():
    joints = synthetic_motion(KIT, kit_lengths(), 30, seed=1)
    with pytest.raises(ValueError, match="target_joints0"):
        rep.joints_to_features(joints, skeleton="kit")
    got = rep.joints_to_feature_stages(joints, target_joints0=joints[0], skeleton="kit")
    assert got.features.shape == (29, 251) and got.features.dtype == np.float32
    assert np.isfinite(got.features).all()
    np.testing.assert_allclose(got.retargeted, joints, atol=1e-5)  # same bone lengths: retargeting keeps it
    np.testing.assert_allclose(rep.features_to_joints(got.features, "kit"), got.global_positions[:-1], atol=1e-4)
    np.testing.assert_allclose(
        rep.recover_from_rot(got.features, "kit", joints[0]), got.global_positions[:-1], atol=1e-4
    )
    # kit's contact threshold (0.05) is the default when feet_thre is not given.
    np.testing.assert_array_equal(
        got.features, rep.joints_to_features(joints, joints[0], feet_thre=0.05, skeleton="kit")
    )
    with pytest.raises(ValueError, match=r"expected shape \(T, 21, 3\)"):
        rep.joints_to_features(np.zeros((10, 22, 3)), joints[0], skeleton="kit")


def test_synthetic_t2m_motion_on_another_skeleton_is_retargeted():
    lengths = np.linalg.norm(rep.target_offsets(), axis=-1) * np.linspace(1.0, 1.2, 22)
    joints = synthetic_motion(T2M, lengths, 50, seed=2)
    got = rep.joints_to_feature_stages(joints)
    bones = np.linalg.norm(got.retargeted[:, 1:] - got.retargeted[:, T2M.parents[1:]], axis=-1)
    np.testing.assert_allclose(
        bones, np.broadcast_to(np.linalg.norm(got.tgt_offsets[1:], axis=-1), bones.shape), atol=1e-5
    )
    scale = (np.linalg.norm(got.tgt_offsets[5]) + np.linalg.norm(got.tgt_offsets[8])) / (lengths[5] + lengths[8])
    np.testing.assert_allclose(got.retargeted[:, 0], joints[:, 0] * scale, atol=1e-6)
    np.testing.assert_allclose(rep.features_to_joints(got.features), got.global_positions[:-1], atol=1e-4)


@pytest.mark.parametrize("skeleton", ["t2m", "kit"])
def test_mirror_twice_is_identity_and_swaps_sides(skeleton):
    joints = load("01_walk_turn")["joints"][:20] if skeleton == "t2m" else synthetic_motion(KIT, kit_lengths(), 20, 3)
    mirrored = rep.mirror_joints(joints, skeleton)
    np.testing.assert_array_equal(rep.mirror_joints(mirrored, skeleton), joints)
    right, left = (2, 1) if skeleton == "t2m" else (11, 16)  # hips
    np.testing.assert_array_equal(mirrored[:, left], joints[:, right] * [-1, 1, 1])
    np.testing.assert_array_equal(mirrored[:, 0], joints[:, 0] * [-1, 1, 1])


def test_mirrored_motion_turns_the_other_way():
    case = load("01_walk_turn")  # a left turn: root angular velocity sums negative
    plain = rep.joints_to_features(case["joints"])
    mirrored = rep.joints_to_features(rep.mirror_joints(case["joints"]))
    assert plain[:, 0].sum() < -0.5 and mirrored[:, 0].sum() > 0.5
    np.testing.assert_allclose(mirrored[:, 0].sum(), -plain[:, 0].sum(), atol=0.05)


def test_bad_inputs_get_clear_errors():
    joints = load("02_turn_in_place")["joints"]
    with pytest.raises(ValueError, match=r"joints: expected shape \(T, 22, 3\)"):
        rep.joints_to_features(joints[:, :21])
    with pytest.raises(ValueError, match="at least 2 frames"):
        rep.joints_to_features(joints[:1])
    bad = joints.copy()
    bad[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match="joints: contains NaN"):
        rep.joints_to_features(bad)
    collapsed = joints.copy()
    collapsed[5:8, 4] = collapsed[5:8, 1]  # left knee on the left hip: a zero-length thigh
    with pytest.raises(ValueError, match=r"joints: zero-length bone ending at 'L_knee' at frames \[5, 6, 7\]"):
        rep.joints_to_features(collapsed)
    with pytest.raises(ValueError, match=r"joints \(frame 0\): zero-length bones ending at \['L_knee'\]"):
        rep.uniform_skeleton(collapsed[5:], rep.target_offsets())
    no_facing = joints.copy()
    # Hips and shoulders straight above/below the pelvis: the across vector is vertical.
    no_facing[:, [1, 2, 16, 17]] = no_facing[:, [0]] + np.array([[-0.05], [-0.08], [0.4], [0.45]]) * [0.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="joints: no facing direction"):
        rep.joints_to_features(no_facing)
    with pytest.raises(ValueError, match="feet_thre"):
        rep.joints_to_features(joints, feet_thre=-1.0)
    with pytest.raises(ValueError, match="target_joints0: zero-length bones"):
        rep.joints_to_features(joints, target_joints0=np.zeros((22, 3)))
    with pytest.raises(ValueError, match=r"features: expected shape \(\.\.\., T, 263\)"):
        rep.features_to_joints(np.zeros((5, 251)))
    with pytest.raises(ValueError, match="features\\[1\\]"):
        rep.mean_std([np.zeros((3, 263)), np.zeros((3, 262))])
    with pytest.raises(ValueError, match="skeleton='smpl'"):
        rep.joints_to_features(joints, skeleton="smpl")
