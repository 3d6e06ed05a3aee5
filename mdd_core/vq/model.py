"""T2M-GPT's motion VQ-VAE: 1-D conv encoder, EMA codebook, 1-D conv decoder (R§2.1).

Module names follow the reference (``encoder.model.N``, ``decoder.model.N``, ``conv1``/``conv2``)
so that converted reference weights map one to one. Features in and out are *normalised*
(z-scored); the dataset's Mean/Std travel with the weights as the buffers ``mean``/``std`` and
:meth:`VQVAE.normalize` / :meth:`VQVAE.denormalize` apply them.

Variable lengths: the convolutions would see padding, so :meth:`VQVAE.encode` and
:meth:`VQVAE.decode` run each distinct length as its own sub-batch. A clip therefore gives the
same tokens and features alone as in any batch, up to float rounding of batched kernels.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.pretrained import PretrainedMixin
from mdd_core.vq.quantizer import QuantizeEMAReset

PAD_TOKEN = -1  # token id at positions past a sequence's length in encode()'s output

_ACTIVATIONS = {"relu": nn.ReLU, "silu": nn.SiLU, "gelu": nn.GELU}


@dataclasses.dataclass
class VQVAEConfig(ConfigBase):
    input_dim: int = 263  # feature width: 263 for SMPL-22 (HumanML3D), 251 for KIT-21
    width: int = 256  # channels inside encoder and decoder
    code_dim: int = 128  # codebook vector size (T2M-GPT's output_emb_width)
    nb_code: int = 512  # codebook size K; token ids 0..K-1
    down_t: int = 2  # number of stride_t downsamplings: frames per token = stride_t ** down_t
    stride_t: int = 2
    depth: int = 3  # residual blocks per stage
    dilation_growth_rate: int = 3  # block dilations growth^d, reversed: 9, 3, 1
    activation: str = "relu"  # inside the residual blocks; the top-level ReLUs are fixed (R§2.1)
    mu: float = 0.99  # codebook EMA decay

    def __post_init__(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")
        for name in ("input_dim", "width", "code_dim", "nb_code", "down_t", "stride_t", "depth"):
            if getattr(self, name) < 1:
                raise ValueError(f"VQVAEConfig.{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def paper(cls, input_dim: int = 263) -> VQVAEConfig:
        """T2M-GPT's configuration: 19,436,807 learnable parameters at 263-D."""
        return cls(input_dim=input_dim, width=512, code_dim=512, nb_code=512)

    @classmethod
    def default(cls, input_dim: int = 263) -> VQVAEConfig:
        """Small configuration of the embedded model: 4,868,743 parameters at 263-D, decoder ~2x faster."""
        return cls(input_dim=input_dim, width=256, code_dim=128, nb_code=512)

    @property
    def frames_per_token(self) -> int:
        return self.stride_t**self.down_t


