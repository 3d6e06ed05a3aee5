"""HDM05 and ACCAD in the corpus: label captions, joined cuts, licences, splits; on the real test files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mdd_core.cli import main
from mdd_core.data.captions import swap_left_right
from mdd_core.data.corpus import build_corpus, held_sources
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.data.label_captions import ACCAD_LABELS, HDM05_LABELS, accad_label, label_captions, times_phrase
from mdd_core.data.labelled_sets import join_contiguous, load_accad, load_hdm05, pack_cuts
from mdd_core.mocap.hdm05 import parse_hdm05_name
from mdd_core.mocap.textio import base_name

DATA = Path(__file__).resolve().parents[1] / "data" / "mocap"  # cmu/, hdm05/, accad/ test files


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as f:
        return list(csv.DictReader(f, delimiter="\t"))


@pytest.fixture(scope="module")
def mixed_corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """CMU, HDM05 and ACCAD test files in one corpus, built by the project's own command."""
    out = tmp_path_factory.mktemp("mixed") / "corpus"
    assert held_sources(DATA) == ("cmu", "hdm05", "accad")
    assert main(["corpus", "--data", str(DATA), "--out", str(out)]) == 0
    return out


def test_label_captions_are_deterministic_humanml3d_style_sentences() -> None:
    caps = label_captions("hdm05", "squat1Reps", 2)
    assert caps == label_captions("hdm05", "squat1Reps", 2) and len(caps) == 3
    assert caps[0] == "a person squats down and stands back up twice."
    assert all(c.endswith(".") and c == c.lower() for c in caps)
    assert [c.split()[0] for c in label_captions("accad", "CrawlForward")] == ["a", "someone", "the"]
    assert times_phrase(1) == "" and times_phrase(3) == " three times" and times_phrase(12) == " 12 times"
    with pytest.raises(ValueError, match="no caption templates"):
        label_captions("hdm05", "cartwheelLeft")
    # mirrored clips: the corpus swaps sides in the label sentences like in every other caption
    kick = label_captions("hdm05", "kickLFront1Reps")[0]
    assert swap_left_right(kick) == "a person kicks forward with the right leg."
    assert "clockwise" in swap_left_right(label_captions("hdm05", "jogLeftCircle4StepsRstart")[1]).split()


def test_every_label_in_the_shared_data_has_templates(shared_data: Path) -> None:
    hdm = {parse_hdm05_name(p).label for p in (shared_data / "hdm05" / "amc").glob("*.amc.xz")}
    accad = {accad_label(base_name(p)) for p in (shared_data / "accad" / "Male1_bvh").glob("*.bvh.xz")}
    assert len(hdm) == 11 and hdm <= set(HDM05_LABELS)
    assert len(accad) == 69 and accad <= set(ACCAD_LABELS)


def test_join_contiguous_and_pack_cuts() -> None:
    a = np.zeros((5, 22, 3))
    b = np.concatenate([a[-1:], np.ones((3, 22, 3))])  # starts with a's last frame
    c = np.full((4, 22, 3), 7.0)  # does not
    joined = join_contiguous([(1, a), (2, b), (3, c), (5, c)])
    assert [n for n, _, _ in joined] == [[1, 2], [3], [5]]
    assert len(joined[0][1]) == 5 + 3 and joined[0][2] == [0, 4]
    # whole cuts, at most max_len; a short remainder joins the previous window when it fits
    assert pack_cuts([0, 30, 60, 90], 100, max_len=70, min_len=20) == [(0, 60, 2), (60, 100, 2)]
    assert pack_cuts([0, 30], 45, max_len=40, min_len=20) == [(0, 30, 1)]  # the 15-frame rest is dropped
    assert pack_cuts([0], 10, max_len=196, min_len=40) == []


def test_hdm05_cuts_of_one_take_are_joined_and_counted() -> None:
    hdm = load_hdm05(DATA / "hdm05")
    assert (hdm.takes_found, hdm.takes_imported, hdm.takes_joined, hdm.failures) == (3, 3, 1, [])
    (window,) = hdm.windows
    assert window.take_id == "HDM_bd_hopBothLegs1hops_001-003" and window.split_unit == "bd"
    # 82 + 81 + 84 frames at 120 fps, two shared frames: 245 frames -> 41 at 20 fps (each cut alone < 40)
    assert (window.start, window.end) == (0, 41) and window.joints.shape == (41, 22, 3)
    assert window.captions[0] == "a person hops on both legs three times."


