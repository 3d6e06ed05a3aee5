"""``mdd tokenize``: encode a dataset with a trained VQ-VAE into the token cache the denoiser trains from.

As T2M-GPT, whole clips are encoded (cropped to a multiple of 4 frames); a caption's sub-span is cut
from its clip's tokens later (frames / 4). The cache is a folder::

    tokens_<split>.safetensors   tokens (sum N,) int32 concatenated, offsets (n+1,) int64, frames (n,) int64
                                 metadata: ids (JSON list), split, vq_config_sha256, vq_weights_sha256
    cache.json                   the VQ config, its hash, the dataset name and per-split counts

``load_token_split`` checks a cache against the VQ-VAE it is used with.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from pathlib import Path

import torch

from mdd_core.data.humanml3d import SPLITS, HumanML3DFolder
from mdd_core.device import default_device
from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_folder, load_tensors, read_json, save_tensors
from mdd_core.vq.model import VQVAE, VQVAEConfig

CACHE_FORMAT = "mdd-token-cache"


def config_hash(config: VQVAEConfig) -> str:
    """SHA-256 of the config's canonical JSON: two caches share it iff their VQ configs are equal."""
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()


def weights_hash(model: VQVAE) -> str:
    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


@dataclasses.dataclass
class TokenSplit:
    ids: list[str]
    frames: torch.Tensor  # (n,) frames encoded per clip (multiple of 4)
    tokens: list[torch.Tensor]  # n tensors of frames/4 ids each


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vq", required=True, help="VQ-VAE folder (config.json + model.safetensors)")
    p.add_argument("--data", required=True, help="dataset folder in HumanML3D layout")
    p.add_argument("--out", required=True, help="token cache folder to write")
    p.add_argument("--splits", nargs="+", default=list(SPLITS), help="splits to encode (default: all three)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda when available)")


@torch.no_grad()
def tokenize_split(model: VQVAE, folder: HumanML3DFolder, split: str, batch_size: int = 64) -> TokenSplit:
    fpt = model.config.frames_per_token
    device = model.mean.device
    ids, clips = [], []
    for clip_id in folder.ids(split):
        if not folder.motion_path(clip_id).is_file():
            continue  # the reference loaders skip ids without a motion file
        motion = folder.load_motion(clip_id)
        n = len(motion) - len(motion) % fpt
        if n >= fpt:
            ids.append(clip_id)
            clips.append(model.normalize(torch.from_numpy(motion[:n]).to(device)))
    order = sorted(range(len(clips)), key=lambda i: len(clips[i]))  # similar lengths share a batch
    tokens: list[torch.Tensor | None] = [None] * len(clips)
    for k in range(0, len(order), batch_size):
        rows = order[k : k + batch_size]
        lengths = torch.tensor([len(clips[i]) for i in rows])
        x = torch.nn.utils.rnn.pad_sequence([clips[i] for i in rows], batch_first=True)
        out = model.encode(x, lengths).cpu()
        for j, i in enumerate(rows):
            tokens[i] = out[j, : int(lengths[j]) // fpt].clone()
    frames = torch.tensor([len(c) for c in clips], dtype=torch.int64)
    return TokenSplit(ids=ids, frames=frames, tokens=[t for t in tokens if t is not None])


def write_cache(out: str | Path, model: VQVAE, splits: dict[str, TokenSplit], dataset: str) -> Path:
    chash, whash = config_hash(model.config), weights_hash(model)
    with atomic_folder(out) as tmp:
        for split, ts in splits.items():
            lens = torch.tensor([len(t) for t in ts.tokens], dtype=torch.int64)
            offsets = torch.cat([torch.zeros(1, dtype=torch.int64), lens.cumsum(0)])
            flat = torch.cat(ts.tokens).to(torch.int32) if ts.tokens else torch.zeros(0, dtype=torch.int32)
            meta = {
                "format": CACHE_FORMAT,
                "split": split,
                "ids": json.dumps(ts.ids),
                "vq_config_sha256": chash,
                "vq_weights_sha256": whash,
            }
            tensors = {"tokens": flat, "offsets": offsets, "frames": ts.frames}
            save_tensors(tmp / f"tokens_{split}.safetensors", tensors, meta)
        info = {
            "format": CACHE_FORMAT,
            "dataset": dataset,
            "vq_config": model.config.to_dict(),
            "vq_config_sha256": chash,
            "vq_weights_sha256": whash,
            "frames_per_token": model.config.frames_per_token,
            "splits": {s: {"clips": len(t.ids), "tokens": sum(len(x) for x in t.tokens)} for s, t in splits.items()},
        }
        (tmp / "cache.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    return Path(out)


def load_token_split(cache: str | Path, split: str, config: VQVAEConfig | None = None) -> TokenSplit:
    """Read one split of a cache; with ``config``, refuse a cache made by a different VQ config."""
    cache = Path(cache)
    info = read_json(cache / "cache.json")
    if info.get("format") != CACHE_FORMAT:
        raise CheckpointError(f"{cache / 'cache.json'}: not a token cache (format {info.get('format')!r})")
    if config is not None and info.get("vq_config_sha256") != config_hash(config):
        raise CheckpointError(f"{cache}: tokens were made by another VQ-VAE config than the one given")
    path = cache / f"tokens_{split}.safetensors"
    tensors = load_tensors(path)
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != CACHE_FORMAT or "ids" not in meta:
        raise CheckpointError(f"{path}: not a token-cache split")
    ids = json.loads(meta["ids"])
    offsets, flat = tensors["offsets"], tensors["tokens"].to(torch.long)
    if len(offsets) != len(ids) + 1 or int(offsets[-1]) != len(flat):
        raise CheckpointError(f"{path}: offsets do not match the {len(ids)} ids and {len(flat)} tokens")
    tokens = [flat[int(offsets[i]) : int(offsets[i + 1])] for i in range(len(ids))]
    return TokenSplit(ids=ids, frames=tensors["frames"], tokens=tokens)


def run(args: argparse.Namespace) -> int:
    model = VQVAE.from_pretrained(args.vq, device=default_device(args.device))
    folder = HumanML3DFolder(args.data)
    if folder.skeleton.feature_dim != model.config.input_dim:
        raise ValueError(
            f"--data {args.data}: {folder.skeleton.feature_dim}-D features, the VQ-VAE expects {model.config.input_dim}"
        )
    splits = {s: tokenize_split(model, folder, s, args.batch_size) for s in args.splits}
    write_cache(args.out, model, splits, folder.info.name)
    counts = ", ".join(f"{s} {len(ts.ids)} clips" for s, ts in splits.items())
    print(f"tokenize: {counts} -> {args.out}")
    return 0
