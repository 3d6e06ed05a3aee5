"""The fuzzer's findings of issue 15, each as a one-line MotionFormatError (never another exception)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.check import main as check_main
from mdd_core.mocap.convert import import_file, import_folder
from mdd_core.mocap.fuzz import cut_frames, deep_bvh

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"
MB_TEXT = cut_frames((CMU / "bvh_mb" / "02_03.bvh").read_text(), ".bvh", 60)


def _refused(path: Path, pattern: str) -> str:
    with pytest.raises(MotionFormatError) as info:
        import_file(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message and len(message) < 500, message
    assert re.search(pattern, message), message
    return message


def _bvh(tmp_path: Path, text: str, name: str = "02_03.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("old", "new", "pattern"),
    [
        ("CHANNELS 6", "CHANNELS \u00b2", r"channel count of 'Hips': '\u00b2' is not a count"),
        ("Frames: 60", "Frames: \u00b2", r"frame count '\u00b2' is not a whole number"),
        ("Frame Time: .0083333", "Frame Time: 1e-320", r"Frame Time gives inf fps, outside 1-10000 fps; pass --fps"),
        ("Frame Time: .0083333", "Frame Time: 100", r"Frame Time gives 0.01 fps, outside 1-10000 fps; pass --fps"),
        ("OFFSET 1.65674 -1.80282 0.62477", "OFFSET 1e308 1e308 1e308", r"joint positions reach \S+ file units"),
    ],
    ids=["unicode-channels", "unicode-frames", "tiny-frame-time", "huge-frame-time", "offset-1e308"],
)
def test_bvh_findings(tmp_path: Path, old: str, new: str, pattern: str) -> None:
    assert old in MB_TEXT
    _refused(_bvh(tmp_path, MB_TEXT.replace(old, new, 1)), pattern)


def test_root_far_away_and_stretched_offsets(tmp_path: Path) -> None:
    lines = MB_TEXT.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    values = lines[first + 5].split()
    lines[first + 5] = " ".join(["1e300"] + values[1:])
    _refused(_bvh(tmp_path, "\n".join(lines) + "\n"), r"joint positions reach 1e\+300 file units")
    # an offset of 1e5 units (5.6 km) on the left forearm: an arm no body has
    text = re.sub(r"(JOINT LeftForeArm\s*\{\s*OFFSET)\s+\S+", r"\1 1e5", MB_TEXT, count=1)
    assert text != MB_TEXT
    _refused(_bvh(tmp_path, text), r"a joint is 5.64e\+03 m from the pelvis at frame \d+ \(at most 2.5 m\)")


def test_deep_hierarchy_is_parsed_without_recursion(tmp_path: Path) -> None:
    _refused(_bvh(tmp_path, deep_bvh(3000), "deep.bvh"), r"unknown rig")


def test_long_tokens_are_cut_in_messages(tmp_path: Path) -> None:
    text = MB_TEXT.replace("ROOT Hips", "ROOT Hips\n" + "x" * 1_000_000, 1)
    message = _refused(_bvh(tmp_path, text), r"expected '\{', found 'xxx")
    assert "x..." in message and len(message) < 300


def test_long_take_is_capped(tmp_path: Path) -> None:
    # 60 rows that claim 1 s each would be 1200 frames: fine; the cap is four hours at 20 fps
    path = _bvh(tmp_path, MB_TEXT.replace("Frame Time: .0083333", "Frame Time: 1", 1))
    assert len(import_file(path).joints) == 58 * 20 + 1  # 59 frames after the T-pose: 58 s
    rows = MB_TEXT.splitlines()[-1]
    long_text = MB_TEXT.replace("Frames: 60", "Frames: 14460").replace("Frame Time: .0083333", "Frame Time: 1")
    _refused(_bvh(tmp_path, long_text + (rows + "\n") * 14400), r"would be \d+ frames at 20 fps \(more than 288000")


def test_folder_import_reports_each_failure_and_goes_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = _bvh(tmp_path, MB_TEXT, "02_03.bvh")
    bad = _bvh(tmp_path, MB_TEXT.replace("Frames: 60", "Frames: \u00b2"), "02_04.bvh")
    deep = _bvh(tmp_path, deep_bvh(1200), "02_05.bvh")
    results, failures = import_folder(tmp_path, fps_table={})
    assert [r.path for r in results] == [str(good)]
    assert [f.split(":")[0] for f in failures] == [str(bad), str(deep)]
    assert np.isfinite(results[0].joints).all()
    assert check_main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"FAIL {bad}:" in out and f"FAIL {deep}:" in out and "imported 1 files, failed 2" in out


def test_the_fuzzer_runs_its_mutations_on_every_seed_without_failures():
    """A short run of the README's fuzz command: every mutation (chained, as the fuzzer chains them)
    on the committed seeds imports or is refused in one line; the mutators themselves never fail."""
    from mdd_core.mocap.fuzz import run

    counts = run(300, 1, CMU.parent)
    classes = {k: v for k, v in counts.items() if "<-" not in k}
    assert set(classes) <= {"imported", "refused"}, classes
    assert sum(classes.values()) == 300 and classes.get("refused", 0) > 0


def test_the_header_mutation_survives_a_channels_line_cut_by_an_earlier_mutation():
    import random

    from mdd_core.mocap.fuzz import MUTATIONS

    text = "HIERARCHY\nROOT Hips\n{\n  CHANNELS\n}\nMOTION\n"
    for seed in range(200):  # the CHANNELS branch is taken with probability 0.1 per line visited
        MUTATIONS["header"](random.Random(seed), text)
