"""The CMU corpus built from the shared mocap, checked on real clips."""

from __future__ import annotations

import csv
import json

import numpy as np

from mdd_core.data.corpus import assign_splits, bandai_captions
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.representation import features_to_joints, joints_to_feature_stages


def _index(root):
    with (root / "corpus_index.tsv").open(encoding="utf-8") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def test_corpus_layout_and_metadata(cmu_corpus) -> None:
    ds = HumanML3DFolder(cmu_corpus)
    info = json.loads((cmu_corpus / "dataset.json").read_text())
    assert info["caption_kind"] == "curated" and info["commercial_use"] is True
    assert "mocap.cs.cmu.edu" in info["acknowledgement"]
    stats = info["statistics"]
    assert stats["clips"] == sum(len(ds.ids(s)) for s in ("train", "val", "test"))
    assert stats["captions_by_origin"]["humanml3d"] > 0 and stats["captions_by_origin"]["motion"] > 0
    mean, std = ds.mean_std()
    assert np.isfinite(mean).all() and (std > 0).all()
    # every take imports (35.asf is in the data since 2026-12-20); the partial AMC take 32_01, whose
    # frames are numbered from 120, sits at its own 20 fps frames (from 20), not at 0
    assert (cmu_corpus / "failures.txt").read_text() == ""
    starts = [int(r["start_20fps"]) for r in _index(cmu_corpus) if r["trial"] == "32_01"]
    assert starts and min(starts) == 20


def test_split_by_subject_never_by_clip(cmu_corpus) -> None:
    rows = _index(cmu_corpus)
    split_of_subject: dict[str, set[str]] = {}
    for row in rows:
        split_of_subject.setdefault(row["subject"], set()).add(row["split"])
    assert all(len(s) == 1 for s in split_of_subject.values()), split_of_subject
    assert {next(iter(s)) for s in split_of_subject.values()} == {"train", "val", "test"}


def test_every_clip_has_a_mirror_with_swapped_captions(cmu_corpus) -> None:
    ds = HumanML3DFolder(cmu_corpus)
    ids = set(ds.ids("train") + ds.ids("val") + ds.ids("test"))
    originals = [i for i in ids if not i.startswith("M")]
    assert originals and all(f"M{i}" in ids for i in originals)
    for clip in originals:
        for cap, mcap in zip(ds.load_captions(clip), ds.load_captions(f"M{clip}"), strict=True):
            if " left" in cap.text:
                assert " right" in mcap.text
    # Mirroring negates x of the canonical root path. Not exactly: HumanML3D's IK facing vector
    # mixes hips and shoulders with opposite signs (REFERENCE A.6), which is not mirror-symmetric.
    worst = []
    for clip in sorted(originals):
        a, b = ds.load_joints(clip), ds.load_joints(f"M{clip}")
        # same pelvis height up to the target skeleton's left/right bone-length differences
        np.testing.assert_allclose(a[:, 0, 1], b[:, 0, 1], atol=0.02)
        worst.append(np.abs(a[:, 0, [0, 2]] * [-1, 1] - b[:, 0, [0, 2]]).max())
    assert np.median(worst) < 0.05, worst  # long turning paths drift further apart (IK asymmetry accumulates)
    # and the mirror turns the other way: the summed root yaw rate (feature 0) flips its sign
    turns = [(ds.load_motion(c)[:, 0].sum(), ds.load_motion(f"M{c}")[:, 0].sum()) for c in sorted(originals)]
    turning = [(t, m) for t, m in turns if abs(t) > 0.3]
    assert turning and all(t * m < 0 and abs(t + m) < 0.2 * abs(t) for t, m in turning), turning


def test_humanml3d_captions_land_on_their_clip(cmu_corpus) -> None:
    rows = {r["clip_id"]: r for r in _index(cmu_corpus)}
    with (cmu_corpus / "captions.tsv").open(encoding="utf-8") as f:
        caps = [r for r in csv.DictReader(f, delimiter="\t") if r["origin"] == "humanml3d"]
    assert caps
    for cap in caps:
        assert rows[cap["clip_id"]]["humanml3d_id"], cap  # only windows cut at HumanML3D's ranges


def test_round_trip_on_real_clips_gives_canonical_positions(cmu_corpus) -> None:
    """joints -> features -> joints gives back the canonically placed joints (target skeleton, floor 0,
    start at the origin, facing Z+) within 1e-4 m on real CMU clips."""
    rows = [r for r in _index(cmu_corpus) if not r["clip_id"].startswith("M")][:6]
    ds = HumanML3DFolder(cmu_corpus)
    for row in rows:
        feats = ds.load_motion(row["clip_id"])
        recovered = features_to_joints(feats)
        np.testing.assert_allclose(recovered, ds.load_joints(row["clip_id"]), atol=1e-5)
        assert abs(recovered[..., 1].min()) < 0.05  # floor near 0 (the last frame, dropped, may hold the min)
        np.testing.assert_allclose(recovered[0, 0, [0, 2]], 0.0, atol=1e-6)


def test_real_take_round_trip_against_feature_stages(shared_data) -> None:
    from mdd_core.mocap import import_file

    take = import_file(shared_data / "cmu" / "testdata" / "asf_amc" / "02_03.amc")
    window = take.joints[:120]
    stages = joints_to_feature_stages(window)
    recovered = features_to_joints(stages.features)
    np.testing.assert_allclose(recovered, stages.global_positions[:-1], atol=1e-4)
    # facing +Z at frame 0 with the left hip at +x
    assert recovered[0, 1, 0] > recovered[0, 2, 0]


def test_assign_splits_is_deterministic_and_fills_targets() -> None:
    counts = {f"{s:02d}": 10 for s in range(1, 41)}
    a, b = assign_splits(counts), assign_splits(dict(reversed(list(counts.items()))))
    assert a == b
    test = sum(counts[s] for s, v in a.items() if v == "test")
    assert 0.15 * 400 <= test < 0.15 * 400 + 10


def test_bandai_captions() -> None:
    assert bandai_captions("walk-back", "tired") == ["a person walks backwards, tired.", "a person walks backwards."]
    assert bandai_captions("kick", "normal") == ["a person kicks."]
    assert bandai_captions("walk", "happy")[0] == "a person walks happily."
