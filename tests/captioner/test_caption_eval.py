"""mdd caption-eval: BLEU-4 / ROUGE-L against references, and R-precision / MM-Dist through an evaluator.

The evaluator figures use the fake of the protocol tests: every clip is one pose held still whose first
DIM feature dims are a clip vector e_c, its human caption starts with a fruit word whose word vector is
e_c, and the fake embeds a caption as its first word's vector and a motion as its mean frame's first
dims. A caption then embeds exactly onto its own clip: R-precision 1 and MM-Dist 0, and any mix-up of
captions, clips or pools shows.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from fake_evaluator import FakeEvaluator, fake_word_vectors

from mdd_core.captioner.evaluate import (
    CaptionedClips,
    bleu4,
    evaluate_captions,
    leave_one_out,
    markdown_table,
    retrieval_scores,
    rouge_l,
    select_clips,
    text_scores,
)
from mdd_core.captioner.generate import HEADER
from mdd_core.cli import main
from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter, HumanML3DFolder
from mdd_core.data.pos import caption_tokens, get_tagger
from mdd_core.errors import DatasetError
from mdd_core.evaluation.evaluator import EvaluatorConfig
from mdd_core.evaluation.protocol import Evaluation
from mdd_core.evaluation.words import WordVectorizer

DIM = 8
FRUITS = ["kiwi", "mango", "lemon", "melon", "peach", "plum", "grape", "apple"]
TAGGER = get_tagger("lexicon")


# -- text overlap ----------------------------------------------------------------------------------------


def test_bleu_and_rouge_l_against_hand_computed_values():
    same = "a person walks forward and turns left."
    assert bleu4([same], [[same]]) == pytest.approx(100.0)
    assert rouge_l(same, [same]) == pytest.approx(1.0)
    # every n-gram matches; brevity penalty exp(1 - 5/4); lower-cased
    assert bleu4(["A Person Walks Forward"], [["a person walks forward slowly"]]) == pytest.approx(
        100 * math.exp(-0.25), abs=1e-6)
    # LCS "a walks" = 2: P 2/3, R 2/5, F 0.5; the best of several references counts
    assert rouge_l("a man walks", ["a person walks forward slowly"]) == pytest.approx(0.5)
    assert rouge_l("a man walks", ["a person walks forward slowly", "a man walks"]) == pytest.approx(1.0)
    # a variable number of references per hypothesis; a match with any one of them is a match
    assert bleu4(["a person jumps up high", "someone runs in a circle"],
                 [["a person jumps up high"], ["a man waves", "someone runs in a circle"]]) == pytest.approx(100.0)
    # only "a" matches: unigram precision 20%; sacrebleu's default exp smoothing puts 100 / (2^k * total) for
    # the k-th n-gram order without a match (bigrams 100/8, trigrams 100/12, 4-grams 100/16); no brevity penalty
    smoothed = (20.0 * (100 / 8) * (100 / 12) * (100 / 16)) ** 0.25
    assert bleu4(["a person jumps up high"], [["someone runs in a circle"]]) == pytest.approx(smoothed)
    with pytest.raises(ValueError, match="reference"):
        bleu4(["a person"], [[]])


def test_leave_one_out_is_each_reference_against_the_others():
    refs = [["a person walks forward slowly", "a person walks forward slowly", "someone jogs in a circle"],
            ["a person sits down on a chair"]]  # one reference: no leave-one-out
    gen = [["a person walks forward slowly"], ["a person sits down on a chair"]]
    ceiling, matched = leave_one_out(gen, refs)
    assert ceiling["clips"] == matched["clips"] == 1 and ceiling["references"] == matched["references"] == 3
    assert ceiling["hypotheses"] == 3 and matched["hypotheses"] == 3  # the generated caption once per held-out set
    # two of the three held-out references have an identical one left; the third matches nothing well
    expected = np.mean([1.0, 1.0, rouge_l("someone jogs in a circle", refs[0][:2])])
    assert ceiling["rouge_l"] == pytest.approx(expected)
    assert matched["rouge_l"] == pytest.approx(1.0) and matched["bleu4"] == pytest.approx(100.0)
    assert leave_one_out(gen[1:], refs[1:]) == (None, None)
    scores = text_scores(gen, [r[:1] for r in refs])
    assert scores["bleu4"] == pytest.approx(100.0) and scores["clips"] == 2 and scores["references"] == 2


# -- a tiny corpus ---------------------------------------------------------------------------------------


def _write_corpus(root, n_test: int = 8, *, origins: bool = True):
    """Test clips c00.. (fruit word = clip), one train clip; captions.tsv tags each caption's origin."""
    rng = np.random.default_rng(0)
    writer = DatasetWriter(root, DatasetInfo(name="fruit", source="test"))
    rows, vectors = ["clip_id\tcaption_no\torigin\tcaption"], {}
    for c in range(n_test + 1):
        fruit = FRUITS[c % len(FRUITS)]
        pose = rng.normal(0.0, 0.1, size=263).astype(np.float32)
        pose[:DIM] = vectors.setdefault(fruit, rng.normal(size=DIM).astype(np.float32))
        caps = [("humanml3d", Caption(f"{fruit} person walks forward slowly")),
                ("motion", Caption("a person stands in place")),
                ("kitml", Caption(f"{fruit} person walks", start=0.0, end=1.0))]  # a sub-span: never a reference
        if c == 1:
            caps.append(("kitml", Caption(f"{fruit} person goes forward")))
        if c == 2:
            caps = caps[1:]  # no human whole-clip caption
        caps = [(o, Caption(k.text, tuple(caption_tokens(k.text, TAGGER)), k.start, k.end)) for o, k in caps]
        clip_id, split = (f"c{c:02d}", "test") if c < n_test else ("t00", "train")
        length = int(rng.integers(44, 80))
        writer.add(clip_id, np.repeat(pose[None], length, 0), np.zeros((length, 22, 3), np.float32),
                   [k for _, k in caps], split)
        rows += [f"{clip_id}\t{n}\t{o}\t{k.text}" for n, (o, k) in enumerate(caps)]
    writer.finish({"captions.tsv": "\n".join(rows) + "\n"} if origins else None)
    return HumanML3DFolder(root), fake_word_vectors(vectors, DIM)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder, words = _write_corpus(tmp_path_factory.mktemp("fruit") / "ds")
    return folder, Evaluation(FakeEvaluator(DIM), words, "a fake evaluator")


