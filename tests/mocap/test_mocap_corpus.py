"""Every file of the shared CMU and Bandai Namco data imports, except the known failures (slow: ~20 s)."""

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
    # CMU's 35.asf is in no available source: its 9 AMC trials cannot be read, and nothing else fails.
    expected = [
        f"{SHARED / 'cmu' / 'asf_amc' / '35' / f'35_{t}.amc.xz'}: no skeleton: 35.asf not found next to it"
        for t in range(18, 27)
    ]
    assert report.failures == expected
    rigs = Counter(r.rig for r in report.results)
    # testdata/ repeats 02_03 (AMC, MB, Daz), 93_06, 131_01 (AMC, Max)
    assert rigs == {
        "cmu_asf": 223 + 3,
        "cmu_daz": 56 + 1,
        "cmu_amc2bvh": 2,
        "cmu_max": 3 + 1,
        "cmu_mb": 3 + 1,
        "bandai_namco": 45,
    }
    rates = Counter((r.source_fps, r.fps_source) for r in report.results if r.rig != "bandai_namco")
    assert rates == {(120.0, "table"): 291, (60.0, "table"): 2}  # 93_06, twice


@needs_data
def test_check_command_on_a_small_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(SHARED / "cmu" / "testdata")]) == 0
    out = capsys.readouterr().out
    assert "cmu_asf: 3 files" in out and "imported 6 files, failed 0" in out
