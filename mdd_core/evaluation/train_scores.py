"""Scores of a trained evaluator: R-precision and MM-Dist per pool, their chance levels, word coverage."""

from __future__ import annotations

import numpy as np
import torch

from mdd_core.evaluation.data import MatchBatch, MatchingSet
from mdd_core.evaluation.evaluator import MotionTextEvaluator
from mdd_core.evaluation.metrics import mm_dist, r_precision
from mdd_core.evaluation.words import WordVectorizer


def chance_levels(pool: int, top_k: int = 3) -> list[float]:
    """Top-1..k R-precision of a random ranking in pools of ``pool``."""
    return [min(k, pool) / pool for k in range(1, top_k + 1)]


@torch.no_grad()
def matching_scores(evaluator: MotionTextEvaluator, batches: list[MatchBatch]) -> dict[str, float]:
    """R-precision top-1..3 and MM-Dist with each batch as one pool, plus the chance levels."""
    if not batches:
        raise ValueError("matching_scores: no batches")
    text, motion = [], []
    for b in batches:
        text.append(evaluator.embed_text(b.word_embs, b.pos_onehot, b.cap_lens).cpu().numpy())
        motion.append(evaluator.embed_motion(b.motions, b.m_lens).cpu().numpy())
    pool = len(batches[0])
    t, m = np.concatenate(text), np.concatenate(motion)
    top = r_precision(t, m, top_k=min(3, pool), batch_size=pool)
    out = {f"top{k + 1}": float(v) for k, v in enumerate(top)}
    out.update({f"chance_top{k + 1}": c for k, c in enumerate(chance_levels(pool, len(top)))})
    out.update({"mm_dist": mm_dist(t, m, batch_size=pool), "pool": pool, "samples": len(t)})
    return out


def word_coverage(words: WordVectorizer, data: MatchingSet) -> float:
    """Share of caption tokens whose word has a vector (the others read as 'unk')."""
    tokens = [t.rpartition("/")[0] for caption in data.all_tokens() for t in caption]
    return sum(w in words for w in tokens) / max(len(tokens), 1)