def _human(c: int) -> str:
    return f"{FRUITS[c % len(FRUITS)]} person walks forward slowly"


def test_references_are_whole_clip_captions_of_the_chosen_origins(corpus):
    folder, _ = corpus
    captions = {f"c{c:02d}": [_human(c)] for c in range(8)} | {"t00": ["a person"]}
    human = select_clips(captions, folder, "test", "human")
    assert "c02" not in human.clip_ids and len(human.clip_ids) == 7  # c02 has no human whole-clip caption
    refs = dict(zip(human.clip_ids, human.references, strict=True))
    assert [c.text for c in refs["c00"]] == [_human(0)]  # not the motion phrase, not the sub-span
    assert [c.origin for c in refs["c01"]] == ["humanml3d", "kitml"]
    assert human.counts == {"split_clips": 8, "captioned_clips_in_split": 8, "captioned_clips_outside_split": 1,
                            "clips_without_references": 1, "clips": 7, "generated_captions": 7, "references": 8}
    every = select_clips(captions, folder, "test", "all")
    assert len(every.clip_ids) == 8
    assert [c.text for c in every.references[0]] == [_human(0), "a person stands in place"]


def test_identical_captions_score_as_the_references(corpus):
    folder, evaluation = corpus
    captions = {f"c{c:02d}": [_human(c)] for c in range(8)}
    report = evaluate_captions(captions, folder, "test", evaluation, TAGGER, replications=3, pool=4, seed=1)
    gen, ev = report["text"]["generated"], report["evaluator"]
    assert gen["bleu4"] == pytest.approx(100.0) and gen["rouge_l"] == pytest.approx(1.0)
    assert report["counts"]["clips"] == 7 and ev["clips"] == 7 and ev["pools_per_replication"] == 1
    rows = ev["rows"]
    # one human caption per clip (c01's second is a different text, same fruit word): the rows coincide
    assert rows["generated"] == rows["reference"]
    assert rows["generated"]["top1"]["values"] == [1.0, 1.0, 1.0]
    assert rows["generated"]["mm_dist"]["mean"] == pytest.approx(0.0, abs=1e-5)
    table = markdown_table(report)
    assert "| Generated captions | 100.00 | 1.000 | 1.000 ±0.000 |" in table
    assert "7 clips scored (7 generated captions, 8 references" in table


