"""The text-to-motion metrics exactly as the field computes them (REFERENCE §6.1).

Pure numpy/scipy: no torch, no model, no files. Each function mirrors one function of
T2M-GPT's ``utils/eval_trans.py`` (the maths is the same as Guo et al.'s
``utils/metrics.py``) and is checked against golden outputs of that code in
``tests/fixtures/metrics``. Results are plain Python floats or float64 arrays.

Deliberate departures from the reference, each documented where it happens:

* ``euclidean_distance_matrix`` keeps the expansion formula (so every finite value is the
  reference's, bit for bit) but clamps tiny negative squared distances to 0 before the
  square root instead of returning NaN.
* Everything is computed in float64 (the reference mixes float32 means with float64
  covariances when fed float32 embeddings; the difference is below 1e-7 relative).
* Random draws use a private ``np.random.RandomState`` instead of the global
  ``np.random`` state; seeded the same way, it yields the same indices.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

__all__ = [
    "activation_statistics",
    "diversity",
    "diversity_indices",
    "diversity_seeded",
    "euclidean_distance_matrix",
    "frechet_distance",
    "frechet_distance_from_stats",
    "mm_dist",
    "multimodality",
    "multimodality_from_indices",
    "multimodality_indices",
    "r_precision",
    "r_precision_per_pool",
]

Seed = int | np.random.RandomState


def _as_2d(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array (samples, features), got shape {x.shape}")
    return x


def _rng(seed: Seed) -> np.random.RandomState:
    # The legacy generator: RandomState(s).choice(...) gives exactly what
    # np.random.seed(s); np.random.choice(...) gives, without touching global state.
    if isinstance(seed, np.random.RandomState):
        return seed
    return np.random.RandomState(seed)


def euclidean_distance_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise distances ``dist[i, j] = |a_i - b_j|`` of (N1, D) and (N2, D) -> (N1, N2) float64.

    Computed as the reference does, ``sqrt(-2 a.b + |a|^2 + |b|^2)``. Rounding can make the
    radicand slightly negative when a row of ``a`` (almost) equals a row of ``b``; the
    reference then returns NaN, which ``argsort`` ranks *last* - the true nearest neighbour
    would count as the worst match. We clamp those values to 0 (the distance the formula
    approximates). Wherever the reference's result is finite, ours is identical.
    """
    a = _as_2d(a, "a")
    b = _as_2d(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b: feature sizes differ ({a.shape[1]} vs {b.shape[1]})")
    d1 = -2.0 * np.dot(a, b.T)
    d2 = np.sum(np.square(a), axis=1, keepdims=True)
    d3 = np.sum(np.square(b), axis=1)
    return np.sqrt(np.maximum(d1 + d2 + d3, 0.0))


def _pools(n: int, batch_size: int, name: str) -> int:
    if batch_size < 1:
        raise ValueError(f"batch_size: must be >= 1, got {batch_size}")
    n_pools = n // batch_size
    if n_pools == 0:
        raise ValueError(f"{name}: {n} rows do not fill one pool of batch_size={batch_size}")
    return n_pools


def r_precision_per_pool(
    text_emb: np.ndarray, motion_emb: np.ndarray, top_k: int = 3, batch_size: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Per pool: hits at top-1..top-k (n_pools, top_k) int64 and the distance trace (n_pools,).

    Pool b holds rows [b*batch_size, (b+1)*batch_size); a remainder is dropped, as the
    reference's DataLoader does with ``drop_last=True``. Within a pool, the motions are
    ranked for each text by ``argsort`` of its distance row; hit at k if the text's own
    motion is among the first k.
    """
    text_emb = _as_2d(text_emb, "text_emb")
    motion_emb = _as_2d(motion_emb, "motion_emb")
    if text_emb.shape != motion_emb.shape:
        raise ValueError(f"text_emb and motion_emb: shapes differ ({text_emb.shape} vs {motion_emb.shape})")
    if not 1 <= top_k <= batch_size:
        raise ValueError(f"top_k: must be in 1..batch_size={batch_size}, got {top_k}")
    n_pools = _pools(len(text_emb), batch_size, "text_emb")
    hits = np.zeros((n_pools, top_k), dtype=np.int64)
    traces = np.zeros(n_pools, dtype=np.float64)
    own = np.arange(batch_size)[:, None]
    for p in range(n_pools):
        rows = slice(p * batch_size, (p + 1) * batch_size)
        dist = euclidean_distance_matrix(text_emb[rows], motion_emb[rows])
        traces[p] = np.trace(dist)
        ranks = np.argsort(dist, axis=1)[:, :top_k]
        found = np.logical_or.accumulate(ranks == own, axis=1)
        hits[p] = found.sum(axis=0)
    return hits, traces


def r_precision(text_emb: np.ndarray, motion_emb: np.ndarray, top_k: int = 3, batch_size: int = 32) -> np.ndarray:
    """R-precision top-1..top-k (float64 array of length ``top_k``): summed hits / pooled samples."""
    hits, _ = r_precision_per_pool(text_emb, motion_emb, top_k, batch_size)
    return hits.sum(axis=0) / float(hits.shape[0] * batch_size)


def mm_dist(text_emb: np.ndarray, motion_emb: np.ndarray, batch_size: int = 32) -> float:
    """MM-Dist ("matching score"): mean distance of each text to its own motion, over the same pools."""
    _, traces = r_precision_per_pool(text_emb, motion_emb, 1, batch_size)
    return float(traces.sum() / (len(traces) * batch_size))


def activation_statistics(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and covariance (D, D) of (N, D) activations: ``np.cov(rowvar=False)``, ddof 1."""
    x = _as_2d(x, "x")
    if len(x) < 2:
        raise ValueError(f"x: needs at least 2 rows for a covariance, got {len(x)}")
    return np.mean(x, axis=0), np.cov(x, rowvar=False)


def frechet_distance_from_stats(
    mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray, eps: float = 1e-6
) -> float:
    """Fréchet distance between N(mu1, sigma1) and N(mu2, sigma2), with the reference's safeguards.

    ``|mu1 - mu2|^2 + tr(s1) + tr(s2) - 2 tr(sqrtm(s1 s2))``. If ``sqrtm`` returns non-finite
    values, retry with ``eps * I`` added to both covariances. A complex result is accepted
    (real part kept) only if every *diagonal* imaginary part is within 1e-3 of 0; otherwise
    ``ValueError``.
    """
    mu1 = np.atleast_1d(np.asarray(mu1, dtype=np.float64))
    mu2 = np.atleast_1d(np.asarray(mu2, dtype=np.float64))
    sigma1 = np.atleast_2d(np.asarray(sigma1, dtype=np.float64))
    sigma2 = np.atleast_2d(np.asarray(sigma2, dtype=np.float64))
    if mu1.shape != mu2.shape:
        raise ValueError(f"mu1 and mu2: shapes differ ({mu1.shape} vs {mu2.shape})")
    if sigma1.shape != sigma2.shape or sigma1.shape != (mu1.shape[0], mu1.shape[0]):
        d = mu1.shape[0]
        raise ValueError(f"sigma1 and sigma2: expected ({d}, {d}), got {sigma1.shape} and {sigma2.shape}")
    diff = mu1 - mu2
    # scipy >= 1.16 deprecates sqrtm(disp=False) and its error estimate; the plain call returns
    # the same square root on every supported scipy version.
    covmean = linalg.sqrtm(sigma1 @ sigma2)
    if not np.isfinite(covmean).all():
        offset = np.eye(sigma1.shape[0]) * eps
        covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise ValueError(f"FID: sqrtm has an imaginary component of {np.max(np.abs(covmean.imag)):.3g}")
        covmean = covmean.real
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def frechet_distance(real_emb: np.ndarray, gen_emb: np.ndarray) -> float:
    """FID between two sets of (N, D) embeddings (statistics in float64)."""
    mu1, s1 = activation_statistics(real_emb)
    mu2, s2 = activation_statistics(gen_emb)
    return frechet_distance_from_stats(mu1, s1, mu2, s2)


def _index_array(idx: np.ndarray, n: int, name: str) -> np.ndarray:
    idx = np.asarray(idx)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"{name}: expected a 1-D integer array, got {idx.dtype} of shape {idx.shape}")
    if len(idx) and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"{name}: indices must lie in 0..{n - 1}")
    return idx


