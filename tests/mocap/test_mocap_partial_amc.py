"""Partial AMC takes (frames cut at the start) keep their own frame numbers and stay aligned."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mdd_core.data.cmu_tables import HumanML3DClip
from mdd_core.data.corpus import _windows
from mdd_core.errors import MotionFormatError
from mdd_core.mocap.asf_amc import read_amc, read_asf
from mdd_core.mocap.convert import grid_alignment, import_file, resample

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"


def _cut_amc(tmp_path: Path, first: int, last: int | None = None) -> Path:
    """02_03.amc with only frames first..last (original numbers kept), next to a copy of 02.asf."""
    lines = (CMU / "02_03.amc").read_text().splitlines()
    header = [line for line in lines[:3]]
    frames: list[list[str]] = []
    for line in lines[3:]:
        if line.strip().isascii() and line.strip().isdigit():
            frames.append([line])
        else:
            frames[-1].append(line)
    kept = frames[first - 1 : last]
    shutil.copy(CMU / "02.asf", tmp_path / "02.asf")
    path = tmp_path / "02_03.amc"
    path.write_text("\n".join(header + [line for f in kept for line in f]) + "\n")
    return path


def test_partial_amc_reads_with_its_own_numbers(tmp_path: Path) -> None:
    path = _cut_amc(tmp_path, 20, 150)
    motion = read_amc(path, read_asf(tmp_path / "02.asf"))
    np.testing.assert_array_equal(motion.frame_numbers, np.arange(20, 151))
    assert motion.first_frame == 19


@pytest.mark.parametrize("first", [2, 7, 20, 23])
def test_partial_take_joints_are_the_whole_take_joints_on_the_same_grid(tmp_path: Path, first: int) -> None:
    whole = import_file(CMU / "02_03.amc", fps=120)
    part = import_file(_cut_amc(tmp_path, first), fps=120)
    assert part.start_frame == -(-(first - 1) // 6)  # the first 20 fps sample at or after the cut
    np.testing.assert_allclose(part.joints, whole.joints[part.start_frame :], atol=1e-6)


def test_grid_alignment_and_offset_resampling() -> None:
    assert grid_alignment(0, 120) == (0.0, 0)
    assert grid_alignment(119, 120) == (1.0, 20)
    assert grid_alignment(120, 120) == (0.0, 20)
    offset, start = grid_alignment(10, 30)  # 30 fps: 1.5 frames per sample
    assert (offset, start) == (0.5, 7)
    x = np.arange(40, dtype=float)[:, None]
    np.testing.assert_allclose(resample(x, 30, 20, offset=offset)[:3, 0], [0.5, 2.0, 3.5])
    with pytest.raises(ValueError, match="not a whole number"):
        resample(x, 120, 20, mode="stride", offset=0.5)


def test_clip_ranges_are_placed_at_the_takes_own_frames() -> None:
    clips = [HumanML3DClip("000001", "02_03", 10, 80, "train"), HumanML3DClip("000002", "02_03", 30, 100, "train")]
    # the file holds 20 fps frames 20..79: the first clip starts before it (skipped), the second is cut at 80
    assert _windows(60, clips, first=20) == [(30, 80, "000002")]
    assert _windows(60, None, first=20) == [(20, 80, None)]


def test_frame_numbers_must_be_ascii_consecutive_and_positive(tmp_path: Path) -> None:
    path = _cut_amc(tmp_path, 5, 10)
    skeleton = read_asf(tmp_path / "02.asf")
    text = path.read_text()
    cases = {
        "\n7\n": ("\n8\n", "frame number 8, expected 7 \\(AMC frames are consecutive\\)"),
        "\n5\n": ("\n0\n", "frame number 0, expected 1 or more"),
        "\n6\n": ("\n\u00b2\n", "bone '\u00b2' is not in the skeleton"),
    }
    for old, (new, message) in cases.items():
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(MotionFormatError, match=message):
            read_amc(path, skeleton)
