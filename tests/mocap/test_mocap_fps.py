"""True frame rates: fps.tsv tables, trial ids, the order of sources."""

from __future__ import annotations

from pathlib import Path

import pytest

from mdd_core.mocap.fps import find_fps_table, read_fps_table, resolve_fps, trial_id

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"


def test_trial_ids() -> None:
    assert trial_id("x/02_03.bvh.xz") == "02_03"
    assert trial_id("131_01.amc") == "131_01"
    assert trial_id("dataset-1_walk_normal_001.bvh") is None


def test_table_and_lookup() -> None:
    assert find_fps_table(CMU / "bvh_mb" / "02_03.bvh") == CMU / "fps.tsv"
    table = read_fps_table(CMU / "fps.tsv")
    assert table == {"02_03": 120.0, "16_02": 120.0, "93_06": 60.0, "131_01": 120.0}
    assert resolve_fps(CMU / "93_06.amc") == (60.0, "table")
    assert resolve_fps(CMU / "93_06.amc", fps=30) == (30.0, "argument")
    assert resolve_fps(CMU / "93_06.amc", fps_table={}, header_fps=120.0) == (120.0, "header")
    with pytest.raises(ValueError, match=r"frame rate is unknown"):
        resolve_fps(CMU / "93_06.amc", fps_table={})
    with pytest.raises(ValueError, match=r"fps=0"):
        resolve_fps(CMU / "93_06.amc", fps=0)


def test_malformed_tables(tmp_path: Path) -> None:
    bad = tmp_path / "fps.tsv"
    bad.write_text("trial\trate\n02_03\t120\n")
    with pytest.raises(ValueError, match=r"fps.tsv: an fps table needs tab-separated columns 'trial' and 'fps'"):
        read_fps_table(bad)
    bad.write_text("trial\tfps\n02_03\tfast\n")
    with pytest.raises(ValueError, match=r"fps.tsv:2: fps 'fast' is not a number"):
        read_fps_table(bad)
