"""ASF/AMC parsing and forward kinematics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.mocap.asf_amc import amc_world_positions, read_amc, read_asf
from mdd_core.mocap.bvh import bvh_world_positions, read_bvh

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"
TAKES = [("02", "02_03.amc", 173), ("93", "93_06.amc", 402), ("131", "131_01.amc.xz", 994), ("16", "16_02.amc.xz", 466)]


@pytest.mark.parametrize(("subject", "amc", "frames"), TAKES, ids=[t[1] for t in TAKES])
def test_every_test_amc_parses(subject: str, amc: str, frames: int) -> None:
    skeleton = read_asf(CMU / f"{subject}.asf")
    motion = read_amc(CMU / amc, skeleton)
    assert motion.num_frames == frames
    np.testing.assert_array_equal(motion.frame_numbers, np.arange(1, frames + 1))
    for name, bone in skeleton.bones.items():
        if bone.dof:
            assert motion.values[name].shape == (frames, len(bone.dof))
    positions = amc_world_positions(skeleton, motion)
    assert positions.shape == (frames, len(skeleton.point_names()), 3) and np.isfinite(positions).all()


def test_asf_fields() -> None:
    sk = read_asf(CMU / "02.asf")  # CRLF file
    assert sk.length_unit == 0.45 and sk.angles_in_degrees
    assert sk.metres_per_unit == pytest.approx(0.0254 / 0.45)
    assert sk.root_order == ("TX", "TY", "TZ", "RX", "RY", "RZ") and sk.root_axis == "XYZ"
    assert len(sk.bones) == 30 and sk.bone_order()[0] == "lhipjoint"
    femur = sk.bones["lfemur"]
    assert femur.dof == ("rx", "ry", "rz") and femur.limits.shape == (3, 2)
    np.testing.assert_allclose(femur.axis, [0, 0, 20])
    assert sk.bones["lfoot"].dof == ("rx", "rz")
    assert sk.parent_of()["lfemur"] == "lhipjoint" and sk.children["thorax"] == ["lowerneck", "lclavicle", "rclavicle"]


def test_amc_values_as_written() -> None:
    sk = read_asf(CMU / "02.asf")
    motion = read_amc(CMU / "02_03.amc", sk)
    np.testing.assert_allclose(motion.values["root"][0], [9.28722, 16.95, -34.2762, 8.20944, 3.39386, 1.16184])
    np.testing.assert_allclose(motion.values["lfoot"][0], [27.8165, 8.16614])


def test_fk_matches_the_motionbuilder_bvh_of_the_same_take() -> None:
    """ASF conventions checked against cgspeed's conversion: legs and spine agree within 1e-4 units."""
    sk = read_asf(CMU / "02.asf")
    amc = amc_world_positions(sk, read_amc(CMU / "02_03.amc", sk))
    bvh = read_bvh(CMU / "bvh_mb" / "02_03.bvh")
    mb = bvh_world_positions(bvh)[1:]  # frame 0 is the added T-pose
    pairs = {
        "root": "Hips",
        "lfemur": "LeftUpLeg",
        "ltibia": "LeftLeg",
        "lfoot": "LeftFoot",
        "ltoes": "LeftToeBase",
        "rtibia": "RightLeg",
        "rtoes": "RightToeBase",
        "upperback": "Spine",
        "thorax": "Spine1",
    }
    names = sk.point_names()
    for bone, joint in pairs.items():
        d = np.linalg.norm(amc[:, names.index(bone)] - mb[:, bvh.names.index(joint)], axis=-1)
        assert d.max() < 1e-4, (bone, d.max())


def test_radians_amc_equals_degrees_amc(tmp_path: Path) -> None:
    sk = read_asf(CMU / "02.asf")
    degrees = read_amc(CMU / "02_03.amc", sk)
    lines = (CMU / "02_03.amc").read_text().splitlines()[: 3 + 6 * 30]  # header + 6 frames
    out = []
    for line in lines:
        words = line.split()
        if line.strip() == ":DEGREES":
            out.append(":RADIANS")
        elif len(words) > 1 and not line.startswith("#"):
            values = [float(w) for w in words[1:]]
            if words[0] == "root":
                values[3:] = list(np.deg2rad(values[3:]))
            else:
                values = list(np.deg2rad(values))
            out.append(" ".join([words[0]] + [repr(v) for v in values]))
        else:
            out.append(line)
    path = tmp_path / "02_03.amc"
    path.write_text("\n".join(out) + "\n")
    radians = read_amc(path, sk)
    frames = radians.num_frames
    assert frames == 6
    np.testing.assert_array_equal(radians.frame_numbers, np.arange(1, frames + 1))
    for name, values in radians.values.items():
        np.testing.assert_allclose(values, degrees.values[name][:frames], atol=1e-9)
