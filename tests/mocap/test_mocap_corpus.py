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
    # 15 AMC takes are partial uploads: their frames keep the original numbers (120..482), which the
    # reader refuses (it wants frames counted from 1); everything else imports.
    partial = {"32": ("01", "02"), "35": ("01", "02", "05", "09", "10", "11", "12", "13", "30"),
               "38": ("02",), "39": ("08", "12"), "55": ("04",)}
    amc = SHARED / "cmu" / "asf_amc"
    expected = sorted(f"{amc / s / f'{s}_{t}.amc.xz'}:4: frame number" for s, ts in partial.items() for t in ts)
    assert sorted(f.split(" frame number")[0] + " frame number" for f in report.failures) == expected
    assert all("expected 1 (AMC counts from 1)" in f for f in report.failures)
    rigs = Counter(r.rig for r in report.results)
    # testdata/ repeats 02_03 (AMC, MB, Daz), 93_06, 131_01 (AMC, Max)
    assert rigs == {
        "cmu_asf": 274 + 3,
        "cmu_daz": 91 + 1,
        "cmu_amc2bvh": 2,
        "cmu_max": 3 + 1,
        "cmu_mb": 14 + 1,
        "bandai_namco": 45,
    }
    rates = Counter((r.source_fps, r.fps_source) for r in report.results if r.rig != "bandai_namco")
    assert rates == {(120.0, "table"): 360, (60.0, "table"): 30}  # 93_06 twice, salsa 60_*/61_*


@needs_data
def test_check_command_on_a_small_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(SHARED / "cmu" / "testdata")]) == 0
    out = capsys.readouterr().out
    assert "cmu_asf: 3 files" in out and "imported 6 files, failed 0" in out
