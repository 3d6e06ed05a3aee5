"""Every file of the shared CMU and Bandai Namco data imports (slow: ~75 s)."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest

from mdd_core.mocap.check import check_folders, main

SHARED = Path(os.environ.get("MDD_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data"))
needs_data = pytest.mark.skipif(not (SHARED / "cmu").is_dir(), reason=f"shared mocap data not at {SHARED}")


@pytest.mark.slow
@needs_data
def test_whole_shared_corpus_imports() -> None:
    report = check_folders([SHARED / "cmu", SHARED / "bandai_namco"])
    # All 362 CMU trials, the 17 partial AMC takes (numbered from e.g. 120) included.
    assert report.failures == []
    rigs = Counter(r.rig for r in report.results)
    # testdata/ repeats 02_03 (AMC, MB, Daz), 93_06, 131_01 (AMC, Max)
    assert rigs == {
        "cmu_asf": 289 + 3,
        "cmu_daz": 91 + 1,
        "cmu_amc2bvh": 2,
        "cmu_max": 3 + 1,
        "cmu_mb": 14 + 1,
        "bandai_namco": 45,
    }
    partial = {r.trial: r.start_frame for r in report.results if r.start_frame}
    # 15 of the 17 partial takes are cut at the start; 35_08 and 35_33 only at the end
    assert partial["32_01"] == 20 and partial["35_13"] > 0 and len(partial) == 15
    rates = Counter((r.source_fps, r.fps_source) for r in report.results if r.rig != "bandai_namco")
    assert rates == {(120.0, "table"): 375, (60.0, "table"): 30}  # salsa 60/61, 93_06 twice


@needs_data
def test_check_command_on_a_small_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(SHARED / "cmu" / "testdata")]) == 0
    out = capsys.readouterr().out
    assert "cmu_asf: 3 files" in out and "imported 6 files, failed 0" in out
