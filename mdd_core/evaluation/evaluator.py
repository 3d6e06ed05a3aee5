"""Guo et al.'s text-motion matching networks, the evaluator of every HumanML3D/KIT-ML paper (R§6.2).

Architecture and sizes as ``text-to-motion/networks/modules.py`` and T2M-GPT's
``models/evaluator_wrapper.py``: a movement conv encoder (the normalised motion without its
4 foot-contact dims, T -> T/4), a motion BiGRU encoder and a text BiGRU encoder (word vectors
plus a 15-way POS one-hot) into a 512-d co-embedding space. The submodule attribute names
follow the reference so that its ``finest.tar`` state dicts load key for key.

:class:`MotionTextEvaluator` bundles the three encoders with the evaluator's own
normalisation statistics. Its ``embed_*`` methods accept batches in any order and return
the embeddings in the caller's order (the reference's GRU packing needs sorted batches and
T2M's wrapper returns motions re-sorted: pitfall 15).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from mdd_core.config import ConfigBase
from mdd_core.errors import CheckpointError
from mdd_core.io import load_tensors, save_tensors
from mdd_core.pretrained import WEIGHTS_NAME, PretrainedMixin

NUM_CONTACT_DIMS = 4  # the foot contacts are not fed to the movement encoder


@dataclasses.dataclass
class EvaluatorConfig(ConfigBase):
    """Sizes of Guo et al.'s evaluator; ``t2m()`` and ``kit()`` are the released ones."""

    skeleton: str = "t2m"
    dim_pose: int = 263
    dim_word: int = 300
    dim_pos_ohot: int = 15
    dim_text_hidden: int = 512
    dim_motion_hidden: int = 1024
    dim_coemb_hidden: int = 512
    dim_movement_enc_hidden: int = 512
    dim_movement_latent: int = 512
    dim_movement_dec_hidden: int = 512  # only for movement-encoder pre-training
    unit_length: int = 4  # frames per movement step (two stride-2 convs)
    max_text_len: int = 20
    max_motion_length: int = 196

    @classmethod
    def t2m(cls) -> EvaluatorConfig:
        return cls()

    @classmethod
    def kit(cls) -> EvaluatorConfig:
        return cls(skeleton="kit", dim_pose=251)

    def __post_init__(self) -> None:
        if self.dim_pose <= NUM_CONTACT_DIMS:
            raise ValueError(f"dim_pose: must exceed the {NUM_CONTACT_DIMS} contact dims, got {self.dim_pose}")


def _init_weights(module: nn.Module) -> None:
    # Guo's init: Xavier-normal weights and zero biases for every conv and linear layer.
    for m in module.modules():
        if isinstance(m, nn.Conv1d | nn.ConvTranspose1d | nn.Linear):
            nn.init.xavier_normal_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class MovementConvEncoder(nn.Module):
    """(B, T, D) -> (B, T/4, output_size): two stride-2 convs with dropout and LeakyReLU, then a linear."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, kernel_size=4, stride=2, padding=1),
            nn.Dropout(0.2),
            nn.LeakyReLU(0.2),
            nn.Conv1d(hidden_size, output_size, kernel_size=4, stride=2, padding=1),
            nn.Dropout(0.2),
            nn.LeakyReLU(0.2),
        )
        self.out_net = nn.Linear(output_size, output_size)
        _init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out_net(self.main(x.transpose(1, 2)).transpose(1, 2))


class MovementConvDecoder(nn.Module):
    """Pre-training decoder: (B, T/4, latent) -> (B, T, output_size) with two stride-2 transposed convs."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.main = nn.Sequential(
            nn.ConvTranspose1d(input_size, hidden_size, kernel_size=4, stride=2, padding=1),
            nn.LeakyReLU(0.2),
            nn.ConvTranspose1d(hidden_size, output_size, kernel_size=4, stride=2, padding=1),
            nn.LeakyReLU(0.2),
        )
        self.out_net = nn.Linear(output_size, output_size)
        _init_weights(self)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.out_net(self.main(z.transpose(1, 2)).transpose(1, 2))