class ResConv1DBlock(nn.Module):
    """Pre-activation residual block: x + conv1x1(act(conv3_dilated(act(x)))) (norms are Identity)."""

    def __init__(self, width: int, dilation: int, activation: str) -> None:
        super().__init__()
        self.norm1 = nn.Identity()
        self.norm2 = nn.Identity()
        self.activation1 = _ACTIVATIONS[activation]()
        self.activation2 = _ACTIVATIONS[activation]()
        self.conv1 = nn.Conv1d(width, width, 3, 1, padding=dilation, dilation=dilation)
        self.conv2 = nn.Conv1d(width, width, 1, 1, 0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv1(self.activation1(self.norm1(x)))
        h = self.conv2(self.activation2(self.norm2(h)))
        return x + h


class Resnet1D(nn.Module):
    def __init__(self, width: int, depth: int, growth: int, activation: str) -> None:
        # Dilations growth^0..growth^(depth-1), reversed in encoder and decoder alike (R Appendix A.20).
        blocks = [ResConv1DBlock(width, growth**d, activation) for d in range(depth)][::-1]
        super().__init__()
        self.model = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class Encoder(nn.Module):
    def __init__(self, c: VQVAEConfig) -> None:
        super().__init__()
        k, p = 2 * c.stride_t, c.stride_t // 2
        blocks: list[nn.Module] = [nn.Conv1d(c.input_dim, c.width, 3, 1, 1), nn.ReLU()]
        for _ in range(c.down_t):
            blocks.append(
                nn.Sequential(
                    nn.Conv1d(c.width, c.width, k, c.stride_t, p),
                    Resnet1D(c.width, c.depth, c.dilation_growth_rate, c.activation),
                )
            )
        blocks.append(nn.Conv1d(c.width, c.code_dim, 3, 1, 1))
        self.model = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class Decoder(nn.Module):
    def __init__(self, c: VQVAEConfig) -> None:
        super().__init__()
        blocks: list[nn.Module] = [nn.Conv1d(c.code_dim, c.width, 3, 1, 1), nn.ReLU()]
        for _ in range(c.down_t):
            blocks.append(
                nn.Sequential(
                    Resnet1D(c.width, c.depth, c.dilation_growth_rate, c.activation),
                    nn.Upsample(scale_factor=c.stride_t, mode="nearest"),
                    nn.Conv1d(c.width, c.width, 3, 1, 1),
                )
            )
        blocks += [nn.Conv1d(c.width, c.width, 3, 1, 1), nn.ReLU(), nn.Conv1d(c.width, c.input_dim, 3, 1, 1)]
        self.model = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


def _length_groups(lengths: torch.Tensor) -> list[tuple[int, torch.Tensor]]:
    return [(int(n), (lengths == n).nonzero().flatten()) for n in torch.unique(lengths).tolist()]


class VQVAE(PretrainedMixin, nn.Module):


    config_class = VQVAEConfig
    component_name = "VQ-VAE"
    def __init__(self, config: VQVAEConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = Encoder(config)
        self.quantizer = QuantizeEMAReset(config.nb_code, config.code_dim, config.mu)
        self.decoder = Decoder(config)
        self.register_buffer("mean", torch.zeros(config.input_dim))
        self.register_buffer("std", torch.ones(config.input_dim))

    # -- shapes --------------------------------------------------------------------------------

    def num_parameters(self) -> int:
        """Learnable parameters (the codebook is a buffer and does not count)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def encoded_length(self, frames: int) -> int:
        """Tokens the encoder gives for ``frames`` frames (the convs' floor formula; T/4 when 4 | T)."""
        k, p, s = 2 * self.config.stride_t, self.config.stride_t // 2, self.config.stride_t
        for _ in range(self.config.down_t):
            frames = (frames + 2 * p - k) // s + 1
        return frames

    def _check_lengths(self, lengths: torch.Tensor | None, batch: int, frames: int, arg: str) -> torch.Tensor:
        fpt = self.config.frames_per_token
        if lengths is None:
            lengths = torch.full((batch,), frames, dtype=torch.long)
        lengths = torch.as_tensor(lengths, dtype=torch.long).cpu()
        if lengths.shape != (batch,):
            raise ValueError(f"{arg}: expected shape ({batch},), got {tuple(lengths.shape)}")
        bad = lengths[(lengths <= 0) | (lengths % fpt != 0) | (lengths > frames)]
        if bad.numel():
            raise ValueError(f"{arg}: lengths must be positive multiples of {fpt} and <= {frames}, got {bad.tolist()}")
        return lengths

    # -- normalisation -------------------------------------------------------------------------

    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        mean, std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != self.mean.shape or std.shape != self.std.shape:
            raise ValueError(f"mean/std must have shape {tuple(self.mean.shape)}, got {tuple(mean.shape)}")
        if not bool((std > 0).all()):
            raise ValueError("std must be positive everywhere")
        self.mean.copy_(mean)
        self.std.copy_(std)

    def normalize(self, features: torch.Tensor) -> torch.Tensor:
        return (features - self.mean) / self.std

    def denormalize(self, features: torch.Tensor) -> torch.Tensor:
        return features * self.std + self.mean

    # -- training ------------------------------------------------------------------------------

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruct normalised features (B, T, D) -> (x_rec, commitment loss, perplexity)."""
        if x.ndim != 3 or x.shape[-1] != self.config.input_dim:
            raise ValueError(f"expected features (B, T, {self.config.input_dim}), got {tuple(x.shape)}")
        z = self.encoder(x.permute(0, 2, 1))
        z_q, commit, perplexity = self.quantizer(z)
        return self.decoder(z_q).permute(0, 2, 1), commit, perplexity

    # -- tokenisation --------------------------------------------------------------------------

    @torch.no_grad()
    def encode(self, features: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised features (B, T, D) -> tokens (B, T/4) long, ``PAD_TOKEN`` past each length/4.

        ``lengths`` are frame counts (multiples of 4, default all T); padding frames are never seen.
        """
        if features.ndim != 3 or features.shape[-1] != self.config.input_dim:
            raise ValueError(f"features: expected (B, T, {self.config.input_dim}), got {tuple(features.shape)}")
        b, t, _ = features.shape
        if t % self.config.frames_per_token:
            raise ValueError(f"features: T={t} is not a multiple of {self.config.frames_per_token}")
        lengths = self._check_lengths(lengths, b, t, "lengths")
        fpt = self.config.frames_per_token
        tokens = torch.full((b, t // fpt), PAD_TOKEN, dtype=torch.long, device=features.device)
        for n, rows in _length_groups(lengths):
            rows = rows.to(features.device)
            z = self.encoder(features[rows, :n].permute(0, 2, 1))  # (b', code_dim, n/4)
            flat = z.permute(0, 2, 1).reshape(-1, self.config.code_dim)
            tokens[rows, : n // fpt] = self.quantizer.quantize(flat).view(len(rows), n // fpt)
        return tokens

    @torch.no_grad()
    def decode(self, tokens: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """Tokens (B, N) -> normalised features (B, 4N, D), zeros past each length.

        ``lengths`` are frame counts (multiples of 4); default: 4 x the number of non-pad tokens
        (pads only at the end). Ids outside 0..K-1 within a length are an error.
        """
        if tokens.ndim != 2:
            raise ValueError(f"tokens: expected (B, N), got {tuple(tokens.shape)}")
        b, n_max = tokens.shape
        fpt = self.config.frames_per_token
        if lengths is None:
            lengths = (tokens != PAD_TOKEN).sum(1).cpu() * fpt
        lengths = self._check_lengths(lengths, b, n_max * fpt, "lengths")
        out = torch.zeros(b, n_max * fpt, self.config.input_dim, device=tokens.device)
        for n, rows in _length_groups(lengths):
            rows = rows.to(tokens.device)
            ids = tokens[rows, : n // fpt]
            if bool(((ids < 0) | (ids >= self.config.nb_code)).any()):
                raise ValueError(f"tokens: ids must lie in 0..{self.config.nb_code - 1} within each length")
            z = self.quantizer.dequantize(ids).permute(0, 2, 1)
            out[rows, :n] = self.decoder(z).permute(0, 2, 1)
        return out

    # -- disk ----------------------------------------------------------------------------------