def test_wrong_captions_score_worse_and_small_sets_get_no_r_precision(corpus):
    folder, evaluation = corpus
    shifted = {f"c{c:02d}": [_human(c + 1)] for c in range(8)}  # every clip gets the next clip's caption
    report = evaluate_captions(shifted, folder, "test", evaluation, TAGGER, replications=4, pool=4, seed=0)
    rows = report["evaluator"]["rows"]
    assert rows["reference"]["top1"]["mean"] == 1.0
    assert rows["reference"]["mm_dist"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert rows["generated"]["top1"]["mean"] < 0.5 and rows["generated"]["mm_dist"]["mean"] > 1.0
    assert report["text"]["generated"]["rouge_l"] < 1.0
    small = evaluate_captions(shifted, folder, "test", evaluation, TAGGER, replications=2, pool=32)
    ev = small["evaluator"]
    assert not ev["r_precision"] and "top1" not in ev["rows"]["generated"] and "do not fill" in ev["note"]
    assert ev["rows"]["generated"]["mm_dist"]["mean"] > 1.0
    assert ev["rows"]["reference"]["mm_dist"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert "| - | - | - |" in markdown_table(small)


def test_rows_share_pools_and_crops(corpus):
    folder, evaluation = corpus
    sel = select_clips({f"c{c:02d}": [_human(c)] for c in range(8)}, folder, "test", "all")
    gen = [[(t, tuple(caption_tokens(t, TAGGER)))] for t in (g[0] for g in sel.generated)]
    clips = CaptionedClips(folder, "test", sel.clip_ids, gen, [folder.load_motion(c) for c in sel.clip_ids])
    refs = [[(c.text, c.tokens) for c in r] for r in sel.references]  # adds "a person stands in place" (unk word)
    a = retrieval_scores(clips, refs, evaluation, replications=3, pool=4, seed=2)
    b = retrieval_scores(clips, refs, evaluation, replications=3, pool=4, seed=2)
    assert a == b  # seeded
    assert a["rows"]["generated"]["top1"]["mean"] == 1.0
    assert a["rows"]["reference"]["mm_dist"]["mean"] > 0.0  # some draws are the motion phrase


def test_bad_inputs_name_the_file(corpus, tmp_path):
    folder, _ = corpus
    with pytest.raises(DatasetError, match=r"gen\.tsv: 1 captioned clips are not in the dataset .*ghost"):
        select_clips({"c00": ["x"], "ghost": ["x"]}, folder, "test", source="gen.tsv")
    with pytest.raises(DatasetError, match=r"val\.txt: split 'val' is empty"):
        select_clips({"c00": ["x"]}, folder, "val")
    with pytest.raises(DatasetError, match=r"nosuch\.txt: split file not found"):
        select_clips({"c00": ["x"]}, folder, "nosuch")
    with pytest.raises(DatasetError, match=r"gen\.tsv: none of its 1 clips is in split 'test'"):
        select_clips({"t00": ["x"]}, folder, "test", source="gen.tsv")
    with pytest.raises(ValueError, match="--references"):
        select_clips({"c00": ["x"]}, folder, "test", "robots")
    bad, _ = _write_corpus(tmp_path / "bad", 2)
    text = (bad.root / "captions.tsv").read_text().replace("c00\t1\tmotion\ta person stands in place\n", "")
    (bad.root / "captions.tsv").write_text(text)
    with pytest.raises(DatasetError, match=r"captions\.tsv: clip c00's captions do not match"):
        select_clips({"c00": ["x"]}, bad, "test")


def test_without_captions_tsv_a_curated_dataset_is_all_human(tmp_path):
    folder, _ = _write_corpus(tmp_path / "plain", 2, origins=False)
    sel = select_clips({"c00": ["x"]}, folder, "test", "human")
    assert [c.text for c in sel.references[0]] == [_human(0), "a person stands in place"]
    assert {c.origin for c in sel.references[0]} == {"curated"}


# -- the command -------------------------------------------------------------------------------------------


def _tiny_evaluator(folder, words: WordVectorizer):
    from mdd_core.evaluation.bundle import save_evaluator_bundle
    from mdd_core.evaluation.evaluator import MotionTextEvaluator

    torch.manual_seed(0)
    config = EvaluatorConfig(dim_word=DIM, dim_text_hidden=8, dim_motion_hidden=8, dim_coemb_hidden=8,
                             dim_movement_enc_hidden=8, dim_movement_latent=8)
    return save_evaluator_bundle(folder, MotionTextEvaluator(config).eval(), words, {"tagger": "lexicon"}, {})


def test_command_prints_the_table_and_writes_the_report(tmp_path, capsys):
    folder, words = _write_corpus(tmp_path / "ds")
    evaluator = _tiny_evaluator(tmp_path / "evaluator", words)
    gen = tmp_path / "gen.tsv"
    gen.write_text(HEADER + "".join(f"c{c:02d}\t{k}\t{t}\n" for c in range(8)
                                    for k, t in enumerate([_human(c), "a person runs"])))
    out = tmp_path / "report" / "capeval.json"
    base = ["caption-eval", "--captions", str(gen), "--dataset", str(folder.root), "--evaluator", str(evaluator),
            "--replications", "2", "--pool", "4", "--device", "cpu"]
    assert main([*base, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| Human captions (BLEU, ROUGE-L: leave-one-out) |" in printed and "| Generated captions |" in printed
    report = json.loads(out.read_text())
    assert report["counts"]["generated_captions"] == 14 and report["evaluator"]["clips"] == 7
    assert set(report["evaluator"]["rows"]["generated"]) == {"top1", "top2", "top3", "mm_dist"}
    assert report["text"]["reference_leave_one_out"]["clips"] == 1  # c01 has two human captions
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]

    def error(*argv) -> str:
        assert main(list(argv)) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err
        return err

    err = error(*base[:5], "--evaluator", str(tmp_path / "nowhere"))
    assert "--evaluator" in err and "nowhere" in err
    ghost = tmp_path / "ghost.tsv"
    ghost.write_text(HEADER + "ghost\t0\ta person\n")
    assert "ghost.tsv" in error(*base[:2], str(ghost), *base[3:])
    (folder.root / "empty.txt").write_text("")
    assert "empty.txt" in error(*base, "--split", "empty")
