"""Training data of the denoiser: token caches of several datasets, mixed by weight, with cached text.

A *source* is a dataset folder in HumanML3D layout (captions, ``dataset.json``) plus the token cache
``mdd tokenize`` made of it, a mixing weight and a caption-drop probability sigma (the paper's
"masked language diffusion"; defaults 0.05 for curated captions and 0.95 for automatic ones, as the
authors' code has them, R§4.6). Items follow T2M-GPT's token dataset: a clip with its whole-clip
captions, and one item per sub-span caption cut from the clip's tokens (``int(seconds * fps / 4)``).

Each step's global batch is a pure function of (seed, step), so resuming needs no iterator state and
every process of a DDP run sees the same global batch (``TokenBatch.shard`` takes its slice). Each
element picks its source by weight, then an item of that source uniformly (with replacement: a
source's share of the batch is its weight in expectation), a caption, whether it is dropped and the
optional augmentation of the authors (drop one token at the head or tail with probability 1/3).
Sequences longer than ``max_tokens`` are cropped at a random offset to a random length in
``[max_tokens - 9, max_tokens]`` (DEV's crop of long sequences, R§4.5).

Text: the frozen backbone's hidden states of every distinct caption are computed once and kept as
one float16 tensor (``CaptionCache``), saved in the run folder and reused on resume.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open

from mdd_core.data.humanml3d import DatasetInfo, HumanML3DFolder
from mdd_core.errors import CheckpointError, DatasetError
from mdd_core.io import atomic_path, load_tensors, read_json, save_tensors
from mdd_core.vq.tokenize import load_token_split

DEFAULT_CAPTION_DROP = {"curated": 0.05, "automatic": 0.95}
# Sub-span captions: T2M-GPT's token dataset keeps every non-empty span ("t2m-gpt"); "min-length"
# holds spans to the whole clips' minimum (the skeleton's shortest clip, 10 tokens on SMPL-22).
SPAN_RULES = ("t2m-gpt", "min-length")
TEXT_CACHE_FORMAT = "mdd-text-cache"
AUGMENT_PROBABILITY = 1.0 / 3.0


# ---------------------------------------------------------------------------
# Sources
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SourceSpec:
    """What the user asked for: ``data=DIR,tokens=DIR[,weight=W][,drop=P]``."""

    data: Path
    tokens: Path
    weight: float = 1.0
    caption_drop: float | None = None  # None: the default of the dataset's caption kind


def parse_source(spec: str) -> SourceSpec:
    """Parse ``data=DIR,tokens=DIR,weight=1,drop=0.05`` (weight and drop optional)."""
    fields: dict[str, str] = {}
    for part in spec.split(","):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in ("data", "tokens", "weight", "drop") or key in fields:
            raise ValueError(f"--source {spec!r}: expected data=DIR,tokens=DIR[,weight=W][,drop=P]; "
                             f"bad or repeated field {part!r}")
        fields[key] = value.strip()
    if "data" not in fields or "tokens" not in fields:
        raise ValueError(f"--source {spec!r}: needs both data=DIR and tokens=DIR")
    try:
        weight = float(fields.get("weight", "1"))
        drop = float(fields["drop"]) if "drop" in fields else None
    except ValueError:
        raise ValueError(f"--source {spec!r}: weight and drop must be numbers") from None
    return make_source_spec(Path(fields["data"]), Path(fields["tokens"]), weight, drop, where=f"--source {spec!r}")


def make_source_spec(data: Path, tokens: Path, weight: float = 1.0, caption_drop: float | None = None,
                     where: str = "source") -> SourceSpec:
    if not (math.isfinite(weight) and weight > 0):
        raise ValueError(f"{where}: weight must be a positive number, got {weight}")
    if caption_drop is not None and not 0.0 <= caption_drop <= 1.0:
        raise ValueError(f"{where}: drop must lie in 0..1, got {caption_drop}")
    return SourceSpec(Path(data), Path(tokens), float(weight), caption_drop)


@dataclasses.dataclass
class TokenItem:
    tokens: torch.Tensor  # (n,) long codes
    captions: list[str]


@dataclasses.dataclass
class Source:
    name: str
    info: DatasetInfo
    weight: float  # normalised over the sources
    caption_drop: float
    train: list[TokenItem]
    val: list[TokenItem]
    spans_kept: int = 0  # train sub-span items kept / dropped by the span rule
    spans_dropped: int = 0


def split_items(folder: HumanML3DFolder, cache: Path, split: str, frames_per_token: int, min_tokens: int,
                vq_config=None, span_min_tokens: int | None = None) -> tuple[list[TokenItem], int, int]:
    """Items of one split: whole clips with their whole-clip captions, one item per sub-span caption,
    and how many sub-span items were kept and dropped. Whole clips need ``min_tokens`` tokens, spans
    ``span_min_tokens`` (default the same)."""
    span_min = min_tokens if span_min_tokens is None else span_min_tokens
    tokens = load_token_split(cache, split, vq_config)
    fps = folder.info.fps
    items, kept, dropped = [], 0, 0
    for clip_id, clip_tokens in zip(tokens.ids, tokens.tokens, strict=True):
        try:
            captions = folder.load_captions(clip_id)
        except DatasetError:
            continue  # the reference loaders skip clips without captions
        whole = [c.text for c in captions if c.whole_clip and c.text.strip()]
        if whole and len(clip_tokens) >= min_tokens:
            items.append(TokenItem(clip_tokens.to(torch.long), whole))
        for c in captions:
            if c.whole_clip or not c.text.strip():
                continue
            span = clip_tokens[int(c.start * fps / frames_per_token): int(c.end * fps / frames_per_token)]
            if len(span) >= max(span_min, 1):
                items.append(TokenItem(span.to(torch.long).clone(), [c.text]))
                kept += 1
            else:
                dropped += 1
    return items, kept, dropped


def load_sources(specs: Sequence[SourceSpec], frames_per_token: int, min_tokens: int | None = None,
                 vq_config=None, vq_weights_sha256: str | None = None, spans: str = "t2m-gpt") -> list[Source]:
    """Read every source; token caches must come from the given VQ-VAE (config and weights).

    Whole clips shorter than ``min_tokens`` are left out (default: the skeleton's shortest clip, 40
    frames for SMPL-22, the shortest motion the pipeline generates); sub-span captions follow ``spans``
    (:data:`SPAN_RULES`; T2M-GPT's token training keeps every non-empty span)."""
    if not specs:
        raise ValueError("give at least one source (data=DIR,tokens=DIR)")
    if spans not in SPAN_RULES:
        raise ValueError(f"spans={spans!r}: expected one of {SPAN_RULES}")
    total = sum(s.weight for s in specs)
    sources = []
    for spec in specs:
        folder = HumanML3DFolder(spec.data)
        cache_info = read_json(spec.tokens / "cache.json")
        if vq_weights_sha256 is not None and cache_info.get("vq_weights_sha256") != vq_weights_sha256:
            raise CheckpointError(f"{spec.tokens}: tokens were made by other VQ-VAE weights than the given "
                                  "--vq (run mdd tokenize again)")
        if cache_info.get("frames_per_token", frames_per_token) != frames_per_token:
            raise CheckpointError(f"{spec.tokens}: {cache_info.get('frames_per_token')} frames per token, "
                                  f"expected {frames_per_token}")
        shortest = -(-folder.skeleton.min_frames // frames_per_token) if min_tokens is None else min_tokens
        span_min = 1 if spans == "t2m-gpt" else shortest
        train, kept, dropped = split_items(folder, spec.tokens, "train", frames_per_token, shortest, vq_config,
                                           span_min)
        if not train:
            raise DatasetError(f"{spec.data}: no train item has captions and at least {shortest} tokens")
        has_val = (spec.tokens / "tokens_val.safetensors").is_file() and folder.has_split("val")
        val = split_items(folder, spec.tokens, "val", frames_per_token, shortest, vq_config, span_min)[0] if has_val \
            else []
        drop = DEFAULT_CAPTION_DROP[folder.info.caption_kind] if spec.caption_drop is None else spec.caption_drop
        sources.append(Source(folder.info.name, folder.info, spec.weight / total, drop, train, val, kept, dropped))
    return sources


def training_data_record(sources: Sequence[Source]) -> list[dict]:
    """What ``model_index.json`` records about the training data (SPEC §11), credits and per-source
    licence terms (share-alike included) carried over from each ``dataset.json``."""
    return [{"name": s.info.name, "source": s.info.source, "caption_kind": s.info.caption_kind,
             "licence": s.info.licence, "commercial_use": s.info.commercial_use, "weight": s.weight,
             "caption_drop": s.caption_drop, "train_items": len(s.train),
             "acknowledgement": s.info.acknowledgement, "sources": list(s.info.sources)} for s in sources]


# ---------------------------------------------------------------------------
# Cached text
# ---------------------------------------------------------------------------


class CaptionCache:
    """Backbone hidden states (S, L_i, d_enc) of distinct captions, stored as one float16 tensor."""

    def __init__(self, captions: list[str], states: torch.Tensor, offsets: torch.Tensor) -> None:
        if len(offsets) != len(captions) + 1 or int(offsets[-1]) != states.shape[0]:
            raise ValueError("caption cache: offsets do not match the captions and states")
        self.captions = captions
        self.index = {c: i for i, c in enumerate(captions)}
        self.states = states  # (sum L_i, S, d_enc)
        self.offsets = offsets

    def get(self, caption: str) -> torch.Tensor:
        i = self.index[caption]
        return self.states[int(self.offsets[i]): int(self.offsets[i + 1])].transpose(0, 1)

    @property
    def encoder_dim(self) -> int:
        return self.states.shape[-1]

    @classmethod
    def build(cls, captions: Sequence[str], encoder, batch_size: int = 64) -> CaptionCache:
        """Run the frozen backbone once over every distinct caption (in sorted order)."""
        unique = sorted(set(captions))
        rows = encoder.encode_for_cache(unique, batch_size=batch_size)  # (S, L_i, d) float16 each
        lengths = torch.tensor([r.shape[1] for r in rows], dtype=torch.int64)
        offsets = torch.cat([torch.zeros(1, dtype=torch.int64), lengths.cumsum(0)])
        states = torch.cat([r.transpose(0, 1) for r in rows]) if rows else torch.zeros(0, 1, 1, dtype=torch.float16)
        return cls(unique, states.contiguous(), offsets)

    def save(self, path: Path, key: str) -> None:
        meta = {"format": TEXT_CACHE_FORMAT, "key": key, "captions": json.dumps(self.captions)}
        with atomic_path(path) as tmp:
            save_tensors(tmp, {"states": self.states, "offsets": self.offsets}, metadata=meta)

    @classmethod
    def load(cls, path: Path, key: str) -> CaptionCache | None:
        """The cache at ``path`` if it was made with ``key`` (backbone, layers, captions), else None."""
        if not path.is_file():
            return None
        tensors = load_tensors(path)
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        if meta.get("format") != TEXT_CACHE_FORMAT:
            raise CheckpointError(f"{path}: not a text cache")
        if meta.get("key") != key:
            return None
        return cls(json.loads(meta["captions"]), tensors["states"], tensors["offsets"])


def caption_cache_key(encoder_config: dict, captions: Sequence[str]) -> str:
    """Changes whenever the backbone reference, the layers, the token limit or the caption set change."""
    h = hashlib.sha256(json.dumps(encoder_config, sort_keys=True).encode())
    for c in sorted(set(captions)):
        h.update(c.encode())
        h.update(b"\0")
    return h.hexdigest()


def all_captions(sources: Sequence[Source]) -> list[str]:
    return sorted({c for s in sources for items in (s.train, s.val) for item in items for c in item.captions})


# ---------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------


@dataclasses.dataclass
class TokenBatch:
    tokens: torch.Tensor  # (B, N) long, PAD past each length
    lengths: torch.Tensor  # (B,) tokens
    text_states: torch.Tensor  # (B, S, L, d_enc) float32, zeros past each caption
    text_mask: torch.Tensor  # (B, L) bool
    drop: torch.Tensor  # (B,) bool: caption replaced by the null condition
    source: torch.Tensor  # (B,) long: index of the source

    def shard(self, rank: int, world: int) -> TokenBatch:
        b = len(self.lengths)
        if b % world:
            raise ValueError(f"global batch {b} does not divide among {world} processes")
        per = b // world
        part = slice(rank * per, (rank + 1) * per)
        n = int(self.lengths[part].max())
        keep = self.text_mask[part].any(dim=0).nonzero().max().item() + 1
        return TokenBatch(self.tokens[part, :n], self.lengths[part], self.text_states[part, :, :keep],
                          self.text_mask[part, :keep], self.drop[part], self.source[part])

    def to(self, device: torch.device | str) -> TokenBatch:
        return TokenBatch(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))

    def pin_memory(self) -> TokenBatch:  # called by a DataLoader with pin_memory=True
        return TokenBatch(*(getattr(self, f.name).pin_memory() for f in dataclasses.fields(self)))


def collate(tokens: Sequence[torch.Tensor], texts: Sequence[torch.Tensor], drop: Sequence[bool],
            source: Sequence[int], pad_id: int) -> TokenBatch:
    """Pad token sequences with PAD and cached text states with zeros (dropped rows: one zero token)."""
    lengths = torch.tensor([len(t) for t in tokens], dtype=torch.long)
    x = torch.full((len(tokens), int(lengths.max())), pad_id, dtype=torch.long)
    for i, t in enumerate(tokens):
        x[i, : len(t)] = t
    s, _, d = texts[0].shape
    width = max(t.shape[1] for t in texts)
    states = torch.zeros(len(texts), s, width, d, dtype=torch.float32)
    mask = torch.zeros(len(texts), width, dtype=torch.bool)
    for i, t in enumerate(texts):
        states[i, :, : t.shape[1]] = t.to(torch.float32)
        mask[i, : t.shape[1]] = True
    return TokenBatch(x, lengths, states, mask, torch.tensor(list(drop), dtype=torch.bool),
                      torch.tensor(list(source), dtype=torch.long))


class MixedTokenData:
    """Global batches of a step from several sources (see the module docstring)."""

    def __init__(self, sources: Sequence[Source], captions: CaptionCache, batch_size: int, *, pad_id: int,
                 max_tokens: int, seed: int = 0, augment: bool = False) -> None:
        if batch_size < 1:
            raise ValueError(f"batch size must be >= 1, got {batch_size}")
        if max_tokens < 10:
            raise ValueError(f"max_tokens must be >= 10, got {max_tokens}")
        self.sources = list(sources)
        self.captions = captions
        self.batch_size, self.pad_id, self.max_tokens = batch_size, pad_id, max_tokens
        self.seed, self.augment = seed, augment
        self._cumulative = np.cumsum([s.weight for s in self.sources])
        self._cumulative[-1] = 1.0
        s0, _, d0 = captions.get(self.sources[0].train[0].captions[0]).shape
        self._blank = torch.zeros(s0, 1, d0, dtype=captions.states.dtype)

    def batch(self, step: int, rank: int = 0, world: int = 1) -> TokenBatch:
        """Rank ``rank``'s slice of the global batch of ``step`` (identical after any resume), built
        alone: equal to ``batch(step).shard(rank, world)`` without making the other ranks' rows."""
        if self.batch_size % world:
            raise ValueError(f"global batch {self.batch_size} does not divide among {world} processes")
        per = self.batch_size // world
        u = np.random.default_rng([self.seed, 7, step]).random((self.batch_size, 8))[rank * per: (rank + 1) * per]
        tokens, texts, drops, sources = [], [], [], []
        for row in u:
            k = int(np.searchsorted(self._cumulative, row[0], side="right"))
            k = min(k, len(self.sources) - 1)
            source = self.sources[k]
            item = source.train[int(row[1] * len(source.train))]
            caption = item.captions[int(row[2] * len(item.captions))]
            drop = bool(row[3] < source.caption_drop)
            x = item.tokens
            if self.augment and row[4] < AUGMENT_PROBABILITY and len(x) > 1:
                x = x[1:] if row[5] < 0.5 else x[:-1]  # DEV: drop one token at the head or the tail
            if len(x) > self.max_tokens:
                n = self.max_tokens - 9 + int(row[6] * 10)
                start = int(row[7] * (len(x) - n + 1))
                x = x[start: start + n]
            tokens.append(x)
            texts.append(self._blank if drop else self.captions.get(caption))
            drops.append(drop)
            sources.append(k)
        return collate(tokens, texts, drops, sources, self.pad_id)

    def validation_batches(self, batch_size: int, max_items: int = 256) -> list[TokenBatch]:
        """Fixed val batches: each source's val items in order (first caption, no drop, no augmentation)."""
        rows = [(k, item) for k, s in enumerate(self.sources) for item in s.val][:max_items]
        out = []
        for i in range(0, len(rows), batch_size):
            chunk = rows[i: i + batch_size]
            out.append(collate([item.tokens[: self.max_tokens] for _, item in chunk],
                               [self.captions.get(item.captions[0]) for _, item in chunk],
                               [False] * len(chunk), [k for k, _ in chunk], self.pad_id))
        return out
