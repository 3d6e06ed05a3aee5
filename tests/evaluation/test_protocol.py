"""The evaluation protocol on a tiny synthetic dataset, with a fake evaluator whose embeddings are known.

Every clip is one pose held still, its first 8 feature dims a clip-specific vector e_c; its caption's first
word has e_c as its word vector. The fake evaluator embeds a caption as its first word's vector and a
motion as its mean frame's first 8 dims, so real motion and text embed *identically*: R-precision must
be perfect, MM-Dist and FID 0, and any mix-up of rows, pools or crops shows.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fake_evaluator import FakeEvaluator, fake_word_vectors
from test_pipeline import tiny_pipeline

from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter, HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.evaluation.baselines import CaptionRetrieval, retrieval_source
from mdd_core.evaluation.metrics import multimodality_indices
from mdd_core.evaluation.physics import mean_physics_metrics
from mdd_core.evaluation.protocol import (
    METRIC_KEYS,
    PHYSICS_KEYS,
    EvalItem,
    Evaluation,
    MotionSource,
    ProtocolOptions,
    Stat,
    TestSet,
    derive_seed,
    draw_pools,
    pipeline_source,
    real_source,
    run_protocol,
    vq_source,
)
from mdd_core.representation import features_to_joints

DIM = 8
N_TEST, N_TRAIN = 16, 6
FILLER = ("and/OTHER", "then/OTHER", "so/OTHER")


def _write(root):
    rng = np.random.default_rng(0)
    writer = DatasetWriter(root, DatasetInfo(name="still", source="test"))
    vectors = {}
    for c in range(N_TEST + N_TRAIN):
        length = int(rng.integers(40, 110))
        pose = rng.normal(0.0, 0.1, size=263).astype(np.float32)
        pose[:DIM] = vectors.setdefault(f"pose{c}", rng.normal(size=DIM).astype(np.float32))
        word = f"pose{c}" if c < N_TEST else f"pose{c - N_TEST}"  # train clip k is captioned as test clip k
        caps = [Caption(f"{word} " + " ".join("and" for _ in range(n)), (f"{word}/NOUN", *FILLER[:n]))
                for n in (c % 3, (c + 1) % 3)]  # two captions, different lengths: pools get re-sorted
        split = "test" if c < N_TEST else "train"
        writer.add(f"s{c:02d}", np.repeat(pose[None], length, 0), np.zeros((length, 22, 3), np.float32), caps, split)
    writer.finish()
    return HumanML3DFolder(root), fake_word_vectors(vectors, DIM)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder, words = _write(tmp_path_factory.mktemp("still") / "ds")
    return folder, TestSet(folder), Evaluation(FakeEvaluator(DIM), words, "a fake evaluator")


OPTS = dict(replications=2, pool=8, diversity_times=10, mm_repeats=4, mm_times=2, seed=5)


def other_clip_source(test: TestSet) -> MotionSource:
    """A control that must score badly: every item gets the next test clip's motion."""
    def generate(items, samples, seed):
        return [test.motions[(it.index + 1) % len(test)][: it.length] for it in items for _ in range(samples)]
    return MotionSource("Other clip", generate)


def noisy_source(test: TestSet, sigma: float, calls: list) -> MotionSource:
    """A stochastic source: the real crop plus a per-sample constant offset N(0, sigma²) on the first dims."""
    def generate(items, samples, seed):
        calls.append((len(items), samples))
        rng = np.random.default_rng(seed)
        out = []
        for it in items:
            for _ in range(samples):
                m = test.crop(it).copy()
                m[:, :DIM] += rng.normal(0.0, sigma, DIM).astype(np.float32)
                out.append(m)
        return out
    return MotionSource("Noisy", generate, stochastic=True)


# -- items -----------------------------------------------------------------------------------------


