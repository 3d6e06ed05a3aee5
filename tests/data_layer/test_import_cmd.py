"""``mdd import`` and the CLI's error handling."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from mdd_core.cli import main
from mdd_core.data.humanml3d import HumanML3DFolder

MOCAP = Path(__file__).resolve().parents[1] / "data" / "mocap"


def test_import_goes_on_past_a_malformed_file(tmp_path, capsys) -> None:
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(MOCAP / "cmu" / "93_06.amc", src)
    shutil.copy(MOCAP / "cmu" / "93.asf", src)
    broken = (MOCAP / "cmu" / "bvh_daz" / "02_03.bvh").read_text()
    (src / "77_01.bvh").write_text(broken[: len(broken) // 2])  # truncated mid-motion
    (tmp_path / "caps.tsv").write_text("93_06\ta person walks forward and stops.\n")
    code = main(["import", str(src), "--out", str(tmp_path / "ds"), "--captions", str(tmp_path / "caps.tsv"),
                 "--licence", "CMU", "--commercial", "--fps", "60"])  # fmt: skip
    assert code == 0
    err = capsys.readouterr().err
    failed = [line for line in err.splitlines() if line.startswith("failed:")]
    assert len(failed) == 1 and "77_01.bvh" in failed[0]
    ds = HumanML3DFolder(tmp_path / "ds")
    ids = ds.ids("train") + ds.ids("val") + ds.ids("test")
    assert sorted(ids) == ["93_06_00", "M93_06_00"]
    assert ds.load_captions("93_06_00")[0].text == "a person walks forward and stops."
    assert ds.load_captions("93_06_00")[0].tokens[:2] == ("a/DET", "person/NOUN")
    assert (tmp_path / "ds" / "failures.txt").read_text().count("77_01.bvh") == 1


def test_import_with_nothing_importable_writes_nothing(tmp_path, capsys) -> None:
    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    assert main(["import", str(tmp_path / "bad.bvh"), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("mdd import: error:") and "no file could be imported" in err[-1]
    assert not (tmp_path / "ds").exists()


def test_cli_errors_are_one_line_with_exit_code_2(tmp_path, capsys) -> None:
    assert main(["import", str(tmp_path / "missing"), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: no such file or folder" in err[0]
    assert main(["corpus", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "c")]) == 2


def test_cli_help_lists_commands(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for command in ("import", "corpus", "train-vq", "tokenize", "generate"):
        assert command in out


def _two_takes(tmp_path: Path) -> Path:
    """93_06 (AMC, 402 frames at 60 fps: one clip) and a Bandai Namco take of 20 frames (no clip)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("93_06.amc", "93.asf"):
        shutil.copy(MOCAP / "cmu" / name, src)
    shutil.copy(MOCAP / "bandai_namco" / "dataset-1_dash_normal_001.bvh", src / "short.bvh")
    return src


def test_import_reports_files_too_short_for_a_clip_and_prints_findings(tmp_path, capsys) -> None:
    src = _two_takes(tmp_path)
    code = main(["import", str(src), "--out", str(tmp_path / "ds"), "--no-mirror", "--floor", "--fps", "60"])
    assert code == 0
    captured = capsys.readouterr()
    assert "1 clips from 1 files (1 imported but too short for a clip, 0 failed)" in captured.out
    assert "short.bvh: no clip: 7 frames at 20 fps (0.3 s), shorter than the 40-frame minimum" in captured.err
    assert "rig bandai_namco (detected from the joint names)" in captured.err and "up axis y (inferred" in captured.err
    assert "floor: moved" in captured.err
    assert "short.bvh: no clip" in (tmp_path / "ds" / "failures.txt").read_text()


@pytest.mark.parametrize(
    ("option", "message"),
    [(["--unit", "furlong"], "--unit 'furlong': expected m, cm"), (["--up", "w"], "--up: 'w' is not an axis"),
     (["--rig", "nope"], "--rig 'nope': unknown preset")],
)  # fmt: skip
def test_bad_import_options_fail_once_with_exit_code_2(tmp_path, capsys, option, message) -> None:
    src = _two_takes(tmp_path)
    assert main(["import", str(src), "--out", str(tmp_path / "ds"), "--fps", "60", *option]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "ds").exists()
