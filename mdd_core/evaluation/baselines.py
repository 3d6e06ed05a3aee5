"""The retrieval baseline of the benchmark (issue 9): the training motion whose caption is nearest the prompt.

"Nearest" is under the pipeline's own HSA text encoder, the condition its denoiser sees (not the
evaluator's text encoder, which would let the baseline optimise the very embedding it is scored in):
each caption becomes the mean of its HSA output states over its real tokens, L2-normalised, and
captions are compared by cosine similarity. Among the training items at least as long as the
requested length, the one holding the most similar caption wins (ties: the first in split order); its
first ``length`` frames are returned. Deterministic: MModality does not apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.evaluation.protocol import EvalItem, MotionSource


@torch.no_grad()
def pooled_text_embeddings(text_encoder: Any, captions: Sequence[str], batch_size: int = 256) -> torch.Tensor:
    """(N, d) float32 on the CPU: the masked mean of the HSA states of each caption, L2-normalised."""
    out = []
    for k in range(0, len(captions), batch_size):
        enc = text_encoder(list(captions[k : k + batch_size]), truncate=True)
        mask = enc.mask.unsqueeze(-1).to(enc.states.dtype)
        mean = (enc.states * mask).sum(1) / mask.sum(1).clamp(min=1)
        out.append(torch.nn.functional.normalize(mean.float(), dim=-1).cpu())
    return torch.cat(out)


class CaptionRetrieval:
    """Training items, their captions' pooled HSA embeddings, and nearest-caption lookup."""

    def __init__(self, text_encoder: Any, folder: HumanML3DFolder, split: str = "train") -> None:
        self.text_encoder = text_encoder
        self.motions: list[np.ndarray] = []
        owners, texts = [], []
        for item in folder.items(split):
            for c in item.captions:
                owners.append(len(self.motions))
                texts.append(c.text)
            self.motions.append(item.motion)
        if not texts:
            raise DatasetError(f"{folder.root} [{split}]: no captioned items to retrieve from")
        unique = sorted(set(texts))
        row = {t: i for i, t in enumerate(unique)}
        self.embeddings = pooled_text_embeddings(text_encoder, unique)  # (U, d)
        self.caption_rows = torch.tensor([row[t] for t in texts])
        self.owners = torch.tensor(owners)
        self.lengths = torch.tensor([len(m) for m in self.motions])[self.owners]

    def nearest(self, prompts: Sequence[str], lengths: Sequence[int]) -> list[int]:
        """Index of the retrieved training item for each prompt (items shorter than its length excluded,
        unless none is long enough: then the longest items compete)."""
        sims = pooled_text_embeddings(self.text_encoder, prompts) @ self.embeddings.T  # (P, U)
        scores = sims[:, self.caption_rows]  # (P, captions)
        need = torch.as_tensor(list(lengths))[:, None]
        long_enough = self.lengths[None, :] >= torch.minimum(need, self.lengths.max())
        scores = scores.masked_fill(~long_enough, -torch.inf)
        return self.owners[scores.argmax(dim=1)].tolist()

    def __call__(self, items: Sequence[EvalItem], samples: int, seed: int) -> list[np.ndarray]:
        chosen = self.nearest([it.caption for it in items], [it.length for it in items])
        out = []
        for it, i in zip(items, chosen, strict=True):
            motion = self.motions[i]
            n = min(it.length, len(motion) // 4 * 4)
            out += [motion[:n]] * samples
        return out


def retrieval_source(text_encoder: Any, folder: HumanML3DFolder, split: str = "train") -> MotionSource:
    """The retrieval row: nearest training caption under ``text_encoder`` (a pipeline's HSA encoder)."""
    retrieval = CaptionRetrieval(text_encoder, folder, split)
    return MotionSource("Retrieval (nearest training caption)", retrieval, False,
                        f"the {split} motion whose caption is nearest the prompt (cosine of mean-pooled HSA states)")


__all__ = ["pooled_text_embeddings", "CaptionRetrieval", "retrieval_source"]
