"""The evaluator's training data: windows for movement pre-training and text-motion batches (R§6.2).

Batches are built as text-to-motion's ``Text2MotionDatasetV2`` and ``MotionDatasetV2`` build them:

* statistics: the dataset's ``Mean``/``Std`` with the feature weighting applied (root and foot
  contacts' Std ÷ ``feat_bias``); once by default, twice (÷25) as the reference's in-place code does;
* matching items: :meth:`HumanML3DFolder.items` (sub-span captions as their own items, 40..199
  frames), a random caption per item, its tokens through :meth:`WordVectorizer.sentence`, the motion
  cropped to a multiple of ``unit_length`` (⌊L/4⌋·4 with probability 2/3, (⌊L/4⌋−1)·4 with 1/3) at a
  random start, z-normalised, zero-padded to 196 frames;
* the rows of a batch ordered by motion length, longest first, as the reference's trainer reorders
  them before it rolls the batch to make negatives;
* pre-training windows: every position of a ``window``-frame window in every train clip long enough.

Every random draw comes from the ``rng`` a caller passes, so a batch is a function of its seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.data.pos import PosTagger, caption_tokens
from mdd_core.errors import DatasetError
from mdd_core.evaluation.words import MAX_TEXT_LEN, WordVectorizer
from mdd_core.representation import apply_feat_bias

FEAT_BIAS = 5.0


def evaluator_statistics(
    folder: HumanML3DFolder, feat_bias: float = FEAT_BIAS, applications: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The evaluator's normalisation: the dataset's Mean and its Std with the feature weighting."""
    mean, std = folder.mean_std()
    if not (std > 0).all():
        raise DatasetError(f"{folder.root / 'Std.npy'}: every entry must be positive")
    return mean, apply_feat_bias(std, feat_bias, applications, folder.info.skeleton)


def crop_length(length: int, unit_length: int, rng: np.random.Generator) -> int:
    """The reference's length draw: ⌊L/u⌋·u with probability 2/3, (⌊L/u⌋−1)·u with 1/3."""
    units = length // unit_length
    if units < 2:
        raise ValueError(f"length {length}: needs at least {2 * unit_length} frames")
    double = rng.integers(0, 3) == 2  # np.random.choice(['single', 'single', 'double'])
    return (units - 1 if double else units) * unit_length


@dataclasses.dataclass
class MatchBatch:
    """What the evaluator sees: captions as word vectors + POS one-hots, motions normalised and padded."""

    word_embs: torch.Tensor  # (B, max_text_len + 2, dim_word)
    pos_onehot: torch.Tensor  # (B, max_text_len + 2, 15)
    cap_lens: torch.Tensor  # (B,) int64, real rows incl. sos/eos
    motions: torch.Tensor  # (B, max_motion_length, D) z-normalised, zeros past m_lens
    m_lens: torch.Tensor  # (B,) int64, multiples of unit_length
    names: list[str]

    def to(self, device: torch.device | str) -> MatchBatch:
        return dataclasses.replace(
            self,
            word_embs=self.word_embs.to(device),
            pos_onehot=self.pos_onehot.to(device),
            motions=self.motions.to(device),
        )

    def __len__(self) -> int:
        return len(self.names)


