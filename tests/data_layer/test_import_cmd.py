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
