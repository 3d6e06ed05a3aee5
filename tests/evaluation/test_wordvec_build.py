"""Offline word vectors from the packaged all-MiniLM-L6-v2, in WordVectorizer's own format."""

from __future__ import annotations

import numpy as np
import pytest

from mdd_core.evaluation.words import WordVectorizer
from mdd_core.evaluation.wordvec_build import build_word_vectors, embed_words, vocabulary_words

WORDS = ["sos", "eos", "unk", "chair", "counterclockwise", "jog", "stroll", "walk"]


@pytest.fixture(scope="module")
def built() -> WordVectorizer:
    return build_word_vectors(WORDS)


def test_vocabulary_starts_with_the_specials_then_sorted_words():
    tokens = [["walk/VERB", "a/DET", "left/ADJ"], ["a/DET", "unk/OTHER", "walk/NOUN", "bad"]]
    assert vocabulary_words(tokens) == ["sos", "eos", "unk", "a", "left", "walk"]


def test_vectors_are_minilm_sized_finite_and_in_our_format(built, tmp_path):
    assert built.words == WORDS and built.dim == 384 and built.vectors.dtype == np.float32
    assert np.isfinite(built.vectors).all()
    norms = np.linalg.norm(built.vectors, axis=1)
    assert (norms > 3).all() and (norms < 15).all()  # unnormalised: GloVe-like magnitudes
    built.save(tmp_path)
    again = WordVectorizer.load(tmp_path)
    assert again.words == WORDS
    np.testing.assert_array_equal(again.vectors, built.vectors)


def test_padding_in_a_batch_does_not_change_a_word(built):
    alone = embed_words(WORDS, batch_size=1)
    np.testing.assert_allclose(alone, built.vectors, atol=1e-5)


def test_related_words_are_closer_than_unrelated_ones(built):
    v = built.vectors / np.linalg.norm(built.vectors, axis=1, keepdims=True)
    cos = v @ v.T
    i = {w: k for k, w in enumerate(WORDS)}
    assert cos[i["walk"], i["stroll"]] > cos[i["walk"], i["chair"]] + 0.2
    assert cos[i["walk"], i["jog"]] > cos[i["walk"], i["chair"]]


def test_duplicates_and_empty_vocabularies_are_refused():
    with pytest.raises(ValueError, match="duplicates"):
        build_word_vectors(["sos", "eos", "unk", "walk", "walk"])
    with pytest.raises(ValueError, match="empty"):
        embed_words([])
