"""HDM05 (ASF/AMC, one skeleton per actor) and ACCAD (30 fps BVH) import as they are, on real files."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from mdd_core.errors import MotionFormatError
from mdd_core.mocap import detect_rig, import_file, load_motion, read_bvh, to_smpl22
from mdd_core.mocap.convert import figure_height, find_asf
from mdd_core.mocap.hdm05 import HDM05Name, parse_hdm05_name
from mdd_core.skeleton import SMPL22_JOINT_NAMES

J = SMPL22_JOINT_NAMES.index
DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"
HOP = DATA / "hdm05" / "amc" / "HDM_bd_hopBothLegs1hops_001_120.amc.xz"
SKIP = DATA / "accad" / "Male1_bvh" / "Male1_A13_Skipping.bvh.xz"
SHARED = Path(os.environ.get("MDD_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data"))


def test_hdm05_names() -> None:
    assert parse_hdm05_name(HOP) == HDM05Name("bd", "hopBothLegs1hops", 1, 120.0)
    assert parse_hdm05_name("HDM_tr_elbowToKnee1RepsLelbowStart_007_120.amc") == HDM05Name(
        "tr", "elbowToKnee1RepsLelbowStart", 7, 120.0
    )
    assert parse_hdm05_name("02_03.amc") is None


def test_hdm05_skeleton_is_the_actors_in_the_sibling_asf_folder() -> None:
    assert find_asf(HOP) == (DATA / "hdm05" / "asf" / "HDM_bd.asf.xz").resolve()


def test_hdm05_missing_skeleton_names_the_actors_file(tmp_path: Path) -> None:
    amc = tmp_path / HOP.name
    shutil.copy(HOP, amc)
    with pytest.raises(MotionFormatError, match=r"HDM_bd\.asf") as err:
        load_motion(amc)
    assert str(amc) in str(err.value)


def test_hdm05_clip_imports_upright_at_human_height_with_its_duration() -> None:
    motion = load_motion(HOP)
    assert motion.rig.name == "cmu_asf" and motion.unit_source == "asf"
    assert (motion.fps, motion.fps_source) == (120.0, "file name")
    assert motion.num_frames == 82  # the AMC's frames (manifest.tsv), none dropped
    joints = to_smpl22(motion)
    assert 1.65 <= figure_height(joints[0]) <= 1.8  # actor bd: 1.72 m
    assert np.all(joints[:, J("head"), 1] - joints[:, J("pelvis"), 1] > 0.4)
    take = import_file(HOP)
    assert len(take.joints) == len(range(0, 82, 6))  # 0.68 s at 20 fps
    feet = np.minimum(take.joints[:, J("L_ankle"), 1], take.joints[:, J("R_ankle"), 1])
    assert feet.max() - feet.min() > 0.05  # a hop leaves the floor


def test_accad_rig_is_a_known_preset() -> None:
    data = read_bvh(SKIP)
    assert detect_rig(data.names).name == "accad"
    assert data.header_fps == 30.0 and data.num_frames == 114


def test_accad_take_imports_upright_at_human_height_with_its_duration() -> None:
    motion = load_motion(SKIP)
    assert (motion.rig.name, motion.fps, motion.fps_source, motion.dropped_tpose) == ("accad", 30.0, "header", False)
    joints = to_smpl22(motion)
    assert 1.8 <= figure_height(joints[0]) <= 1.95
    assert np.all(joints[:, J("head"), 1] - joints[:, J("pelvis"), 1] > 0.4)
    take = import_file(SKIP)
    seconds = (len(take.joints) - 1) / 20.0
    assert abs(seconds - (114 - 1) / 30.0) < 0.05  # 3.8 s, resampled 30 -> 20 fps
    # skipping goes forward: the pelvis travels along the direction the person faces
    travel = take.joints[-1, J("pelvis")] - take.joints[0, J("pelvis")]
    assert np.linalg.norm(travel[[0, 2]]) > 2.0


@pytest.mark.skipif(not (SHARED / "hdm05").is_dir(), reason=f"shared mocap data not at {SHARED}")
def test_every_hdm05_actor_and_some_accad_takes_in_the_shared_data() -> None:
    heights = {}
    for asf in sorted((SHARED / "hdm05" / "asf").glob("HDM_*.asf.xz")):
        actor = asf.name.split("_")[1].split(".")[0]
        amc = sorted((SHARED / "hdm05" / "amc").glob(f"HDM_{actor}_squat1Reps_*.amc.xz"))[0]
        joints = to_smpl22(load_motion(amc))
        heights[actor] = figure_height(joints[0])
        assert np.all(joints[:, J("head"), 1] > joints[:, J("pelvis"), 1])
    assert set(heights) == {"bd", "bk", "dg", "mm", "tr"}
    assert all(1.65 <= h <= 1.95 for h in heights.values()), heights
    for name in ("Male1_A1_Stand", "Male1_B3_Walk", "Male1_A11_CrawlForward", "Male1_C03_Run"):
        motion = load_motion(SHARED / "accad" / "Male1_bvh" / f"{name}.bvh.xz")
        joints = to_smpl22(motion)
        assert motion.rig.name == "accad" and motion.fps == 30.0
        assert 1.8 <= figure_height(joints[0]) <= 1.95
        lying = name.endswith("CrawlForward")
        head_above = joints[:, J("head"), 1] - joints[:, J("pelvis"), 1]
        assert (head_above.mean() < 0.3) if lying else np.all(head_above > 0.4), name


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "hdm05").is_dir(), reason=f"shared mocap data not at {SHARED}")
def test_every_hdm05_and_accad_file_imports() -> None:
    from collections import Counter

    from mdd_core.mocap.check import check_folders

    report = check_folders([SHARED / "hdm05", SHARED / "accad"])
    assert report.failures == []
    assert Counter((r.rig, r.source_fps, r.fps_source) for r in report.results) == {
        ("cmu_asf", 120.0, "file name"): 287,
        ("accad", 30.0, "header"): 69,
    }