def diversity(emb: np.ndarray, first_idx: np.ndarray, second_idx: np.ndarray) -> float:
    """Mean distance between ``emb[first_idx[i]]`` and ``emb[second_idx[i]]`` (pairs may coincide)."""
    emb = _as_2d(emb, "emb")
    first = _index_array(first_idx, len(emb), "first_idx")
    second = _index_array(second_idx, len(emb), "second_idx")
    if first.shape != second.shape or len(first) == 0:
        raise ValueError(f"first_idx and second_idx: need equal, non-zero lengths, got {len(first)} and {len(second)}")
    return float(np.linalg.norm(emb[first] - emb[second], axis=1).mean())


def diversity_indices(num_samples: int, times: int | None = None, seed: Seed = 0) -> tuple[np.ndarray, np.ndarray]:
    """The reference's two independent draws of ``times`` indices without replacement.

    ``times`` defaults to the evaluation loop's choice: 300 if num_samples > 300, else 100.
    The reference asserts num_samples > times; so do we.
    """
    if times is None:
        times = 300 if num_samples > 300 else 100
    if num_samples <= times:
        raise ValueError(f"num_samples: diversity over {times} pairs needs more than {times} samples, "
                         f"got {num_samples}")
    rng = _rng(seed)
    first = rng.choice(num_samples, times, replace=False)
    second = rng.choice(num_samples, times, replace=False)
    return first, second


