"""Malformed files get a one-line MotionFormatError that names the file and the problem."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.convert import import_folder, load_motion

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"
MB = CMU / "bvh_mb" / "02_03.bvh"
AMC = CMU / "02_03.amc"


def _expect(path: Path, pattern: str, line: bool = False) -> MotionFormatError:
    with pytest.raises(MotionFormatError) as info:
        load_motion(path, fps=120)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(str(path)), message
    assert re.search(pattern, message), message
    if line:
        assert info.value.line is not None and message.startswith(f"{path}:{info.value.line}: ")
    return info.value


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def _mb_lines() -> list[str]:
    return MB.read_text().splitlines()


def _row(lines: list[str], k: int) -> int:
    """Index of motion row k (0-based) in the MB file's lines."""
    return next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1 + k


def test_bvh_truncated_in_the_motion(tmp_path: Path) -> None:
    raw = MB.read_bytes()
    path = _write(tmp_path, "cut.bvh", raw[: int(len(raw) * 0.6)])
    _expect(path, r"truncated: last frame row has \d+ of 96 values", line=True)


def test_bvh_missing_rows(tmp_path: Path) -> None:
    lines = _mb_lines()
    path = _write(tmp_path, "short.bvh", "\n".join(lines[:-3]) + "\n")
    _expect(path, r"truncated: header declares 174 frames, file has 171 rows")


def test_bvh_truncated_in_the_hierarchy(tmp_path: Path) -> None:
    raw = MB.read_bytes()
    path = _write(tmp_path, "head.bvh", raw[:1500])
    _expect(path, r"truncated: the HIERARCHY section ends early")


def test_bvh_wrong_channel_count(tmp_path: Path) -> None:
    lines = _mb_lines()
    k = _row(lines, 5)
    lines[k] = lines[k].rsplit(" ", 1)[0]
    err = _expect(
        _write(tmp_path, "count.bvh", "\n".join(lines)),
        r"frame row has 95 values, the hierarchy has 96 channels",
        line=True,
    )
    assert err.line == k + 1


def test_bvh_nan(tmp_path: Path) -> None:
    lines = _mb_lines()
    k = _row(lines, 7)
    values = lines[k].split()
    values[10] = "nan"
    lines[k] = " ".join(values)
    err = _expect(_write(tmp_path, "nan.bvh", "\n".join(lines)), r"NaN or infinite", line=True)
    assert err.line == k + 1


def test_bvh_zero_frames(tmp_path: Path) -> None:
    lines = _mb_lines()
    k = _row(lines, 0)
    head = [("Frames: 0" if line.startswith("Frames:") else line) for line in lines[:k]]
    _expect(_write(tmp_path, "zero.bvh", "\n".join(head) + "\n"), r"zero frames", line=True)


def test_bvh_no_motion_section(tmp_path: Path) -> None:
    lines = _mb_lines()
    k = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    _expect(_write(tmp_path, "nomotion.bvh", "\n".join(lines[:k]) + "\n"), r"no MOTION section")


def test_bvh_unknown_channel(tmp_path: Path) -> None:
    text = MB.read_text().replace("Zrotation Yrotation Xrotation", "Zrotation Yrotation Wrotation", 2)
    err = _expect(_write(tmp_path, "chan.bvh", text), r"unknown channel 'Wrotation' on joint 'Hips'", line=True)
    assert err.line == 5


def test_bvh_not_a_bvh(tmp_path: Path) -> None:
    _expect(_write(tmp_path, "junk.bvh", "hello world\n"), r"not a BVH file")
    _expect(_write(tmp_path, "empty.bvh", ""), r"empty file")


def test_unknown_units(tmp_path: Path) -> None:
    import dataclasses

    from mdd_core.mocap.rigs import CMU_MB

    metres = dataclasses.replace(CMU_MB, unit_m=1.0)  # ASF units read as metres: a 30 m figure
    with pytest.raises(MotionFormatError, match=r"02_03.bvh: unknown units: .* the figure would be 3\d\.\d\d m tall"):
        load_motion(MB, rig=metres)


def _amc_lines() -> list[str]:
    return AMC.read_text().splitlines()


def _copy_asf(tmp_path: Path) -> None:
    shutil.copy(CMU / "02.asf", tmp_path / "02.asf")