def _co_head(hidden_size: int, output_size: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(hidden_size * 2, hidden_size),
        nn.LayerNorm(hidden_size),
        nn.LeakyReLU(0.2),
        nn.Linear(hidden_size, output_size),
    )


def _last_hidden(gru: nn.GRU, x: torch.Tensor, lengths: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
    # enforce_sorted=False: torch sorts internally and returns h_n in the input order, so
    # callers need not sort by length (the reference's text encoder demanded it).
    packed = pack_padded_sequence(x, lengths.detach().cpu().long(), batch_first=True, enforce_sorted=False)
    _, h_n = gru(packed, h0.repeat(1, x.shape[0], 1).contiguous())
    return torch.cat([h_n[0], h_n[1]], dim=-1)


class TextEncoderBiGRUCo(nn.Module):
    """Word vectors + Linear(POS one-hot) -> Linear -> BiGRU (learnable h0) -> last states -> head."""

    def __init__(self, word_size: int, pos_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.pos_emb = nn.Linear(pos_size, word_size)
        self.input_emb = nn.Linear(word_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _co_head(hidden_size, output_size)
        _init_weights(self)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, word_embs: torch.Tensor, pos_onehot: torch.Tensor, cap_lens: torch.Tensor) -> torch.Tensor:
        x = self.input_emb(word_embs + self.pos_emb(pos_onehot))
        return self.output_net(_last_hidden(self.gru, x, cap_lens, self.hidden))


class MotionEncoderBiGRUCo(nn.Module):
    """Movement codes (B, T/4, 512) -> Linear -> BiGRU (learnable h0) over ``m_lens // 4`` steps -> head."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int) -> None:
        super().__init__()
        self.input_emb = nn.Linear(input_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = _co_head(hidden_size, output_size)
        _init_weights(self)
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def forward(self, movements: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return self.output_net(_last_hidden(self.gru, self.input_emb(movements), lengths, self.hidden))


def _as_tensor(x, dtype: torch.dtype, device: torch.device, name: str) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not torch.is_tensor(x):
        x = torch.as_tensor(x)
    if dtype.is_floating_point and not x.is_floating_point():
        raise ValueError(f"{name}: expected floating-point values, got {x.dtype}")
    return x.to(device=device, dtype=dtype)


_COMPONENTS = ("movement_encoder", "text_encoder", "motion_encoder")


class MotionTextEvaluator(PretrainedMixin, nn.Module):
    """The three encoders plus the evaluator's own normalisation (``mean``/``std`` buffers, (dim_pose,))."""

    config_class = EvaluatorConfig
    component_name = "evaluator"


    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.movement_encoder = MovementConvEncoder(c.dim_pose - NUM_CONTACT_DIMS, c.dim_movement_enc_hidden,
                                                    c.dim_movement_latent)
        self.text_encoder = TextEncoderBiGRUCo(c.dim_word, c.dim_pos_ohot, c.dim_text_hidden, c.dim_coemb_hidden)
        self.motion_encoder = MotionEncoderBiGRUCo(c.dim_movement_latent, c.dim_motion_hidden, c.dim_coemb_hidden)
        self.register_buffer("mean", torch.zeros(c.dim_pose))
        self.register_buffer("std", torch.ones(c.dim_pose))

    @property
    def device(self) -> torch.device:
        return self.mean.device

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def set_normalisation(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Set the evaluator's statistics (no epsilon is added to ``std``, as in the reference)."""
        d = self.config.dim_pose
        mean = _as_tensor(mean, torch.float32, self.device, "mean").reshape(-1)
        std = _as_tensor(std, torch.float32, self.device, "std").reshape(-1)
        if mean.shape != (d,) or std.shape != (d,):
            raise ValueError(f"mean/std: expected ({d},) each, got {tuple(mean.shape)} and {tuple(std.shape)}")
        if not bool((std > 0).all()):
            raise ValueError("std: every entry must be positive")
        self.mean.copy_(mean)
        self.std.copy_(std)

    def normalise(self, features: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Raw features (..., dim_pose) -> the evaluator's z-normalised input."""
        x = _as_tensor(features, torch.float32, self.device, "features")
        return (x - self.mean) / self.std

    # -- differentiable encoders (training) ------------------------------------------------------

    def encode_text(self, word_embs: torch.Tensor, pos_onehot: torch.Tensor, cap_lens: torch.Tensor) -> torch.Tensor:
        return self.text_encoder(word_embs, pos_onehot, cap_lens)

    def encode_motion(self, motions: torch.Tensor, m_lens: torch.Tensor) -> torch.Tensor:
        movements = self.movement_encoder(motions[..., : self.config.dim_pose - NUM_CONTACT_DIMS])
        return self.motion_encoder(movements, m_lens // self.config.unit_length)

    # -- inference ---------------------------------------------------------------------------------

    @torch.no_grad()
    def embed_text(self, word_embs, pos_onehot, cap_lens) -> torch.Tensor:
        """(B, L, dim_word), (B, L, 15), (B,) -> (B, 512), in the caller's order; any length order."""
        c = self.config
        w = _as_tensor(word_embs, torch.float32, self.device, "word_embs")
        p = _as_tensor(pos_onehot, torch.float32, self.device, "pos_onehot")
        lens = torch.as_tensor(np.asarray(cap_lens) if not torch.is_tensor(cap_lens) else cap_lens).long().cpu()
        if w.ndim != 3 or w.shape[-1] != c.dim_word:
            raise ValueError(f"word_embs: expected (B, L, {c.dim_word}), got {tuple(w.shape)}")
        if p.shape != (*w.shape[:2], c.dim_pos_ohot):
            raise ValueError(f"pos_onehot: expected {(*w.shape[:2], c.dim_pos_ohot)}, got {tuple(p.shape)}")
        if lens.shape != (w.shape[0],) or bool((lens < 1).any()) or bool((lens > w.shape[1]).any()):
            raise ValueError(f"cap_lens: expected {w.shape[0]} lengths in 1..{w.shape[1]}")
        return self.text_encoder(w, p, lens)

    @torch.no_grad()
    def embed_motion(self, motions_normalised, m_lens) -> torch.Tensor:
        """(B, T, dim_pose) normalised motions, (B,) frame counts -> (B, 512), in the caller's order.

        Pad with zeros past each length, as the reference does (to 196 frames): the last
        movement step's receptive field reaches 3 frames past ``m_lens``, so the padding value
        matters.
        """
        c = self.config
        m = _as_tensor(motions_normalised, torch.float32, self.device, "motions_normalised")
        lens = torch.as_tensor(np.asarray(m_lens) if not torch.is_tensor(m_lens) else m_lens).long().cpu()
        if m.ndim != 3 or m.shape[-1] != c.dim_pose:
            raise ValueError(f"motions_normalised: expected (B, T, {c.dim_pose}), got {tuple(m.shape)}")
        if lens.shape != (m.shape[0],) or bool((lens < c.unit_length).any()) or bool((lens > m.shape[1]).any()):
            raise ValueError(f"m_lens: expected {m.shape[0]} lengths in {c.unit_length}..{m.shape[1]} frames")
        return self.encode_motion(m, lens)

    # -- the official checkpoints ------------------------------------------------------------------

    @classmethod
    def from_official(
        cls, checkpoint: str | os.PathLike, meta_dir: str | os.PathLike | None = None, device: str = "cpu"
    ) -> MotionTextEvaluator:
        """Load Guo et al.'s ``text_mot_match/model/finest.tar`` and the evaluator's ``meta/{mean,std}.npy``.

        ``checkpoint`` is the ``.tar`` file or a folder holding ``finest.tar``, ``model/finest.tar``
        or ``text_mot_match/model/finest.tar``. The skeleton (t2m or kit) follows from the
        weights' shapes. ``meta_dir`` holds ``mean.npy`` and ``std.npy`` (e.g.
        ``checkpoints/t2m/Comp_v6_KLD01/meta``); if omitted, a ``meta`` folder beside ``model/``
        is used when present.
        """
        path = _find_official_file(Path(checkpoint))
        try:
            ckpt = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as exc:  # torch raises many exception types for a bad or foreign file
            raise CheckpointError(f"{path}: not a torch checkpoint loadable with weights_only=True ({exc})") from None
        if not isinstance(ckpt, dict) or any(k not in ckpt for k in _COMPONENTS):
            keys = sorted(ckpt) if isinstance(ckpt, dict) else type(ckpt).__name__
            raise CheckpointError(f"{path}: expected keys {list(_COMPONENTS)}, found {keys}")
        conv = ckpt["movement_encoder"].get("main.0.weight")
        if conv is None or conv.ndim != 3:
            raise CheckpointError(f"{path}: movement_encoder has no conv weight 'main.0.weight'")
        input_dim = int(conv.shape[1]) + NUM_CONTACT_DIMS
        config = {263: EvaluatorConfig.t2m(), 251: EvaluatorConfig.kit()}.get(input_dim)
        if config is None:
            config = EvaluatorConfig(skeleton="custom", dim_pose=input_dim)
        model = cls(config)
        for name in _COMPONENTS:
            _load_strict(getattr(model, name), ckpt[name], f"{path} [{name}]")
        if meta_dir is None:
            guess = path.parent.parent / "meta"
            if not (guess / "mean.npy").is_file():
                raise CheckpointError(f"{path}: no meta folder beside it; pass meta_dir (mean.npy and std.npy)")
            meta_dir = guess
        mean, std = _read_meta(Path(meta_dir), config.dim_pose)
        model.set_normalisation(mean, std)
        return model.to(device).eval()

    # -- the project's format ----------------------------------------------------------------------

    def weights_to_save(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if k not in ("mean", "std")}

    def write_extra(self, folder: Path) -> None:
        save_tensors(folder / "normalisation.safetensors", {"mean": self.mean, "std": self.std})

    def load_pretrained_weights(self, folder: Path) -> None:
        weights = load_tensors(folder / WEIGHTS_NAME)
        stats_path = folder / "normalisation.safetensors"
        stats = load_tensors(stats_path)
        if set(stats) != {"mean", "std"}:
            raise CheckpointError(f"{stats_path}: expected tensors 'mean' and 'std', found {sorted(stats)}")
        _load_strict(self, {**weights, **stats}, str(folder / WEIGHTS_NAME))


def _find_official_file(path: Path) -> Path:
    if path.is_file():
        return path
    for rel in ("finest.tar", "model/finest.tar", "text_mot_match/model/finest.tar"):
        if (path / rel).is_file():
            return path / rel
    raise CheckpointError(f"{path}: no finest.tar here (looked for finest.tar, model/, text_mot_match/model/)")


def _read_meta(meta_dir: Path, dim_pose: int) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for name in ("mean.npy", "std.npy"):
        p = meta_dir / name
        if not p.is_file():
            raise CheckpointError(f"{p}: file not found (the evaluator's normalisation statistics)")
        try:
            arr = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise CheckpointError(f"{p}: not a plain .npy array ({exc})") from None
        if arr.shape != (dim_pose,) or not np.issubdtype(arr.dtype, np.floating):
            raise CheckpointError(f"{p}: expected a float array of shape ({dim_pose},), got {arr.dtype} {arr.shape}")
        out.append(arr.astype(np.float32))
    if not (out[1] > 0).all():
        raise CheckpointError(f"{meta_dir / 'std.npy'}: every entry must be positive")
    return out[0], out[1]


def _load_strict(module: nn.Module, state: dict, source: str) -> None:
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"{source}: weights do not match {type(module).__name__} "
                              f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    wrong = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in own.items()
             if tuple(state[k].shape) != tuple(v.shape)]
    if wrong:
        raise CheckpointError(f"{source}: shape mismatch for {type(module).__name__}: {', '.join(wrong[:5])}")
    module.load_state_dict(state, strict=True)