def diversity_seeded(emb: np.ndarray, seed: Seed = 0, times: int | None = None) -> float:
    """Diversity with the pairs drawn as ``np.random.seed(seed)`` + two ``choice`` calls would draw them."""
    emb = _as_2d(emb, "emb")
    first, second = diversity_indices(len(emb), times, seed)
    return diversity(emb, first, second)


def multimodality_indices(num_per_text: int, times: int = 10, seed: Seed = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two independent draws of ``times`` generation indices, shared by every text."""
    if num_per_text <= times:
        raise ValueError(f"emb_per_text: multimodality over {times} pairs needs more than {times} generations "
                         f"per text, got {num_per_text}")
    rng = _rng(seed)
    first = rng.choice(num_per_text, times, replace=False)
    second = rng.choice(num_per_text, times, replace=False)
    return first, second


def multimodality_from_indices(emb_per_text: np.ndarray, first_idx: np.ndarray, second_idx: np.ndarray) -> float:
    """Mean over texts and k of ``|emb[:, first[k]] - emb[:, second[k]]|`` for (texts, generations, D)."""
    emb = np.asarray(emb_per_text, dtype=np.float64)
    if emb.ndim != 3:
        raise ValueError(f"emb_per_text: expected (texts, generations, features), got shape {emb.shape}")
    first = _index_array(first_idx, emb.shape[1], "first_idx")
    second = _index_array(second_idx, emb.shape[1], "second_idx")
    if first.shape != second.shape or len(first) == 0:
        raise ValueError(f"first_idx and second_idx: need equal, non-zero lengths, got {len(first)} and {len(second)}")
    return float(np.linalg.norm(emb[:, first] - emb[:, second], axis=2).mean())


def multimodality(emb_per_text: np.ndarray, times: int = 10, seed: Seed = 0) -> float:
    """MModality with the reference's draws (``np.random.seed(seed)`` then two ``choice`` calls)."""
    emb = np.asarray(emb_per_text)
    if emb.ndim != 3:
        raise ValueError(f"emb_per_text: expected (texts, generations, features), got shape {emb.shape}")
    first, second = multimodality_indices(emb.shape[1], times, seed)
    return multimodality_from_indices(emb, first, second)