def _frame_line(lines: list[str], frame: int) -> int:
    return lines.index(str(frame))


def test_amc_missing_bone(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    lines = _amc_lines()
    k = _frame_line(lines, 2)
    del lines[k + 22]  # rfemur of frame 2
    _expect(_write(tmp_path, "02_03.amc", "\n".join(lines)), r"frame 2 lacks bone\(s\) rfemur", line=True)


def test_amc_wrong_dof_count(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    lines = _amc_lines()
    k = _frame_line(lines, 3) + 1  # root of frame 3
    lines[k] = lines[k].rsplit(" ", 1)[0]
    err = _expect(
        _write(tmp_path, "02_03.amc", "\n".join(lines)), r"bone 'root' has 5 values, its dof needs 6", line=True
    )
    assert err.line == k + 1


def test_amc_bad_frame_numbering(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    lines = _amc_lines()
    lines[_frame_line(lines, 3)] = "5"
    message = r"frame number 5, expected 3 \(AMC frames are consecutive\)"
    _expect(_write(tmp_path, "02_03.amc", "\n".join(lines)), message, line=True)
    lines = _amc_lines()
    lines[_frame_line(lines, 1)] = "0"
    _expect(_write(tmp_path, "02_03.amc", "\n".join(lines)), r"frame number 0, expected 1 or more", line=True)


def test_amc_truncated(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    raw = AMC.read_bytes()
    _expect(_write(tmp_path, "02_03.amc", raw[: int(len(raw) * 0.5)]), r"truncated: ")


def test_amc_unknown_bone_and_nan(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    lines = _amc_lines()
    k = _frame_line(lines, 4) + 2
    lines[k] = lines[k].replace("lowerback", "tail")
    _expect(_write(tmp_path, "02_03.amc", "\n".join(lines)), r"bone 'tail' is not in the skeleton", line=True)
    lines = _amc_lines()
    lines[k] = "lowerback 1 inf 2"
    _expect(_write(tmp_path, "02_03.amc", "\n".join(lines)), r"NaN or infinite", line=True)


def test_amc_no_frames_and_no_skeleton(tmp_path: Path) -> None:
    _copy_asf(tmp_path)
    _expect(_write(tmp_path, "02_03.amc", ":FULLY-SPECIFIED\n:DEGREES\n"), r"no motion frames")
    lonely = tmp_path / "sub"
    lonely.mkdir()
    _expect(_write(lonely, "35_01.amc", AMC.read_text()), r"no skeleton: 35.asf not found next to it")


def test_asf_malformed(tmp_path: Path) -> None:
    text = (CMU / "02.asf").read_text()
    _write(tmp_path, "02.asf", text.split(":hierarchy")[0])
    shutil.copy(AMC, tmp_path / "02_03.amc")
    with pytest.raises(MotionFormatError, match=r"02.asf:\d+: no :hierarchy section"):
        load_motion(tmp_path / "02_03.amc", fps=120)
    _write(tmp_path, "02.asf", text.replace("lhumerus lradius", "lhumerus lulna"))
    with pytest.raises(MotionFormatError, match=r"02.asf:\d+: bone 'lulna' in :hierarchy is not defined"):
        load_motion(tmp_path / "02_03.amc", fps=120)


def test_corrupt_xz(tmp_path: Path) -> None:
    path = _write(tmp_path, "x.bvh.xz", b"\xfd7zXZ\x00garbage")
    _expect(path, r"xz")


def test_batch_goes_on_and_writes_nothing_for_failures(tmp_path: Path) -> None:
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(MB, src / "02_03.bvh")
    raw = MB.read_bytes()
    (src / "broken.bvh").write_bytes(raw[: len(raw) // 2])
    (src / "35_01.amc").write_text(AMC.read_text())  # no skeleton
    out = tmp_path / "out"
    results, failures = import_folder(src, out_dir=out, fps=120)
    assert [Path(r.path).name for r in results] == ["02_03.bvh"]
    assert len(failures) == 2 and all("\n" not in f for f in failures)
    assert failures[0].startswith(str(src / "35_01.amc")) and "no skeleton" in failures[0]
    assert failures[1].startswith(str(src / "broken.bvh")) and "truncated" in failures[1]
    # 02_03 at 20 fps has 29 frames, fewer than 40: no window, so nothing at all is written
    assert not out.exists() or not any(out.iterdir())
