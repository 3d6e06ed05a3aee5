"""``mdd train-eval`` on a tiny synthetic dataset: batches, losses, both stages, the bundle, resume, CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter, HumanML3DFolder
from mdd_core.data.pos import caption_tokens, get_tagger
from mdd_core.evaluation.bundle import load_evaluator_bundle, save_evaluator_bundle
from mdd_core.evaluation.data import MatchingSet, WindowSet, crop_length, evaluator_statistics
from mdd_core.evaluation.evaluator import EvaluatorConfig, MotionTextEvaluator
from mdd_core.evaluation.train import (
    TrainEvalOptions,
    add_arguments,
    contrastive_loss,
    matching_scores,
    movement_loss,
    run,
    train_evaluator,
)
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.evaluation.wordvec_build import vocabulary_words
from mdd_core.training.logging import read_metrics

PHRASES = [
    ("a person walks forward", "someone walks ahead slowly"),
    ("a person jumps up and down", "someone jumps in place"),
    ("a person waves the right hand", "someone waves with a hand"),
    ("a person sits down on a chair", "someone sits on the chair"),
]
SPLIT_SIZES = {"train": 48, "val": 12, "test": 12}
TINY = EvaluatorConfig(dim_word=16, dim_text_hidden=32, dim_motion_hidden=32, dim_coemb_hidden=16,
                       dim_movement_enc_hidden=32, dim_movement_latent=32, dim_movement_dec_hidden=32)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Tiny tensors gain nothing from intra-op threads; on a busy 2-core runner they cost 5x in spin-waits."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _motion(cls: int, rng: np.random.Generator) -> np.ndarray:
    """Noise plus a class-specific oscillation in its own 15 position dims: matching is learnable."""
    length = int(rng.integers(44, 110))
    x = rng.normal(0.0, 0.3, size=(length, 263)).astype(np.float32)
    t = np.arange(length)[:, None]
    x[:, 4 + 15 * cls : 19 + 15 * cls] += 2.0 * np.sin(2 * np.pi * (cls + 1) * t / 40 + rng.uniform(0, 6.28))
    x[:, -4:] = rng.integers(0, 2, size=(length, 4))
    return x


def write_dataset(root):
    rng = np.random.default_rng(0)
    tagger = get_tagger("lexicon")
    writer = DatasetWriter(root, DatasetInfo(name="synthetic", source="test"))
    k = 0
    for split, n in SPLIT_SIZES.items():
        for i in range(n):
            cls = i % len(PHRASES)
            motion = _motion(cls, rng)
            caps = [Caption(p, tuple(caption_tokens(p, tagger))) for p in PHRASES[cls]]
            if k == 5:
                caps.append(Caption("a person walks forward"))  # no tokens: the tagger fills them in
            writer.add(f"c{k:03d}", motion, np.zeros((len(motion), 22, 3), np.float32), caps, split)
            k += 1
    return writer.finish()


def write_assets(folder, dataset):
    """Random 16-d word vectors (our format) and the tiny evaluator config."""
    sets = [MatchingSet(HumanML3DFolder(dataset), s, np.zeros(263), np.ones(263), tagger=get_tagger("lexicon"))
            for s in SPLIT_SIZES]
    words = vocabulary_words(t for s in sets for t in s.all_tokens())
    WordVectorizer(words, np.random.default_rng(1).normal(size=(len(words), 16))).save(folder / "words")
    TINY.save(folder / "tiny.json")
    return folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("synthetic") / "ds")


@pytest.fixture(scope="module")
def assets(dataset, tmp_path_factory):
    return write_assets(tmp_path_factory.mktemp("assets"), dataset)


def _options(dataset, assets, **kw) -> TrainEvalOptions:
    base = dict(dataset=str(dataset), word_vectors=str(assets / "words"), evaluator_config=str(assets / "tiny.json"),
                epochs_movement=1.0, epochs_match=3.0, batch_size=8, batch_size_movement=64, lr=3e-3, seed=3)
    return TrainEvalOptions(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(dataset, assets, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    opts = _options(dataset, assets, epochs_movement=2.0, epochs_match=12.0)
    return out, train_evaluator(opts, out, device="cpu", progress=False)


# -- batches --------------------------------------------------------------------------------------


def test_crop_length_follows_the_reference_coin():
    rng = np.random.default_rng(0)
    draws = np.array([crop_length(99, 4, rng) for _ in range(3000)])
    assert set(draws) == {96, 92}
    assert abs((draws == 92).mean() - 1 / 3) < 0.03
    with pytest.raises(ValueError, match="length 7"):
        crop_length(7, 4, rng)


def test_statistics_divide_root_and_contacts_once_or_as_coded(dataset):
    folder = HumanML3DFolder(dataset)
    _, std = folder.mean_std()
    _, once = evaluator_statistics(folder)
    _, twice = evaluator_statistics(folder, applications=2)
    np.testing.assert_allclose(once[:4], std[:4] / 5, rtol=1e-6)
    np.testing.assert_allclose(twice[-4:], std[-4:] / 25, rtol=1e-6)
    np.testing.assert_array_equal(once[4:-4], std[4:-4])


def test_matching_batch_is_cropped_normalised_padded_and_ordered(dataset, assets):
    folder = HumanML3DFolder(dataset)
    mean, std = evaluator_statistics(folder)
    data = MatchingSet(folder, "train", mean, std, tagger=get_tagger("lexicon"))
    words = WordVectorizer.load(assets / "words")
    assert len(data) == SPLIT_SIZES["train"]
    assert ("walk/VERB" in data.tokens[5][-1]) and len(data.tokens[5]) == 3  # the untagged caption was tagged
    batch = data.batch(np.arange(10), words, np.random.default_rng(0))
    assert batch.motions.shape == (10, 196, 263) and batch.word_embs.shape == (10, 22, 16)
    lens = batch.m_lens.numpy()
    assert (lens % 4 == 0).all() and (np.diff(lens) <= 0).all()  # longest first
    for j, name in enumerate(batch.names):
        i = data.names.index(name)
        full = data.motions[i]
        assert len(full) // 4 * 4 - 4 <= lens[j] <= len(full)
        assert torch.all(batch.motions[j, lens[j]:] == 0)
        crop = batch.motions[j, : lens[j]].numpy()
        starts = [s for s in range(len(full) - lens[j] + 1) if np.array_equal(full[s : s + lens[j]], crop)]
        assert starts, "the crop is a window of the normalised clip"
    again = data.batch(np.arange(10), words, np.random.default_rng(0))
    assert torch.equal(again.motions, batch.motions) and again.names == batch.names


def test_window_set_maps_flat_indices_to_clip_windows():
    clips = [np.arange(6 * 2, dtype=np.float32).reshape(6, 2), np.zeros((3, 2)), 100 + np.zeros((5, 2))]
    ws = WindowSet(clips, 4)
    assert len(ws) == 3 + 2  # the 3-frame clip has no window
    out = ws.batch([0, 2, 3, 4])
    np.testing.assert_array_equal(out[1].numpy(), clips[0][2:6])
    assert out[2, 0, 0] == 100 and out.shape == (4, 4, 2)


# -- losses ---------------------------------------------------------------------------------------


def test_contrastive_loss_and_the_shift_zero_quirk():
    t = torch.tensor([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])
    m = torch.tensor([[0.0, 1.0], [3.0, 4.0], [6.0, 8.0]])
    loss, parts = contrastive_loss(t, m, shift=1, margin=10.0)
    d_pos = torch.tensor([1.0, 0.0, 0.0])
    d_neg = torch.stack([torch.dist(t[i], m[(i + 1) % 3]) for i in range(3)])
    assert torch.allclose(parts["loss_pos"], (d_pos**2).mean(), atol=1e-4)
    assert torch.allclose(parts["loss_neg"], (torch.clamp(10 - d_neg, min=0) ** 2).mean(), atol=1e-4)
    _, same = contrastive_loss(t, m, shift=0, margin=10.0)  # shift 0: the "negatives" are the positives
    assert torch.allclose(same["loss_neg"], (torch.clamp(10 - d_pos, min=0) ** 2).mean(), atol=1e-4)


def test_movement_loss_terms():
    x = torch.zeros(2, 8, 3)
    recon = torch.ones(2, 8, 3)
    z = torch.tensor([[[1.0], [3.0]], [[2.0], [2.0]]])
    loss, parts = movement_loss(recon, x, z, sparsity=0.1, smooth=0.5)
    assert parts["rec"] == 1.0 and parts["sparsity"] == 2.0 and parts["smooth"] == 1.0
    assert torch.isclose(loss, torch.tensor(1.0 + 0.2 + 0.5))


# -- training -------------------------------------------------------------------------------------


@pytest.mark.slow  # the `trained` fixture: a 14-epoch run, 5-7 s
def test_both_stages_reduce_their_validation_loss(trained):
    out, summary = trained
    movement = [r["val_loss"] for r in read_metrics(out / "movement" / "metrics.jsonl") if "val_loss" in r]
    assert len(movement) == 2 and movement[1] < movement[0]
    match = [r for r in read_metrics(out / "match" / "metrics.jsonl") if "val_loss" in r]
    assert len(match) == 12  # one validation per epoch
    assert match[-1]["val_loss"] < 0.7 * match[0]["val_loss"]
    assert summary["finest"]["val_loss"] == min(r["val_loss"] for r in match)
    assert summary["val_chance"] == [1 / 8, 2 / 8, 3 / 8]
    test = summary["test"]
    assert test["pool"] == 8 and test["samples"] == 8 and test["chance_top1"] == 1 / 8
    assert 0.0 <= test["top1"] <= test["top2"] <= test["top3"] <= 1.0


@pytest.mark.slow  # the `trained` fixture
def test_trained_matching_beats_chance_on_the_validation_split(trained):
    out, summary = trained
    finest = summary["finest"]
    # 4 caption classes in pools of 8: finding the class alone puts the own motion in the top 3 often.
    assert finest["val_top3"] > 3 / 8 + 0.2


@pytest.mark.slow  # the `trained` fixture
def test_bundle_holds_everything_scoring_needs(trained, dataset):
    out, summary = trained
    bundle = load_evaluator_bundle(out / "evaluator")
    assert bundle.tagger == "lexicon" and bundle.text["tagger_name"] == "lexicon-1"
    assert bundle.words.dim == bundle.evaluator.config.dim_word == 16
    assert bundle.training["test"] == summary["test"]
    finest = MotionTextEvaluator.from_pretrained(out / "match" / "finest")
    for a, b in zip(bundle.evaluator.state_dict().values(), finest.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    _, std = evaluator_statistics(HumanML3DFolder(dataset))
    torch.testing.assert_close(bundle.evaluator.std, torch.from_numpy(std))


def test_save_load_gives_identical_embeddings(dataset, assets, tmp_path):
    torch.manual_seed(0)
    ev = MotionTextEvaluator(TINY)
    folder = HumanML3DFolder(dataset)
    mean, std = evaluator_statistics(folder)
    ev.set_normalisation(mean, std)
    words = WordVectorizer.load(assets / "words")
    batch = MatchingSet(folder, "val", mean, std).batch(np.arange(8), words, np.random.default_rng(0))
    save_evaluator_bundle(tmp_path / "ev", ev, words, {"tagger": "lexicon"}, {})
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())
    loaded = load_evaluator_bundle(tmp_path / "ev")
    ev.eval()
    for e in (ev, loaded.evaluator):
        assert not e.training
    assert torch.equal(ev.embed_text(batch.word_embs, batch.pos_onehot, batch.cap_lens),
                       loaded.evaluator.embed_text(batch.word_embs, batch.pos_onehot, batch.cap_lens))
    assert torch.equal(ev.embed_motion(batch.motions, batch.m_lens),
                       loaded.evaluator.embed_motion(batch.motions, batch.m_lens))
    np.testing.assert_array_equal(loaded.words.vectors, words.vectors)
    assert matching_scores(ev, [batch]) == matching_scores(loaded.evaluator, [batch])


@pytest.mark.slow  # three runs of both stages, ~4 s
def test_resume_continues_exactly(dataset, assets, tmp_path):
    out = tmp_path / "split"
    whole = tmp_path / "whole"
    train_evaluator(_options(dataset, assets), whole, device="cpu", progress=False)
    train_evaluator(_options(dataset, assets, epochs_match=2.0), out, device="cpu", progress=False)
    with pytest.raises(ValueError, match="not empty; pass --resume"):
        train_evaluator(_options(dataset, assets), out, device="cpu", progress=False)
    with pytest.raises(ValueError, match="other options.*seed"):
        train_evaluator(_options(dataset, assets, seed=4), out, resume=True, device="cpu", progress=False)
    train_evaluator(_options(dataset, assets), out, resume=True, device="cpu", progress=False)
    a = MotionTextEvaluator.from_pretrained(whole / "evaluator").state_dict()
    b = MotionTextEvaluator.from_pretrained(out / "evaluator").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    va = [r["val_loss"] for r in read_metrics(whole / "match" / "metrics.jsonl") if "val_loss" in r]
    vb = [r["val_loss"] for r in read_metrics(out / "match" / "metrics.jsonl") if "val_loss" in r]
    assert va == vb


def test_cli_arguments_parse_and_run(dataset, assets, tmp_path, capsys):
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--dataset", str(dataset), "--out", str(tmp_path / "cli"), "--word-vectors",
                         str(assets / "words"), "--config", str(assets / "tiny.json"), "--epochs-movement", "0.5",
                         "--epochs-match", "1", "--batch-size", "8", "--batch-size-movement", "64", "--seed", "1",
                         "--feat-bias-applications", "2", "--device", "cpu", "--no-progress"])
    opts = TrainEvalOptions.from_args(args)
    assert opts.epochs_movement == 0.5 and opts.feat_bias_applications == 2 and opts.batch_size == 8
    assert not args.resume and p.parse_args(["--dataset", "d", "--out", "o", "--resume"]).resume
    with pytest.raises(SystemExit):
        p.parse_args(["--dataset", "d", "--out", "o", "--feat-bias-applications", "3"])
    assert run(args) == 0
    line = capsys.readouterr().out
    assert "test R-precision top-1/2/3" in line and "chance 0.125/0.250/0.375" in line
    saved = json.loads((tmp_path / "cli" / "evaluator" / "training.json").read_text())
    assert saved["options"]["feat_bias_applications"] == 2
    assert "/ 5.0**2" in saved["normalisation"]


def test_default_word_vectors_are_built_for_the_dataset_vocabulary(dataset, assets, tmp_path):
    import dataclasses

    dataclasses.replace(TINY, dim_word=384).save(tmp_path / "tiny384.json")
    opts = _options(dataset, assets, word_vectors="", evaluator_config=str(tmp_path / "tiny384.json"),
                    epochs_movement=0.1, epochs_match=1.0)
    train_evaluator(opts, tmp_path / "out", device="cpu", progress=False)
    bundle = load_evaluator_bundle(tmp_path / "out" / "evaluator")
    assert bundle.words.dim == 384 and bundle.words.words[:3] == ["sos", "eos", "unk"]
    assert {"walk", "jump", "wave", "sit", "chair"} <= set(bundle.words.words)
    assert "all-minilm" in bundle.text["word_vectors"] and bundle.training["word_coverage_train"] == 1.0
    with pytest.raises(ValueError, match="dim_word 384 but the word vectors are 16-d"):
        train_evaluator(_options(dataset, assets, evaluator_config=str(tmp_path / "tiny384.json")),
                        tmp_path / "other", device="cpu", progress=False)


def test_without_a_val_split_the_last_weights_are_kept(assets, tmp_path):
    SPLIT = {"train": 16, "val": 0, "test": 8}
    root = tmp_path / "noval"
    rng = np.random.default_rng(1)
    tagger = get_tagger("lexicon")
    writer = DatasetWriter(root, DatasetInfo(name="noval", source="test"))
    for split, n in SPLIT.items():
        for i in range(n):
            motion = _motion(i % 4, rng)
            caps = [Caption(p, tuple(caption_tokens(p, tagger))) for p in PHRASES[i % 4]]
            writer.add(f"{split}{i}", motion, np.zeros((len(motion), 22, 3), np.float32), caps, split)
    writer.finish()
    summary = train_evaluator(_options(root, assets, epochs_match=1.0), tmp_path / "out", device="cpu",
                              progress=False)
    assert summary["finest"] == {"step": 2, "epoch": 1.0} and summary["val_chance"] == []
    assert summary["test"]["pool"] == 8


def test_an_interrupted_stage_stops_before_the_export(dataset, assets, tmp_path, monkeypatch, capsys):
    import mdd_core.evaluation.train_stages as stages  # the stages run the shared loop
    from mdd_core.training.loop import FitResult

    monkeypatch.setattr(stages, "fit", lambda *a, **k: FitResult(7, True, {}, None))
    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--dataset", str(dataset), "--out", str(tmp_path / "o"), "--word-vectors",
                         str(assets / "words"), "--config", str(assets / "tiny.json"), "--device", "cpu"])
    assert run(args) == 130
    assert "stopped in the movement stage at step 7; continue with --resume" in capsys.readouterr().out
    assert not (tmp_path / "o" / "evaluator").exists()