def test_pools_are_shuffled_cropped_and_sorted_by_caption_length(data):
    folder, test, _ = data
    assert len(test) == N_TEST and len(test.captions[0]) == 2
    pools = draw_pools(test, 5, np.random.default_rng(0))
    assert [len(p) for p in pools] == [5, 5, 5]  # 16 items: the remainder is dropped
    items = [it for p in pools for it in p]
    assert len({it.index for it in items}) == 15
    for p in pools:
        sent = [len(it.tokens) for it in p]
        assert sent == sorted(sent, reverse=True)
    for it in items:
        full = len(test.motions[it.index])
        assert it.length % 4 == 0 and it.length in (full // 4 * 4, full // 4 * 4 - 4)
        assert 0 <= it.start <= full - it.length and test.crop(it).shape == (it.length, 263)
        assert it.caption in [c[0] for c in test.captions[it.index]]
    short = [len(test.motions[it.index]) // 4 * 4 - it.length for seed in range(20)
             for it in draw_pools(test, 16, np.random.default_rng(seed))[0]]
    assert 0.2 < np.mean(np.array(short) == 4) < 0.45  # the one-unit-shorter branch, drawn 1 time in 3
    again = draw_pools(test, 5, np.random.default_rng(0))
    assert again == pools and draw_pools(test, 5, np.random.default_rng(1)) != pools


def test_derived_seeds_are_stable_and_distinct():
    assert derive_seed(0, 1, 2) == derive_seed(0, 1, 2) and derive_seed(0, 1, 2) != derive_seed(0, 2, 1)
    assert 0 <= derive_seed(7) < 2**63


def test_stat_interval_is_196_std_over_sqrt_n():
    s = Stat.of([1.0, 3.0])
    assert s.mean == 2.0 and s.interval == pytest.approx(1.96 * 1.0 / np.sqrt(2)) and s.values == [1.0, 3.0]
    assert Stat.of([0.25]).interval == 0.0


# -- the protocol ----------------------------------------------------------------------------------


def test_identical_embeddings_score_perfectly_and_a_wrong_source_does_not(data):
    folder, test, evaluation = data
    result = run_protocol(test, [real_source(test), other_clip_source(test)], evaluation, ProtocolOptions(**OPTS))
    real, other = (r.metrics for r in result.rows)
    for k in ("top1", "top2", "top3"):
        assert real[k].mean == 1.0 and real[k].interval == 0.0 and result.ground_truth[k].mean == 1.0
    assert real["mm_dist"].mean < 1e-5 and abs(real["fid"].mean) < 1e-4
    assert other["top1"].mean < 0.5 and other["mm_dist"].mean > 1.0
    assert "mmodality" not in real  # deterministic rows have no MModality
    assert real["diversity"].mean == pytest.approx(result.ground_truth["diversity"].mean, rel=1e-5)
    assert set(PHYSICS_KEYS) <= set(real) and all(np.isfinite(real[k].mean) for k in PHYSICS_KEYS)
    assert (result.test_items, result.pooled_items, result.diversity_times, result.mm_texts) == (16, 16, 10, 0)
    assert all(len(s.values) == 2 for s in real.values())
    # physics of replication 1 = mean_physics_metrics over all its clips (pools from the stated seed stream)
    pools = draw_pools(test, 8, np.random.default_rng(derive_seed(5, 1, 0)))
    clips = [features_to_joints(test.motions[(it.index + 1) % len(test)][: it.length]) for p in pools for it in p]
    expected = mean_physics_metrics(clips).as_dict()
    assert {k: other[k].values[1] for k in PHYSICS_KEYS} == pytest.approx(expected, rel=1e-9)


def test_mmodality_measures_the_spread_of_repeated_generations(data):
    folder, test, evaluation = data
    calls = []
    result = run_protocol(test, [noisy_source(test, 0.1, calls)], evaluation, ProtocolOptions(**OPTS))
    m = result.rows[0].metrics
    # E|N(0, 2σ²I_8)| = σ√2·E[chi_8] for two distinct generations, 0 where the reference's two draws
    # pick the same one; the draws follow the documented seeds [seed, r, 3].
    distinct = [np.mean(np.not_equal(*multimodality_indices(4, 2, np.random.RandomState(derive_seed(5, r, 3) % 2**32))))
                for r in range(2)]
    expected = 0.1 * np.sqrt(2) * 2.7416 * np.mean(distinct)
    assert np.mean(distinct) > 0
    assert m["mmodality"].mean == pytest.approx(expected, rel=0.3)
    assert set(METRIC_KEYS) <= set(m) and m["top1"].mean > 0.9  # the first generation scores the rest
    assert calls == [(8, 4)] * 4  # every text gets 4 generations, one batched call per pool
    calls.clear()
    guo = run_protocol(test, [noisy_source(test, 0.1, calls)], evaluation, ProtocolOptions(**OPTS, mm_texts=5))
    assert guo.mm_texts == 5
    mm_calls = [c for c in calls if c[1] == 4]
    assert sum(n for n, _ in mm_calls) == 10 and sum(n for n, s in calls if s == 1) == 2 * 16 - 10


def test_seeds_repeat_and_replications_give_intervals(data):
    folder, test, evaluation = data
    calls = []
    a = run_protocol(test, [noisy_source(test, 0.5, calls)], evaluation, ProtocolOptions(**OPTS))
    b = run_protocol(test, [noisy_source(test, 0.5, calls)], evaluation, ProtocolOptions(**OPTS))
    c = run_protocol(test, [noisy_source(test, 0.5, calls)], evaluation, ProtocolOptions(**{**OPTS, "seed": 6}))
    assert a.rows[0].metrics["fid"].values == b.rows[0].metrics["fid"].values
    assert a.rows[0].metrics["fid"].values != c.rows[0].metrics["fid"].values
    assert a.rows[0].metrics["fid"].interval > 0  # two replications that differ
    one = run_protocol(test, [noisy_source(test, 0.5, calls)], evaluation, ProtocolOptions(**{**OPTS,
                                                                                              "replications": 1}))
    assert all(s.interval == 0.0 for s in one.rows[0].metrics.values())


def test_too_small_splits_and_options_are_refused(data):
    folder, test, evaluation = data
    with pytest.raises(DatasetError, match="16 items do not fill one pool of 32"):
        run_protocol(test, [real_source(test)], evaluation, ProtocolOptions(replications=1))
    with pytest.raises(ValueError, match="Diversity: 100 pairs need more than 100 pooled items"):
        run_protocol(test, [real_source(test)], evaluation, ProtocolOptions(replications=1, pool=8))
    with pytest.raises(ValueError, match="MModality: 20 texts asked"):
        run_protocol(test, [noisy_source(test, 0.1, [])], evaluation, ProtocolOptions(**OPTS, mm_texts=20))
    with pytest.raises(ValueError, match="mm_times must be below mm_repeats"):
        ProtocolOptions(mm_repeats=10, mm_times=10)
    with pytest.raises(ValueError, match="Short: returned 1 motions, expected 8"):
        run_protocol(test, [MotionSource("Short", lambda items, s, seed: [test.crop(items[0])])], evaluation,
                     ProtocolOptions(**OPTS))


# -- the real sources: VQ-VAE, pipeline, retrieval ----------------------------------------------------


def tiny_pipeline_with_codebook():
    """test_pipeline's tiny pipeline with a random codebook: its untrained VQ-VAE's codebook is all zeros
    (it is initialised from the first training batch), which would decode every token sequence alike."""
    pipe = tiny_pipeline()
    codebook = pipe.vq_vae.quantizer.codebook
    codebook.copy_(torch.randn(codebook.shape, generator=torch.Generator().manual_seed(3)))
    return pipe


@pytest.fixture(scope="module")
def pipe():
    return tiny_pipeline_with_codebook()


def test_pipeline_and_vq_rows_keep_ground_truth_lengths(data, pipe):
    folder, test, _ = data
    items = [EvalItem(0, "a", "pose0 and", ("pose0/NOUN",), 36, 0), EvalItem(1, "b", "pose1", ("pose1/NOUN",), 52, 4)]
    source = pipeline_source(pipe, 1.0, 2, max_rows=4)
    made = source.generate(items, 3, 11)
    assert [len(m) for m in made] == [36] * 3 + [52] * 3 and all(m.shape[1] == 263 for m in made)
    assert not np.array_equal(made[3], made[4])  # samples of one prompt differ
    again = source.generate(items, 3, 11)
    assert all(np.array_equal(x, y) for x, y in zip(made, again, strict=True))
    assert source.stochastic and source.name == "MDD (s = 1, 2 steps)"
    rec = vq_source(test, pipe.vq_vae).generate(items, 1, 0)
    assert [m.shape for m in rec] == [(36, 263), (52, 263)]
    x = pipe.vq_vae.normalize(torch.from_numpy(test.crop(items[1]))[None])
    expected = pipe.vq_vae.denormalize(pipe.vq_vae.decode(pipe.vq_vae.encode(x))).numpy()[0]
    np.testing.assert_allclose(rec[1], expected, rtol=1e-5, atol=1e-5)


def test_retrieval_returns_the_training_motion_with_the_same_caption(data, pipe):
    folder, test, _ = data
    retrieval = CaptionRetrieval(pipe.text_encoder, folder)
    assert len(retrieval.motions) == N_TRAIN
    items = [EvalItem(k, "", test.captions[k][1][0], (), 40, 0) for k in range(N_TRAIN)]  # = train k's first
    assert retrieval.nearest([it.caption for it in items], [40] * N_TRAIN) == list(range(N_TRAIN))
    out = retrieval(items, 2, 0)
    assert len(out) == 2 * N_TRAIN and all(len(m) == 40 for m in out)
    np.testing.assert_array_equal(out[6], retrieval.motions[3][:40])
    np.testing.assert_array_equal(out[7], out[6])
    # too long a request: only items at least that long compete
    longest = int(np.argmax([len(m) for m in retrieval.motions]))
    assert retrieval.nearest([items[0].caption], [len(retrieval.motions[longest])]) == [longest]


def test_every_row_end_to_end_with_a_tiny_pipeline(data, pipe):
    folder, test, evaluation = data
    sources = [real_source(test), vq_source(test, pipe.vq_vae), pipeline_source(pipe, 0.0, 2),
               retrieval_source(pipe.text_encoder, folder)]
    result = run_protocol(test, sources, evaluation, ProtocolOptions(**{**OPTS, "mm_repeats": 3, "mm_times": 2}))
    names = [r.name for r in result.rows]
    assert names == ["Real motion", "VQ-VAE (reconstruction)", "MDD (s = 0, 2 steps)",
                     "Retrieval (nearest training caption)"]
    rows = {r.name: r.metrics for r in result.rows}
    assert "mmodality" in rows["MDD (s = 0, 2 steps)"] and rows["MDD (s = 0, 2 steps)"]["mmodality"].mean > 0
    assert all("mmodality" not in m for n, m in rows.items() if not n.startswith("MDD"))
    for metrics in rows.values():
        assert all(np.isfinite(s.mean) for s in metrics.values())
    # an untrained tokenizer and generator are far from real motion; real motion is not
    assert rows["MDD (s = 0, 2 steps)"]["fid"].mean > 100 * max(rows["Real motion"]["fid"].mean, 1e-3)
    assert rows["VQ-VAE (reconstruction)"]["top1"].mean < 1.0 == rows["Real motion"]["top1"].mean
    data_dict = result.to_dict()
    assert "ground-truth lengths" in data_dict["length_regime"] and data_dict["evaluator"] == "a fake evaluator"
