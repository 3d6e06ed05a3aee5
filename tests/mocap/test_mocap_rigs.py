"""Rig presets: detection, unknown rigs, Mixamo and unit inference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.asf_amc import read_asf
from mdd_core.mocap.bvh import read_bvh
from mdd_core.mocap.convert import load_motion, to_smpl22
from mdd_core.mocap.rigs import PRESETS, UnknownRigError, detect_rig
from mdd_core.skeleton import SMPL22_JOINT_NAMES

DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"
CMU = DATA / "cmu"
EXPECTED = {
    CMU / "bvh_mb" / "02_03.bvh": "cmu_mb",
    CMU / "bvh_daz" / "02_03.bvh": "cmu_daz",
    CMU / "bvh_daz" / "16_02.bvh.xz": "cmu_amc2bvh",
    CMU / "bvh_max" / "131_01.bvh.xz": "cmu_max",
    DATA / "bandai_namco" / "dataset-1_dash_normal_001.bvh": "bandai_namco",
    DATA / "bandai_namco" / "dataset-2_raise-up-both-hands_normal_001.bvh": "bandai_namco",
}

# (name, parent, offset in cm): a Mixamo-named figure about 1.7 m tall.
_MIXAMO_BONES = [
    ("Hips", None, (0, 100, 0)), ("Spine", "Hips", (0, 10, 0)), ("Spine1", "Spine", (0, 12, 0)),
    ("Spine2", "Spine1", (0, 12, 0)), ("Neck", "Spine2", (0, 16, 0)), ("Head", "Neck", (0, 10, 0)),
    ("LeftShoulder", "Spine2", (3, 12, 0)), ("LeftArm", "LeftShoulder", (12, 0, 0)),
    ("LeftForeArm", "LeftArm", (26, 0, 0)), ("LeftHand", "LeftForeArm", (25, 0, 0)),
    ("RightShoulder", "Spine2", (-3, 12, 0)), ("RightArm", "RightShoulder", (-12, 0, 0)),
    ("RightForeArm", "RightArm", (-26, 0, 0)), ("RightHand", "RightForeArm", (-25, 0, 0)),
    ("LeftUpLeg", "Hips", (9, -7, 0)), ("LeftLeg", "LeftUpLeg", (0, -42, 0)), ("LeftFoot", "LeftLeg", (0, -40, 0)),
    ("LeftToeBase", "LeftFoot", (0, -6, 12)),
    ("RightUpLeg", "Hips", (-9, -7, 0)), ("RightLeg", "RightUpLeg", (0, -42, 0)),
    ("RightFoot", "RightLeg", (0, -40, 0)), ("RightToeBase", "RightFoot", (0, -6, 12)),
]  # fmt: skip


def mixamo_bvh(prefix: str = "mixamorig:", scale: float = 1.0, frames: int = 3) -> str:
    """A small Mixamo-named BVH (root 6 channels, others ZXY), offsets in cm times ``scale``."""
    children: dict[str | None, list[str]] = {}
    for name, parent, _ in _MIXAMO_BONES:
        children.setdefault(parent, []).append(name)
    offsets = {name: off for name, _, off in _MIXAMO_BONES}
    lines = ["HIERARCHY"]

    def emit(name: str, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {prefix}{name}")
        lines.append(pad + "{")
        x, y, z = (v * scale for v in offsets[name])
        lines.append(f"{pad}  OFFSET {x:g} {y:g} {z:g}")
        chans = (
            "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
            if depth == 0
            else "3 Zrotation Xrotation Yrotation"
        )
        lines.append(f"{pad}  CHANNELS {chans}")
        for child in children.get(name, []):
            emit(child, depth + 1)
        if name not in children:
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 {5 * scale:g} 0", pad + "  }"])
        lines.append(pad + "}")

    emit("Hips", 0)
    n_channels = 6 + 3 * (len(_MIXAMO_BONES) - 1)
    lines.extend(["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"])
    for t in range(frames):
        row = [0.0] * n_channels
        row[0], row[1], row[2] = 0.0, 100 * scale, 10.0 * t * scale
        lines.append(" ".join(f"{v:g}" for v in row))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(("path", "rig"), list(EXPECTED.items()), ids=lambda v: v.name if isinstance(v, Path) else v)
def test_detects_the_rig_of_every_test_bvh(path: Path, rig: str) -> None:
    assert detect_rig(read_bvh(path).names).name == rig


def test_detects_the_asf_rig() -> None:
    assert detect_rig(read_asf(CMU / "02.asf").point_names()).name == "cmu_asf"


def test_every_preset_maps_all_22_joints() -> None:
    for preset in PRESETS.values():
        assert tuple(sorted(preset.joints)) == tuple(sorted(SMPL22_JOINT_NAMES))
        assert preset.notes


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig1:", "mixamorig_", ""])
def test_mixamo_names_and_units_in_cm(tmp_path: Path, prefix: str) -> None:
    path = tmp_path / "walk.bvh"
    path.write_text(mixamo_bvh(prefix))
    motion = load_motion(path)
    assert motion.rig.name == "mixamo" and motion.unit_source == "height" and motion.unit_m == 0.01
    assert motion.fps == 30.0 and motion.fps_source == "header"
    joints = to_smpl22(motion)
    np.testing.assert_allclose(joints[0, SMPL22_JOINT_NAMES.index("pelvis")], [0, 1.0, 0])
    np.testing.assert_allclose(joints[0, SMPL22_JOINT_NAMES.index("L_knee")], [0.09, 0.51, 0])
    np.testing.assert_allclose(joints[2, 0], [0, 1.0, 0.2])


def test_units_inferred_from_height(tmp_path: Path) -> None:
    metres = tmp_path / "m.bvh"
    metres.write_text(mixamo_bvh(scale=0.01))
    assert load_motion(metres).unit_m == 1.0
    giant = tmp_path / "giant.bvh"
    giant.write_text(mixamo_bvh(scale=7.0))
    with pytest.raises(MotionFormatError, match=r"giant.bvh: unknown units: no unit gives a figure 1.4-2.1 m tall"):
        load_motion(giant)


def test_unknown_rig_names_the_unmapped_joints(tmp_path: Path) -> None:
    text = mixamo_bvh().replace("mixamorig:LeftLeg", "mixamorig:LeftKnee").replace("mixamorig:Head", "mixamorig:Skull")
    path = tmp_path / "odd.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError) as info:
        load_motion(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "unknown rig" in message
    assert "pass --rig PRESET or --mapping FILE" in message  # the flags that fix it
    assert "the closest preset 'mixamo' cannot map SMPL joint(s) L_knee (needs LeftLeg), head (needs Head)" in message
    assert "by names and hierarchy: no joint named like a head below the chest 'mixamorig:Spine2'" in message


def test_detect_rig_raises_its_own_error() -> None:
    with pytest.raises(UnknownRigError, match=r"cannot map SMPL joint\(s\) pelvis"):
        detect_rig(["a", "b", "c"])


def test_explicit_rig_that_does_not_fit() -> None:
    with pytest.raises(
        MotionFormatError, match=r"rig 'bandai_namco' cannot map SMPL joint\(s\) L_hip \(needs UpperLeg_L\), R_hip"
    ):
        load_motion(CMU / "bvh_mb" / "02_03.bvh", rig="bandai_namco")
    with pytest.raises(ValueError, match=r"rig='nope': unknown rig preset"):
        load_motion(CMU / "bvh_mb" / "02_03.bvh", rig="nope")