class MatchingSet:
    """The items of one split, normalised once, drawn into :class:`MatchBatch` es."""

    def __init__(
        self,
        folder: HumanML3DFolder,
        split: str,
        mean: np.ndarray,
        std: np.ndarray,
        *,
        tagger: PosTagger | None = None,
        unit_length: int = 4,
        max_motion_length: int = 196,
        max_text_len: int = MAX_TEXT_LEN,
    ) -> None:
        self.unit_length, self.max_motion_length, self.max_text_len = unit_length, max_motion_length, max_text_len
        self.names: list[str] = []
        self.motions: list[np.ndarray] = []
        self.tokens: list[list[tuple[str, ...]]] = []
        for item in folder.items(split):
            captions = [_tokens(c.text, c.tokens, tagger, folder, item.clip_id) for c in item.captions]
            if len(item.motion) < 2 * unit_length:
                continue
            self.names.append(item.name)
            self.motions.append(((item.motion - mean) / std).astype(np.float32))
            self.tokens.append(captions)
        longest = max((len(m) for m in self.motions), default=0)
        if longest // unit_length * unit_length > max_motion_length:
            raise DatasetError(f"{folder.root} [{split}]: items of {longest} frames exceed {max_motion_length}")

    def __len__(self) -> int:
        return len(self.names)

    def all_tokens(self) -> list[tuple[str, ...]]:
        return [t for caps in self.tokens for t in caps]

    def batch(self, indices: Sequence[int], vectorizer: WordVectorizer, rng: np.random.Generator) -> MatchBatch:
        rows = []
        for i in indices:
            tokens = self.tokens[i][int(rng.integers(0, len(self.tokens[i])))]
            words, pos, sent_len = vectorizer.sentence(tokens, self.max_text_len)
            motion = self.motions[i]
            m_len = crop_length(len(motion), self.unit_length, rng)
            start = int(rng.integers(0, len(motion) - m_len + 1))
            padded = np.zeros((self.max_motion_length, motion.shape[1]), dtype=np.float32)
            padded[:m_len] = motion[start : start + m_len]
            rows.append((words, pos, sent_len, padded, m_len, self.names[i]))
        # Longest motion first (ties: longest caption first), the order the reference rolls.
        rows.sort(key=lambda r: (-r[4], -r[2]))
        return MatchBatch(
            word_embs=torch.from_numpy(np.stack([r[0] for r in rows])),
            pos_onehot=torch.from_numpy(np.stack([r[1] for r in rows])),
            cap_lens=torch.tensor([r[2] for r in rows], dtype=torch.int64),
            motions=torch.from_numpy(np.stack([r[3] for r in rows])),
            m_lens=torch.tensor([r[4] for r in rows], dtype=torch.int64),
            names=[r[5] for r in rows],
        )

    def fixed_batches(self, vectorizer: WordVectorizer, batch_size: int, seed: int) -> list[MatchBatch]:
        """One pass in a seeded order, ``drop_last`` (one batch of all items when fewer than a batch)."""
        if len(self) == 0:
            return []
        rng = np.random.default_rng([seed, 2])
        order = rng.permutation(len(self))
        size = min(batch_size, len(self))
        return [self.batch(order[k : k + size], vectorizer, rng) for k in range(0, len(order) - size + 1, size)]


def _tokens(text: str, tokens: tuple[str, ...], tagger: PosTagger | None, folder: HumanML3DFolder,
            clip_id: str) -> tuple[str, ...]:
    if tokens:
        return tuple(tokens)
    if tagger is None:
        raise DatasetError(f"{folder.root / 'texts' / (clip_id + '.txt')}: caption {text!r} has no word/POS tokens "
                           "(pass a tagger)")
    return tuple(caption_tokens(text, tagger))


class WindowSet:
    """Every ``window``-frame window of the given normalised clips, addressed by one flat index."""

    def __init__(self, clips: Sequence[np.ndarray], window: int) -> None:
        self.clips = [c for c in clips if len(c) >= window]
        self.window = window
        counts = np.array([len(c) - window + 1 for c in self.clips], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def batch(self, indices: Sequence[int]) -> torch.Tensor:
        idx = np.asarray(indices, dtype=np.int64)
        clip = np.searchsorted(self.offsets, idx, side="right") - 1
        starts = idx - self.offsets[clip]
        return torch.from_numpy(np.stack([self.clips[c][s : s + self.window] for c, s in zip(clip, starts,
                                                                                           strict=True)]))

    def spread(self, count: int) -> np.ndarray:
        """``count`` window indices spread evenly over all windows (a fixed validation set)."""
        return np.unique(np.linspace(0, len(self) - 1, num=min(count, len(self))).astype(np.int64))


def load_windows(folder: HumanML3DFolder, split: str, mean: np.ndarray, std: np.ndarray, window: int) -> WindowSet:
    """The normalised clips of ``split`` with at least ``window`` frames (missing files skipped)."""
    clips = []
    for clip_id in folder.ids(split):
        if folder.motion_path(clip_id).is_file():
            motion = folder.load_motion(clip_id)
            if len(motion) >= window:
                clips.append(((motion - mean) / std).astype(np.float32))
    return WindowSet(clips, window)
