"""T2M-GPT's published VQ-VAE (``net_last.pth``) -> this project's VQ-VAE (R§2.1-§2.3).

T2M-GPT saves ``{'net': state_dict}`` of its ``HumanVQVAE``, whose 67 tensors are ``vqvae.encoder.*``,
``vqvae.decoder.*`` and ``vqvae.quantizer.codebook``. :class:`~mdd_core.vq.model.VQVAE` keeps the
reference's module names, so after stripping ``vqvae.`` they map one to one. What the file lacks
is set here: the dataset's mean/std (T2M-GPT keeps them apart, in ``meta/mean.npy`` and
``meta/std.npy``) and the quantizer's EMA statistics, which T2M-GPT does not save (it restarts
them from the codebook too: ``code_sum = codebook``, ``code_count = 1``).

The file is read with ``torch.load(weights_only=True)``: tensors and plain containers only.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from mdd_core.errors import CheckpointError
from mdd_core.vq.model import VQVAE, VQVAEConfig

PREFIX = "vqvae."
_BLOCK = re.compile(r"^encoder\.model\.2\.1\.model\.(\d+)\.conv1\.weight$")
_DOWN = re.compile(r"^encoder\.model\.(\d+)\.0\.weight$")


def read_t2m_gpt_state(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The VQ-VAE tensors of a T2M-GPT checkpoint, ``vqvae.`` stripped (a one-line error otherwise)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    try:
        ckpt = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises many exception types for a bad or foreign file
        raise CheckpointError(f"{path}: not a torch checkpoint loadable with weights_only=True ({exc})") from None
    state = ckpt.get("net", ckpt) if isinstance(ckpt, dict) else None
    if not isinstance(state, dict) or not state or not all(torch.is_tensor(v) for v in state.values()):
        found = sorted(ckpt)[:5] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: expected {{'net': state_dict}} of tensors (T2M-GPT), found {found}")
    strip = {k[len(PREFIX) :] if k.startswith(PREFIX) else k: v for k, v in state.items()}
    if "quantizer.codebook" not in strip or "encoder.model.0.weight" not in strip:
        raise CheckpointError(f"{path}: no vqvae.quantizer.codebook / vqvae.encoder.model.0.weight (not a T2M-GPT VQ)")
    return strip


def infer_config(state: dict[str, torch.Tensor], source: str = "checkpoint") -> VQVAEConfig:
    """The :class:`VQVAEConfig` whose tensors have these names and shapes (activation ReLU, mu 0.99)."""
    first = state["encoder.model.0.weight"]  # (width, input_dim, 3)
    codebook = state["quantizer.codebook"]  # (nb_code, code_dim)
    if first.ndim != 3 or codebook.ndim != 2:
        raise CheckpointError(f"{source}: unexpected shapes {tuple(first.shape)} / {tuple(codebook.shape)}")
    blocks = [int(m.group(1)) for k in state if (m := _BLOCK.match(k))]
    downs = [int(m.group(1)) for k in state if (m := _DOWN.match(k))]
    down_stride = state["encoder.model.2.0.weight"].shape[-1] // 2 if "encoder.model.2.0.weight" in state else 2
    depth = max(blocks) + 1 if blocks else 0
    try:
        return VQVAEConfig(
            input_dim=int(first.shape[1]),
            width=int(first.shape[0]),
            code_dim=int(codebook.shape[1]),
            nb_code=int(codebook.shape[0]),
            down_t=len(downs),
            stride_t=int(down_stride),
            depth=depth,
            # dilations are not in the shapes: T2M-GPT's growth rate 3 (9, 3, 1)
        )
    except ValueError as exc:
        raise CheckpointError(f"{source}: not a VQ-VAE layout this project reads ({exc})") from None


def read_meta(meta_dir: str | os.PathLike, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``mean.npy``/``std.npy`` (T2M-GPT's meta folder) or ``Mean.npy``/``Std.npy`` (a dataset folder)."""
    meta_dir = Path(meta_dir)
    if not meta_dir.is_dir():
        raise CheckpointError(f"{meta_dir}: meta folder not found")
    out = []
    for names in (("mean.npy", "Mean.npy"), ("std.npy", "Std.npy")):
        path = next((meta_dir / n for n in names if (meta_dir / n).is_file()), None)
        if path is None:
            raise CheckpointError(f"{meta_dir}: no {names[0]} or {names[1]}")
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise CheckpointError(f"{path}: not a plain .npy array ({exc})") from None
        if arr.shape != (dim,) or not np.issubdtype(arr.dtype, np.floating):
            raise CheckpointError(f"{path}: expected a float array of shape ({dim},), got {arr.dtype} {arr.shape}")
        out.append(arr.astype(np.float32))
    if not (out[1] > 0).all():
        raise CheckpointError(f"{meta_dir}: std must be positive everywhere")
    return out[0], out[1]


def from_t2m_gpt(checkpoint: str | os.PathLike, meta_dir: str | os.PathLike) -> VQVAE:
    """Build a :class:`VQVAE` from T2M-GPT's ``net_last.pth`` and its ``meta`` folder."""
    state = read_t2m_gpt_state(checkpoint)
    config = infer_config(state, str(checkpoint))
    model = VQVAE(config)
    own = model.state_dict()
    ours_only = {"mean", "std", "quantizer.code_sum", "quantizer.code_count", "quantizer.initialised"}
    expected = set(own) - ours_only
    missing, unexpected = sorted(expected - set(state)), sorted(set(state) - expected)
    if missing or unexpected:
        raise CheckpointError(
            f"{checkpoint}: tensors do not map onto VQVAE {config.to_dict()} (missing {missing[:4]}, "
            f"unexpected {unexpected[:4]})"
        )
    wrong = [f"{k} {tuple(state[k].shape)} != {tuple(own[k].shape)}" for k in expected
             if state[k].shape != own[k].shape]
    if wrong:
        raise CheckpointError(f"{checkpoint}: shape mismatch: {', '.join(sorted(wrong)[:4])}")
    mean, std = read_meta(meta_dir, config.input_dim)
    codebook = state["quantizer.codebook"].float()
    full = {k: state[k].float() for k in expected}
    full.update(
        {
            "mean": torch.from_numpy(mean),
            "std": torch.from_numpy(std),
            "quantizer.code_sum": codebook.clone(),
            "quantizer.code_count": torch.ones(config.nb_code),
            "quantizer.initialised": torch.ones((), dtype=torch.bool),
        }
    )
    model.load_state_dict(full, strict=True)
    return model.eval()
