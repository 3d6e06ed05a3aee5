"""``mdd train``'s inputs: the token sources of the VQ-VAE and the run's cache of the frozen text backbone."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mdd_core.diffusion.data import CaptionCache, Source, all_captions, caption_cache_key, load_sources, parse_source
from mdd_core.errors import CheckpointError
from mdd_core.text.hsa import HSAConfig, HSATextEncoder
from mdd_core.training import ddp
from mdd_core.vq.model import VQVAE
from mdd_core.vq.tokenize import weights_hash

TEXT_CACHE_NAME = "text_cache.safetensors"


def token_sources(specs: Sequence[str], vq: VQVAE, spans: str) -> tuple[list[Source], str]:
    """The ``--source`` datasets and token caches (made with ``vq``) and the one skeleton they share."""
    parsed = [parse_source(s) for s in specs]
    sources = load_sources(parsed, vq.config.frames_per_token, vq_config=vq.config,
                           vq_weights_sha256=weights_hash(vq), spans=spans)
    kinds = {(s.info.skeleton, float(s.info.fps)) for s in sources}
    if len(kinds) != 1:
        raise ValueError(f"--source: all datasets must share one skeleton and fps, got {sorted(kinds)}")
    return sources, kinds.pop()[0]


def text_cache(sources: list[Source], config: HSAConfig, out: str | Path, info: ddp.DistInfo, *,
               encoder: HSATextEncoder | None, text_batch: int) -> tuple[CaptionCache, HSATextEncoder | None]:
    """The backbone's states of every caption, from ``OUT/text_cache.safetensors`` or built (and saved) by the
    main process; returns the cache and the encoder (loaded only when the cache had to be built)."""
    captions = all_captions(sources)
    key = caption_cache_key(config.to_dict(), captions)
    cache_path = Path(out) / TEXT_CACHE_NAME
    ddp.check_shared_folder(out, info)  # rank 0 writes the cache there: several nodes need a shared --out
    cache = CaptionCache.load(cache_path, key) if info.is_main else None
    if info.is_main and cache is None:  # the main process builds it; the others read it after the barrier
        encoder = encoder or HSATextEncoder(config)
        cache = CaptionCache.build(captions, encoder, text_batch)
        cache.save(cache_path, key)
    ddp.barrier(info)
    if not info.is_main:
        cache = CaptionCache.load(cache_path, key)
        if cache is None:
            raise CheckpointError(f"{cache_path}: the text cache does not match this run's captions and text encoder")
    return cache, encoder
