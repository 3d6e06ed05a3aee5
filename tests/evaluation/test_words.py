"""Word vectorizer: Guo's GloVe files through the restricted unpickler, our own format, sentence tensors."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from mdd_core.errors import CheckpointError
from mdd_core.evaluation.words import POS_ENUMERATOR, RestrictedUnpickler, WordVectorizer, restricted_pickle_load

WORDS = ["sos", "eos", "unk", "a", "person", "walk", "left", "quickly", "chair", "leg", "turn"]


def _guo_folder(tmp_path, shuffle=True):
    rng = np.random.default_rng(0)
    vectors = rng.normal(size=(len(WORDS), 300)).astype(np.float32)
    rows = rng.permutation(len(WORDS)) if shuffle else np.arange(len(WORDS))
    data = np.zeros_like(vectors)
    data[rows] = vectors
    np.save(tmp_path / "our_vab_data.npy", data)
    with open(tmp_path / "our_vab_words.pkl", "wb") as f:
        pickle.dump(WORDS, f)
    with open(tmp_path / "our_vab_idx.pkl", "wb") as f:
        pickle.dump({w: int(r) for w, r in zip(WORDS, rows, strict=True)}, f)
    return dict(zip(WORDS, vectors, strict=True))


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > pwned.txt",))


def test_restricted_unpickler_accepts_builtins_only(tmp_path):
    ok = tmp_path / "ok.pkl"
    ok.write_bytes(pickle.dumps({"w": [1, 2.5, "x", (True, None)]}, protocol=4))
    assert restricted_pickle_load(ok) == {"w": [1, 2.5, "x", (True, None)]}
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(_Evil()))
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(CheckpointError, match=r"evil\.pkl: refused.*global '(posix|os)\.system'"):
            restricted_pickle_load(evil)
    finally:
        os.chdir(cwd)
    assert not (tmp_path / "pwned.txt").exists()
    numpy_scalar = tmp_path / "np.pkl"
    numpy_scalar.write_bytes(pickle.dumps({"a": np.int64(3)}))
    with pytest.raises(CheckpointError, match="numpy"):
        restricted_pickle_load(numpy_scalar)
    assert issubclass(RestrictedUnpickler, pickle.Unpickler)


def test_guo_folder_loads_rows_through_the_index(tmp_path):
    vectors = _guo_folder(tmp_path)
    wv = WordVectorizer.load(tmp_path)
    assert len(wv) == len(WORDS) and wv.dim == 300
    vec, onehot = wv["person/NOUN"]
    np.testing.assert_array_equal(vec, vectors["person"])
    assert onehot.argmax() == POS_ENUMERATOR["NOUN"] and onehot.sum() == 1


def test_vip_words_unknown_words_and_unknown_pos(tmp_path):
    vectors = _guo_folder(tmp_path)
    wv = WordVectorizer.load(tmp_path)
    assert wv["left/ADJ"][1].argmax() == POS_ENUMERATOR["Loc_VIP"]
    assert wv["leg/NOUN"][1].argmax() == POS_ENUMERATOR["Body_VIP"]
    assert wv["chair/NOUN"][1].argmax() == POS_ENUMERATOR["Obj_VIP"]
    assert wv["walk/VERB"][1].argmax() == POS_ENUMERATOR["Act_VIP"]
    assert wv["quickly/ADV"][1].argmax() == POS_ENUMERATOR["Desc_VIP"]
    assert wv["a/CCONJ"][1].argmax() == POS_ENUMERATOR["OTHER"]  # a POS outside the 15 classes
    vec, onehot = wv["jump/VERB"]  # out of vocabulary: unk's vector and OTHER, even for a VIP word
    np.testing.assert_array_equal(vec, vectors["unk"])
    assert onehot.argmax() == POS_ENUMERATOR["OTHER"]
    with pytest.raises(ValueError, match="word/POS"):
        wv["person"]


def test_sentence_pads_and_crops_like_the_reference(tmp_path):
    vectors = _guo_folder(tmp_path)
    wv = WordVectorizer.load(tmp_path)
    words, pos, n = wv.sentence(["a/DET", "person/NOUN", "walk/VERB"])
    assert words.shape == (22, 300) and pos.shape == (22, 15) and n == 5
    np.testing.assert_array_equal(words[0], vectors["sos"])
    np.testing.assert_array_equal(words[4], vectors["eos"])
    np.testing.assert_array_equal(words[5:], np.tile(vectors["unk"], (17, 1)))
    assert (pos[[0, 4, 21]].argmax(1) == POS_ENUMERATOR["OTHER"]).all()
    long = ["person/NOUN"] * 19 + ["turn/VERB", "a/DET"]
    words, _, n = wv.sentence(long)
    assert n == 22 and words.shape == (22, 300)
    np.testing.assert_array_equal(words[20], vectors["turn"])  # token 20 is kept
    np.testing.assert_array_equal(words[21], vectors["eos"])  # token 21 is cropped
    words, _, n = wv.sentence(["a/DET"] * 19)
    assert n == 21 and words.shape == (22, 300)
    w, p, lens = wv.batch([["a/DET"], ["person/NOUN", "walk/VERB"]])
    assert w.shape == (2, 22, 300) and p.shape == (2, 22, 15) and lens.tolist() == [3, 4]


def test_own_format_round_trip_needs_no_pickle(tmp_path):
    (tmp_path / "guo").mkdir()
    _guo_folder(tmp_path / "guo")
    guo = WordVectorizer.load(tmp_path / "guo")
    guo.save(tmp_path / "ours")
    assert sorted(p.name for p in (tmp_path / "ours").iterdir()) == ["vectors.npy", "vocab.json"]
    ours = WordVectorizer.load(tmp_path / "ours")
    assert ours.words == guo.words
    np.testing.assert_array_equal(ours.vectors, guo.vectors)
    (tmp_path / "txt").mkdir()
    np.save(tmp_path / "txt" / "vectors.npy", guo.vectors)
    (tmp_path / "txt" / "vocab.txt").write_text("\n".join(guo.words) + "\n")
    assert WordVectorizer.load(tmp_path / "txt").words == guo.words


def test_vocabulary_errors_name_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="no word vectors"):
        WordVectorizer.load(tmp_path)
    np.save(tmp_path / "vectors.npy", np.zeros((2, 4), dtype=np.float32))
    (tmp_path / "vocab.json").write_text('["sos", "eos"]')
    with pytest.raises(CheckpointError, match="'unk'"):
        WordVectorizer.load(tmp_path)
    (tmp_path / "vocab.json").write_text('["sos", "eos", "unk"]')
    with pytest.raises(CheckpointError, match=r"vocab\.json: 3 words but vectors of shape \(2, 4\)"):
        WordVectorizer.load(tmp_path)
