"""mdd caption (seeded nucleus sampling into a TSV, resumable) and mdd caption-filter (MM-Dist threshold)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from captioner_helpers import CAPTIONS, SPLITS, fixture_features, tiny_model, write_dataset

from mdd_core.captioner.filter import (
    MMDistScorer,
    Threshold,
    build_automatic_dataset,
    calibrate_threshold,
    matched_distances,
)
from mdd_core.captioner.generate import HEADER, caption_clips, clip_seed, read_captions_tsv, sample_captions
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError

# -- generation ----------------------------------------------------------------------------------------


def test_captions_tsv_is_seeded_per_clip_and_resumable(frames_dir, tmp_path):
    model = tiny_model().eval()
    out = tmp_path / "captions.tsv"
    result = caption_clips(model, frames_dir, out, per_clip=3, seed=5, progress=False)
    assert list(result) == sorted(CAPTIONS)
    assert all(1 <= len(v) <= 3 and len(set(v)) == len(v) for v in result.values())
    assert out.read_text().startswith(HEADER) and read_captions_tsv(out) == result
    assert not out.with_name("captions.tsv.partial").exists()
    # a clip's captions depend on the seed and its id only, not on which clips run with it
    alone = caption_clips(model, frames_dir, tmp_path / "one.tsv", ["wave"], per_clip=3, seed=5, progress=False)
    assert alone == {"wave": result["wave"]}
    other = caption_clips(model, frames_dir, tmp_path / "other.tsv", per_clip=3, seed=6, progress=False)
    assert other != result
    # an interrupted run: its last clip may be cut short, so it is redone; the others are kept as they are
    partial = tmp_path / "resumed.tsv.partial"
    rows = out.read_text().splitlines(keepends=True)
    partial.write_text(rows[0] + "".join(r for r in rows[1:] if r.split("\t")[0] in ("jump", "sit")) + "sit\t9\tcut")
    resumed = caption_clips(model, frames_dir, tmp_path / "resumed.tsv", per_clip=3, seed=5, progress=False)
    assert resumed == result


def test_sample_captions_draws_again_for_duplicates():
    class Repeating:
        device = torch.device("cpu")

        def __init__(self):
            self.calls = 0

        def sample(self, pixel_values, n, **kw):
            self.calls += 1
            return [["same"] * (n - 1) + [f"new {self.calls}"]]

    model = Repeating()
    got = sample_captions(model, torch.zeros(1), 3, seed=0, max_rounds=5)
    assert got == ["same", "new 1", "new 2"] and model.calls == 2
    assert sample_captions(Repeating(), torch.zeros(1), 4, seed=0, max_rounds=1) == ["same", "new 1"]
    assert clip_seed(0, "a") == clip_seed(0, "a") != clip_seed(0, "b")


def test_bad_captions_file_is_named(tmp_path):
    bad = tmp_path / "c.tsv"
    bad.write_text("clip\tcaption\n")
    with pytest.raises(DatasetError, match="header"):
        read_captions_tsv(bad)
    bad.write_text(HEADER + "walk\tx\ta person\n")
    with pytest.raises(DatasetError, match=r"c\.tsv:2"):
        read_captions_tsv(bad)


# -- filter --------------------------------------------------------------------------------------------


class WordCountScorer:
    """A fake evaluator: a caption's MM-Dist is its number of words (motion ignored)."""

    def tokens(self, caption):
        return tuple(f"{w}/OTHER" for w in caption.split())

    def clip_distances(self, features, captions, tokens=None):
        assert features.ndim == 2
        return np.array([len(c.split()) for c in captions], dtype=float)


AUTO = {"walk": ["a person walks", "a person walks forward slowly and then stops"],
        "jump": ["someone jumps high into the air twice in a row"],
        "wave": ["a person waves"]}


