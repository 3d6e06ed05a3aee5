"""A stand-in for Guo et al.'s evaluator whose embeddings are known by construction (protocol and
caption-eval tests): caption -> its first word's vector; motion -> the first ``dim`` dims of its
mean valid frame."""

from __future__ import annotations

import numpy as np
import torch

from mdd_core.evaluation.evaluator import EvaluatorConfig
from mdd_core.evaluation.words import WordVectorizer


class FakeEvaluator:
    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.config = EvaluatorConfig(dim_word=dim)

    def normalise(self, features):
        return torch.as_tensor(np.asarray(features), dtype=torch.float32)

    def embed_text(self, word_embs, pos_onehot, cap_lens):
        return torch.as_tensor(word_embs)[:, 1]

    def embed_motion(self, motions, m_lens):
        m = torch.as_tensor(motions)
        return torch.stack([m[i, : int(n), : self.dim].mean(0) for i, n in enumerate(m_lens)])


def fake_word_vectors(vectors: dict[str, np.ndarray], dim: int) -> WordVectorizer:
    """sos / eos / unk (zero vectors) and then ``vectors``' words, for :class:`FakeEvaluator`."""
    words = ["sos", "eos", "unk", *vectors]
    table = np.concatenate([np.zeros((3, dim), np.float32), np.stack(list(vectors.values()))])
    return WordVectorizer(words, table)
