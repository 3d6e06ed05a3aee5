"""POS tagging into HumanML3D's word/POS tokens: the rules, the lexicon tagger, spaCy when installed."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from mdd_core.data.pos import LexiconTagger, PosTagger, Token, caption_tokens, get_tagger, text_line

CAPTIONS = Path(__file__).resolve().parents[3] / "shared" / "data" / "humanml3d_cmu" / "captions_partial.tsv"

# Real HumanML3D captions (captions_partial.tsv: 001129, 007031, 000058, 000048) and their tokens.
REAL = {
    "a person sits down, puts their hands on their face, and stands up.":
        "a/DET person/NOUN sit/VERB down/ADP put/VERB their/DET hand/NOUN on/ADP their/DET face/NOUN and/CCONJ "
        "stand/VERB up/ADP",
    "a man keeps his hands at his head and then kicks with his right leg.":
        "a/DET man/NOUN keep/VERB his/DET hand/NOUN at/ADP his/DET head/NOUN and/CCONJ then/ADV kick/VERB "
        "with/ADP his/DET right/ADJ leg/NOUN",
    "a person is walking a tightrope trying not to fall.":
        "a/DET person/NOUN is/AUX walk/VERB a/DET tightrope/NOUN try/VERB not/PART to/PART fall/VERB",
    "someone's using both arms to gesticulate to these rhymes":
        "someone/PRON use/VERB both/DET arm/NOUN to/PART gesticulate/VERB to/ADP these/DET rhyme/NOUN",
}  # fmt: skip


class _FixedTagger:
    """A stand-in that returns given tags, to test HumanML3D's post-processing on its own."""

    name = "fixed"

    def __init__(self, tokens):
        self.tokens = tokens
        self.seen = None

    def tag(self, sentence):
        self.seen = sentence
        return self.tokens


def test_humanml3d_rules_on_tagger_output():
    tagger = _FixedTagger([Token("He", "PRON", "he"), Token("left", "VERB", "leave"), Token("walks", "VERB", "walk"),
                           Token(",", "PUNCT", ","), Token("3", "NUM", "3"), Token("feet", "NOUN", "foot"),
                           Token("left", "NOUN", "left"), Token("quickly", "ADV", "quick")])
    assert isinstance(tagger, PosTagger)
    tokens = caption_tokens("He left walks, 3 x-y feet", tagger)
    assert tagger.seen == "He left walks, 3 xy feet"  # '-' removed before tagging
    # non-alphabetic tokens skipped; NOUN/VERB lemmatised except 'left'; other words kept as written
    assert tokens == ["He/PRON", "left/VERB", "walk/VERB", "foot/NOUN", "left/NOUN", "quickly/ADV"]
    assert text_line("a #person walks", tokens[:2], 0.0, 1.5) == "a  person walks#He/PRON left/VERB#0.0#1.5"


@pytest.mark.parametrize("caption", list(REAL))
def test_lexicon_tagger_on_real_captions(caption):
    assert " ".join(caption_tokens(caption, LexiconTagger())) == REAL[caption]


def test_lexicon_tagger_context_rules():
    tag = LexiconTagger()
    assert caption_tokens("the person turns left and waves with the left hand", tag) == [
        "the/DET", "person/NOUN", "turn/VERB", "left/VERB", "and/CCONJ", "wave/VERB", "with/ADP", "the/DET",
        "left/ADJ", "hand/NOUN"]
    assert caption_tokens("he takes a step to the side and stops to rest", tag) == [
        "he/PRON", "take/VERB", "a/DET", "step/NOUN", "to/ADP", "the/DET", "side/NOUN", "and/CCONJ", "stop/VERB",
        "to/PART", "rest/VERB"]
    assert caption_tokens("they don't run", tag) == ["they/PRON", "do/AUX", "run/VERB"]


def test_get_tagger_names():
    assert isinstance(get_tagger("lexicon"), LexiconTagger)
    with pytest.raises(ValueError, match="tagger: unknown name 'nltk'"):
        get_tagger("nltk")


def test_spacy_tagger_reproduces_humanml3d_readme_examples():
    pytest.importorskip("spacy")
    try:
        tagger = get_tagger("spacy")
    except RuntimeError as exc:
        pytest.skip(str(exc))
    # The two example lines of HumanML3D's README (tagged there by the spaCy that built the dataset).
    assert " ".join(caption_tokens("a man kicks something or someone with his left leg.", tagger)) == (
        "a/DET man/NOUN kick/VERB something/PRON or/CCONJ someone/PRON with/ADP his/DET left/ADJ leg/NOUN")
    caption = "the standing person kicks with their left foot before going back to their original stance."
    assert " ".join(caption_tokens(caption, tagger)) == (
        "the/DET stand/VERB person/NOUN kick/VERB with/ADP their/DET left/ADJ foot/NOUN before/ADP go/VERB back/ADV "
        "to/ADP their/DET original/ADJ stance/NOUN")
    for caption, expected in REAL.items():
        assert " ".join(caption_tokens(caption, tagger)) == expected


def test_lexicon_agrees_with_spacy_on_most_evaluator_inputs():
    pytest.importorskip("spacy")
    if not CAPTIONS.is_file():
        pytest.skip(f"{CAPTIONS} not present")
    try:
        spacy_tagger = get_tagger("spacy")
    except RuntimeError as exc:
        pytest.skip(str(exc))
    with open(CAPTIONS, encoding="utf-8") as f:
        captions = [row["caption"] for row in csv.DictReader(f, delimiter="\t")][:300]
    lexicon = LexiconTagger()
    same = total = 0
    for caption in captions:
        a, b = caption_tokens(caption, spacy_tagger), caption_tokens(caption, lexicon)
        if len(a) == len(b):
            total += len(a)
            same += sum(x == y for x, y in zip(a, b, strict=True))
    assert total > 3000
    assert same / total > 0.88  # measured on all 1704 captions: 0.912 exact word/POS