def test_filter_keeps_and_drops_by_threshold(tmp_path):
    source = HumanML3DFolder(write_dataset(tmp_path / "uncaptioned", licence="Bandai Namco: non-commercial",
                                           source="Bandai Namco"))
    out = tmp_path / "auto"
    summary = build_automatic_dataset(AUTO, source, WordCountScorer(), Threshold(4.0, "absolute"), out)
    auto = HumanML3DFolder(out)
    assert auto.info.caption_kind == "automatic"
    assert auto.info.licence == "Bandai Namco: non-commercial" and auto.info.commercial_use is False
    assert auto.info.source == "Bandai Namco"
    assert sorted(auto.ids("train")) == ["walk", "wave"]  # jump's only caption has 10 words > 4
    assert [c.text for c in auto.load_captions("walk")] == ["a person walks"]
    assert auto.load_captions("walk")[0].tokens == ("a/OTHER", "person/OTHER", "walks/OTHER")
    np.testing.assert_array_equal(auto.load_motion("wave"), source.load_motion("wave"))
    assert summary["captions"] == 4 and summary["captions_kept"] == 2 and summary["share_kept"] == 0.5
    wmc = json.loads((out / "wmc.json").read_text())
    assert wmc["threshold"]["value"] == 4.0 and wmc["source"] == "Bandai Namco"
    assert {(p["caption"], p["mm_dist"], p["kept"]) for p in wmc["pairs"] if p["clip_id"] == "walk"} == {
        ("a person walks", 3.0, True), ("a person walks forward slowly and then stops", 8.0, False)}
    assert auto.info.statistics["share_kept"] == 0.5
    with pytest.raises(DatasetError, match="already exists"):
        build_automatic_dataset(AUTO, source, WordCountScorer(), Threshold(4.0, "absolute"), out)


def test_nothing_kept_writes_nothing(tmp_path):
    source = HumanML3DFolder(write_dataset(tmp_path / "src"))
    with pytest.raises(DatasetError, match="no caption"):
        build_automatic_dataset(AUTO, source, WordCountScorer(), Threshold(1.0, "absolute"), tmp_path / "auto")
    assert not (tmp_path / "auto").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    with pytest.raises(DatasetError, match="no motion"):
        build_automatic_dataset({"ghost": ["a person"]}, source, WordCountScorer(), Threshold(9.0, "absolute"),
                                tmp_path / "auto2")


def test_threshold_is_a_percentile_of_curated_matched_pairs(dataset_dir):
    folder = HumanML3DFolder(dataset_dir)
    d = matched_distances(WordCountScorer(), folder, "train")
    assert sorted(d.tolist()) == sorted(float(len(t.split())) for c, caps in CAPTIONS.items()
                                        if SPLITS[c] == "train" for t in caps)
    th = calibrate_threshold(WordCountScorer(), folder, 50.0, "train")
    assert th.value == pytest.approx(float(np.median(d))) and th.rule == "percentile"
    assert th.calibration["pairs"] == len(d) and th.calibration["split"] == "train"
    with pytest.raises(ValueError, match="percentile"):
        calibrate_threshold(WordCountScorer(), folder, 0.0)


def test_mm_dist_scorer_is_the_distance_of_evaluator_embeddings():
    from mdd_core.evaluation.bundle import EvaluatorBundle
    from mdd_core.evaluation.evaluator import EvaluatorConfig, MotionTextEvaluator
    from mdd_core.evaluation.words import WordVectorizer

    torch.manual_seed(0)
    config = EvaluatorConfig(dim_word=8, dim_text_hidden=8, dim_motion_hidden=8, dim_coemb_hidden=8,
                             dim_movement_enc_hidden=8, dim_movement_latent=8)
    evaluator = MotionTextEvaluator(config).eval()
    words = ["sos", "eos", "unk", "a", "person", "walk", "jump"]
    vectors = np.random.default_rng(0).normal(size=(len(words), 8)).astype(np.float32)
    scorer = MMDistScorer(EvaluatorBundle(evaluator, WordVectorizer(words, vectors), "lexicon", {}, {}))
    features = fixture_features()[:50]  # 50 frames: the evaluator reads the first 48
    caps = ["a person walks", "a person jumps"]
    toks = [scorer.tokens(c) for c in caps]
    assert all("/" in t for t in toks[0])
    d = scorer.clip_distances(features, caps, toks)
    w, p, n = scorer.words.batch(toks)
    text = evaluator.embed_text(w, p, n)
    x = torch.zeros(1, 196, 263)
    x[0, :48] = evaluator.normalise(features[:48])
    motion = evaluator.embed_motion(x, torch.tensor([48]))
    np.testing.assert_allclose(d, torch.linalg.vector_norm(text - motion, dim=-1).numpy(), rtol=1e-5)
    assert d[0] != d[1]
    np.testing.assert_allclose(scorer.clip_distances(features, caps), d)  # the tagger gives the same tokens


def test_filter_keeps_the_credits_and_share_alike_terms(tmp_path):
    terms = [{"name": "HDM05 motion capture database", "licence": "CC BY-SA 3.0 Unported", "share_alike": True}]
    source = HumanML3DFolder(write_dataset(tmp_path / "mixed", acknowledgement="obtained from HDM05", sources=terms))
    build_automatic_dataset(AUTO, source, WordCountScorer(), Threshold(4.0, "absolute"), tmp_path / "auto")
    auto = HumanML3DFolder(tmp_path / "auto")
    assert auto.info.acknowledgement == "obtained from HDM05" and auto.info.sources == terms