def test_accad_take_gets_label_captions() -> None:
    accad = load_accad(DATA / "accad")
    (window,) = accad.windows
    assert window.label == "Skipping" and window.split_unit == "Male1_A13_Skipping"
    assert window.captions == label_captions("accad", "Skipping")
    assert window.end - window.start == 76  # 114 frames at 30 fps -> 76 at 20


def test_mixed_corpus_index_licences_and_splits(mixed_corpus: Path) -> None:
    rows = _rows(mixed_corpus / "corpus_index.tsv")
    by_source: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        by_source.setdefault(r["source"], []).append(r)
    assert set(by_source) == {"cmu", "hdm05", "accad"}
    tags = {s: {r["licence"] for r in rs} for s, rs in by_source.items()}
    assert tags == {"cmu": {"CMU (free, no resale)"}, "hdm05": {"CC BY-SA 3.0"}, "accad": {"CC BY 3.0 (second-hand)"}}
    unit_split: dict[tuple[str, str], set[str]] = {}
    for r in rows:
        unit_split.setdefault((r["source"], r["split_unit"]), set()).add(r["split"])
    assert all(len(s) == 1 for s in unit_split.values())  # split by subject / actor / take, never by clip
    assert {r["split_unit"] for r in by_source["hdm05"]} == {"bd"}
    assert {r["split_unit"] for r in by_source["accad"]} == {"Male1_A13_Skipping"}

    info = json.loads((mixed_corpus / "dataset.json").read_text(encoding="utf-8"))
    assert info["commercial_use"] is True and info["name"] == "cmu_hdm05_accad"
    for credit in ("mocap.cs.cmu.edu", "obtained from HDM05", "ACCAD", "Ohio State University"):
        assert credit in info["acknowledgement"]
    assert "CC BY-SA 3.0" in info["licence"] and "Share-alike" in info["licence"]
    sources = {s["name"].split()[0]: s for s in info["sources"]}
    assert sources["HDM05"]["share_alike"] is True and sources["CMU"]["share_alike"] is False
    assert "second-hand" in sources["ACCAD"]["licence"] and "second-hand" in sources["ACCAD"]["note"]
    per = info["statistics"]["per_source"]
    assert per["hdm05"]["clips"] == 2 and per["accad"]["clips"] == 2  # one window each, with its mirror
    assert per["hdm05"]["takes_after_joining"] == 1


def test_mixed_corpus_captions_tagged_with_origin_and_mirrored(mixed_corpus: Path) -> None:
    caps = _rows(mixed_corpus / "captions.tsv")
    origins = {(c["clip_id"], c["origin"]) for c in caps}
    hop = "HDM_bd_hopBothLegs1hops_001-003_00"
    assert {(hop, "hdm05_label"), (hop, "motion"), ("Male1_A13_Skipping_00", "accad_label")} <= origins
    ds = HumanML3DFolder(mixed_corpus)
    texts = [c.text for c in ds.load_captions(hop)]
    assert texts[:3] == label_captions("hdm05", "hopBothLegs1hops", 3)
    assert [c.text for c in ds.load_captions(f"M{hop}")] == [swap_left_right(t) for t in texts]
    assert ds.load_motion(hop).shape == (40, 263)  # 41 frames -> 40 feature rows


def test_source_cmu_still_builds_cmu_alone(tmp_path: Path) -> None:
    out = tmp_path / "cmu_only"
    build_corpus(DATA, out, sources=("cmu",))
    assert {r["source"] for r in _rows(out / "corpus_index.tsv")} == {"cmu"}
    info = json.loads((out / "dataset.json").read_text(encoding="utf-8"))
    assert info["name"] == "cmu" and [s["name"] for s in info["sources"]] == [
        "CMU Graphics Lab Motion Capture Database"
    ]
    assert main(["corpus", "--data", str(DATA / "hdm05"), "--source", "accad", "--out", str(tmp_path / "x")]) == 2


def test_a_model_trained_on_the_mix_records_every_credit_and_share_alike(mixed_corpus: Path) -> None:
    from mdd_core.diffusion.data import Source, training_data_record

    info = HumanML3DFolder(mixed_corpus).info
    (record,) = training_data_record([Source(info.name, info, 1.0, 0.05, [], [])])
    assert "obtained from HDM05" in record["acknowledgement"] and "ACCAD" in record["acknowledgement"]
    assert [s["share_alike"] for s in record["sources"]] == [False, True, False]
    assert json.loads(json.dumps(record)) == record  # goes into model_index.json as it is
