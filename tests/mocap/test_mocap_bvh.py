"""BVH parsing and forward kinematics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mdd_core.mocap.bvh import bvh_world_positions, parse_bvh_text, read_bvh

DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"
BVH_FILES = sorted(p for p in DATA.rglob("*") if p.name.endswith((".bvh", ".bvh.xz")))

TWO_JOINTS = """HIERARCHY
ROOT Base
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 1 0 0
    CHANNELS 4 Yrotation Xposition Zrotation Xrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.05
0 0 0 0 0 0 0 1 0 0
10 0 0 90 0 0 0 3 0 0
"""


@pytest.mark.parametrize("path", BVH_FILES, ids=lambda p: p.name)
def test_every_test_bvh_parses(path: Path) -> None:
    data = read_bvh(path)
    assert data.motion.shape == (data.num_frames, data.num_channels)
    assert data.num_frames > 0 and np.isfinite(data.motion).all()
    assert len(data.names) == len(data.parents) == len(data.offsets) == len(data.channels)
    assert all(p < j for j, p in enumerate(data.parents))
    positions = bvh_world_positions(data)
    assert positions.shape == (data.num_frames, len(data.names), 3) and np.isfinite(positions).all()


def test_known_files_structure() -> None:
    mb = read_bvh(DATA / "cmu" / "bvh_mb" / "02_03.bvh")
    assert (mb.num_frames, len(mb.names) - int(mb.is_end_site.sum()), mb.num_channels) == (174, 31, 96)
    assert mb.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    daz = read_bvh(DATA / "cmu" / "bvh_daz" / "02_03.bvh")  # 'Frames:' followed by a tab
    assert (daz.num_frames, daz.num_channels) == (174, 132)
    assert daz.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    mx = read_bvh(DATA / "cmu" / "bvh_max" / "131_01.bvh.xz")
    assert mx.channels[mx.names.index("LeftShoulder")] == ("Zrotation", "Xrotation", "Yrotation")
    assert mx.header_fps == 120.0  # '.0083333' rounded
    bandai = read_bvh(DATA / "bandai_namco" / "dataset-2_raise-up-both-hands_normal_001.bvh")
    assert bandai.num_channels == 22 * 6 and bandai.header_fps == 30.0


def test_forward_kinematics_by_hand() -> None:
    data = parse_bvh_text(TWO_JOINTS)
    assert data.names == ["Base", "Arm", "Arm_end"]
    assert data.channels[1] == ("Yrotation", "Xposition", "Zrotation", "Xrotation")
    p = bvh_world_positions(data)
    # frame 0: root at its position channels (0, 0, 0), Arm 1 along x, its end 2 up from it
    np.testing.assert_allclose(p[0], [[0, 0, 0], [1, 0, 0], [1, 2, 0]], atol=1e-12)
    # frame 1: root at x=10 rotated 90 deg about Z; Arm's Xposition channel 3 replaces its offset x
    np.testing.assert_allclose(p[1], [[10, 0, 0], [10, 3, 0], [8, 3, 0]], atol=1e-12)


def test_rotation_order_follows_channel_order() -> None:
    # Zrotation then Xrotation (Rz @ Rx) differs from the reverse order on the same angles.
    def end_of(order: str) -> np.ndarray:
        a, b = order.split()
        text = (
            f"HIERARCHY\nROOT R\n{{\nOFFSET 0 0 0\nCHANNELS 2 {a} {b}\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n"
            "MOTION\nFrames: 1\nFrame Time: 0.1\n90 90\n"
        )
        return bvh_world_positions(parse_bvh_text(text))[0, 1]

    np.testing.assert_allclose(end_of("Zrotation Xrotation"), [0, 0, 1], atol=1e-12)  # Rz @ Rx @ y = Rz @ z = z
    np.testing.assert_allclose(end_of("Xrotation Zrotation"), [-1, 0, 0], atol=1e-12)


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"])
def test_line_endings_and_tabs(newline: str) -> None:
    text = TWO_JOINTS.replace("  ", "\t").replace("Frames: 2", "Frames:\t2")
    reference = parse_bvh_text(TWO_JOINTS)
    data = parse_bvh_text(newline.join(text.split("\n")))
    np.testing.assert_array_equal(data.motion, reference.motion)
    assert data.names == reference.names


def test_mixed_line_endings_of_the_mb_file() -> None:
    raw = (DATA / "cmu" / "bvh_mb" / "02_03.bvh").read_bytes()
    assert b"\r\n" in raw and b"Hips\n" in raw  # really mixed
    lf = parse_bvh_text(raw.decode().replace("\r\n", "\n"))
    np.testing.assert_array_equal(lf.motion, read_bvh(DATA / "cmu" / "bvh_mb" / "02_03.bvh").motion)
