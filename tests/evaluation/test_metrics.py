"""The metrics against the golden outputs of T2M-GPT's own functions (tests/fixtures/metrics)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from mdd_core.evaluation import metrics as M

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "metrics"
REL = 1e-6


@pytest.fixture(scope="module")
def data():
    with np.load(FIXTURES / "public.npz") as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def expected():
    return json.loads((FIXTURES / "public.json").read_text())


@pytest.mark.parametrize("which, key", [("real", "motion_embeddings"), ("generated", "generated_embeddings")])
def test_r_precision_and_mm_dist_match_reference(data, expected, which, key):
    ref = expected["float64"][f"R_precision_{which}"]
    text, motion = data["text_embeddings"], data[key]
    top = M.r_precision(text, motion, top_k=3, batch_size=32)
    assert top.dtype == np.float64
    assert top.tolist() == ref["R_precision_top1_2_3"]  # exact: counts / 576
    hits, traces = M.r_precision_per_pool(text, motion, top_k=3, batch_size=32)
    assert hits.tolist() == [b["top_k_hits"] for b in ref["per_batch"]]
    np.testing.assert_allclose(traces, [b["matching_score_sum"] for b in ref["per_batch"]], rtol=REL)
    mm = M.mm_dist(text, motion, batch_size=32)
    assert isinstance(mm, float)
    assert mm == pytest.approx(ref["matching_score"], rel=REL)


@pytest.mark.parametrize("which, key", [("real", "motion_embeddings"), ("generated", "generated_embeddings")])
def test_float32_input_matches_reference_float32_path(data, expected, which, key):
    ref = expected["float32_path"][f"R_precision_{which}"]
    top = M.r_precision(data["text_embeddings"], data[key])
    assert top.tolist() == ref["R_precision_top1_2_3"]
    assert M.mm_dist(data["text_embeddings"], data[key]) == pytest.approx(ref["matching_score"], rel=REL)


def test_r_precision_drops_the_remainder_like_drop_last(data):
    text, motion = data["text_embeddings"], data["motion_embeddings"]
    full = M.r_precision_per_pool(text[:64], motion[:64])
    ragged = M.r_precision_per_pool(text[:64 + 31], motion[:64 + 31])
    np.testing.assert_array_equal(full[0], ragged[0])
    np.testing.assert_array_equal(M.r_precision(text[:95], motion[:95]), M.r_precision(text[:64], motion[:64]))
    with pytest.raises(ValueError, match="batch_size=32"):
        M.r_precision(text[:31], motion[:31])


@pytest.mark.slow  # ~12 s: the reference FID on large feature sets
def test_fid_matches_reference(data, expected):
    ref = expected["float64"]
    real, gen = data["motion_embeddings"], data["generated_embeddings"]
    assert M.frechet_distance(real, gen) == pytest.approx(ref["FID_real_vs_generated"], rel=REL)
    assert M.frechet_distance(real, gen) == pytest.approx(expected["float32_path"]["FID_real_vs_generated"], rel=REL)
    mu1, s1 = M.activation_statistics(real)
    mu2, s2 = M.activation_statistics(gen)
    assert s1.dtype == np.float64 and mu1.dtype == np.float64
    terms = ref["FID_terms"]
    assert float((mu1 - mu2) @ (mu1 - mu2)) == pytest.approx(terms["mean_diff_sq"], rel=REL)
    assert float(np.trace(s1)) == pytest.approx(terms["trace_cov_real"], rel=REL)
    assert float(np.trace(s2)) == pytest.approx(terms["trace_cov_generated"], rel=REL)
    assert M.frechet_distance(real, real) == pytest.approx(0.0, abs=1e-8)


def test_fid_uses_no_deprecated_scipy_argument(data):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        M.frechet_distance(data["motion_embeddings"][:100, :8], data["generated_embeddings"][:100, :8])


def test_fid_retries_with_eps_when_sqrtm_is_not_finite():
    # sqrtm([[0, 1], [0, 0]]) has no square root (scipy returns inf); with eps*I added it has one.
    s1 = np.array([[0.0, 1.0], [0.0, 0.0]])
    eye = np.eye(2)
    mu = np.zeros(2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fid = M.frechet_distance_from_stats(mu, s1, mu, eye, eps=1e-6)
    off = np.eye(2) * 1e-6
    from scipy import linalg

    expected = np.trace(s1) + 2.0 - 2.0 * np.trace(linalg.sqrtm((s1 + off) @ (eye + off)).real)
    assert np.isfinite(fid)
    assert fid == pytest.approx(expected, rel=1e-9)


def test_fid_imaginary_rule_looks_at_the_diagonal():
    mu = np.zeros(2)
    # A tiny negative eigenvalue gives a diagonal imaginary part of 1e-5: accepted, real part kept.
    fid = M.frechet_distance_from_stats(mu, np.diag([4.0, -1e-10]), mu, np.eye(2))
    assert fid == pytest.approx(4.0 - 1e-10 + 2.0 - 2.0 * 2.0, abs=1e-9)
    # A clearly negative eigenvalue: imaginary part 1 on the diagonal -> refused.
    with pytest.raises(ValueError, match="imaginary"):
        M.frechet_distance_from_stats(mu, np.diag([4.0, -1.0]), mu, np.eye(2))


def test_fid_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="mu1 and mu2"):
        M.frechet_distance_from_stats(np.zeros(2), np.eye(2), np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="x: needs at least 2 rows"):
        M.activation_statistics(np.zeros((1, 4)))


@pytest.mark.parametrize("which, key, seed_key", [
    ("real", "motion_embeddings", "real"), ("generated", "generated_embeddings", "generated")])
def test_diversity_seeded_draws_and_values(data, expected, which, key, seed_key):
    ref = expected["float64"][f"Diversity_{which}_300_seeded"]
    first, second = M.diversity_indices(576, seed=ref["np_random_seed"])
    np.testing.assert_array_equal(first, data[ref["first_indices_key"]])
    np.testing.assert_array_equal(second, data[ref["second_indices_key"]])
    assert M.diversity_seeded(data[key], seed=ref["np_random_seed"]) == pytest.approx(ref["value"], rel=REL)
    fixed = expected["float64"][f"Diversity_{which}_fixed_pairs"]
    assert M.diversity(data[key], data["div_fixed_first"], data["div_fixed_second"]) == pytest.approx(fixed, rel=REL)


def test_diversity_draws_equal_the_legacy_global_generator():
    state = np.random.get_state()  # noqa: NPY002 (the reference uses the global legacy generator)
    try:
        np.random.seed(77)  # noqa: NPY002 (the reference uses the global legacy generator)
        a = np.random.choice(400, 300, replace=False)  # noqa: NPY002 (the reference uses the global legacy generator)
        b = np.random.choice(400, 300, replace=False)  # noqa: NPY002 (the reference uses the global legacy generator)
    finally:
        np.random.set_state(state)  # noqa: NPY002 (the reference uses the global legacy generator)
    first, second = M.diversity_indices(400, seed=77)
    np.testing.assert_array_equal(first, a)
    np.testing.assert_array_equal(second, b)


def test_diversity_times_follow_the_loop_rule():
    assert len(M.diversity_indices(301)[0]) == 300
    assert len(M.diversity_indices(300)[0]) == 100
    with pytest.raises(ValueError, match="more than 100"):
        M.diversity_indices(100)


def test_multimodality_seeded_and_fixed(data, expected):
    ref = expected["float64"]["MModality_seeded"]
    first, second = M.multimodality_indices(30, 10, seed=ref["np_random_seed"])
    np.testing.assert_array_equal(first, data["mm_first"])
    np.testing.assert_array_equal(second, data["mm_second"])
    assert M.multimodality(data["mm_embeddings"], times=10, seed=2024) == pytest.approx(ref["value"], rel=REL)
    value = M.multimodality_from_indices(data["mm_embeddings"], data["mm_fixed_first"], data["mm_fixed_second"])
    assert value == pytest.approx(expected["float64"]["MModality_fixed_indices"], rel=REL)
    with pytest.raises(ValueError, match="more than 10"):
        M.multimodality(data["mm_embeddings"][:, :10], times=10)


def test_a_shared_random_state_continues_one_stream():
    rng = np.random.RandomState(5)
    a = M.diversity_indices(500, seed=rng)
    b = M.diversity_indices(500, seed=rng)
    assert not np.array_equal(a[0], b[0])
    c = np.random.RandomState(5)
    c.choice(500, 300, replace=False)
    c.choice(500, 300, replace=False)
    np.testing.assert_array_equal(b[0], c.choice(500, 300, replace=False))


def test_distance_clamps_rounding_negatives_instead_of_nan():
    # Float64 Gaussian rows against themselves: the expansion's radicand on the diagonal is
    # about -1e-13 for roughly a third of the rows, which the reference turns into NaN.
    x = np.random.default_rng(0).normal(size=(64, 512))
    with np.errstate(invalid="ignore"):
        raw = -2 * np.dot(x, x.T) + np.sum(np.square(x), axis=1, keepdims=True) + np.sum(np.square(x), axis=1)
        reference = np.sqrt(raw)
    ours = M.euclidean_distance_matrix(x, x)
    assert np.isfinite(ours).all()
    assert (ours[raw < 0] == 0).all()
    finite = np.isfinite(reference)
    np.testing.assert_array_equal(ours[finite], reference[finite])  # bit-identical elsewhere
    # Retrieval of identical pairs is therefore perfect; with NaN the own motion ranked last.
    hits, traces = M.r_precision_per_pool(x, x, top_k=1, batch_size=64)
    assert hits.tolist() == [[64]]
    assert traces[0] == pytest.approx(0.0, abs=1e-4)


def test_distance_matrix_is_correct_and_checks_shapes():
    a = np.array([[0.0, 0.0], [3.0, 4.0]])
    b = np.array([[0.0, 0.0], [6.0, 8.0], [3.0, 0.0]])
    np.testing.assert_allclose(M.euclidean_distance_matrix(a, b), [[0, 10, 3], [5, 5, 4]], atol=1e-12)
    with pytest.raises(ValueError, match="feature sizes"):
        M.euclidean_distance_matrix(a, np.zeros((2, 3)))
