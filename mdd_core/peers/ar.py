"""The AR peer: a causal transformer predicting the next VQ token from the text (T2M-GPT's GPT, R§2).

Written from the T2M-GPT paper's description. Vocabulary: the K codes, END = K (the last target: the
model predicts where the motion stops), BOS = K + 1 (the first input; T2M-GPT puts its CLIP sentence
embedding there, here the text comes in by cross-attention as in MDD), PAD = K + 2. Input
``[BOS, x_0 .. x_{n-1}]`` predicts ``[x_0 .. x_{n-1}, END]``; logits cover the K codes and END.

Training (T2M-GPT's corruption): a share tau of each sequence's *input* codes is replaced by random codes,
the targets unchanged, so the model learns to continue from its own imperfect samples; tau ~ U(0, 1) per
sequence by default (``corruption = None``), or a fixed share.

Generation, one token at a time with the whole prefix re-run each step (no KV cache: sequences are at most
49 tokens): multinomial at a temperature (1 by default), optionally from the top k. Two length regimes:

* given length (how MDD is evaluated, with the ground-truth lengths): exactly ``n`` tokens, END masked
  out of the logits until then;
* predicted (T2M-GPT's own): until END, which is masked out before ``min_tokens``.

Classifier-free guidance is optional (T2M-GPT has none): ``scale`` > 0 runs the null condition beside
(the training's caption drop learns it) and mixes log-probabilities as MDD's "log" rule; default 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.diffusion.denoiser import TextCache
from mdd_core.peers.blocks import Trunk, causal_mask
from mdd_core.peers.sampling import check_lengths, guided, sample, with_null
from mdd_core.pretrained import PretrainedMixin


@dataclasses.dataclass
class ARConfig(ConfigBase):
    num_codes: int = 512  # K
    num_layers: int = 4  # the default denoiser's depth, width and heads (DenoiserConfig.default())
    width: int = 192
    num_heads: int = 4
    condition_dim: int = 192  # the HSA head's output width
    max_positions: int = 50  # BOS + 49 tokens (196 frames)
    mlp_ratio: int = 4
    corruption: float | None = None  # share of input codes replaced at training; None: tau ~ U(0, 1) per sequence

    def __post_init__(self) -> None:
        if self.corruption is not None and not 0.0 <= self.corruption <= 1.0:
            raise ValueError(f"corruption must lie in 0..1 (or be None), got {self.corruption}")

    @property
    def end_id(self) -> int:
        return self.num_codes

    @property
    def bos_id(self) -> int:
        return self.num_codes + 1

    @property
    def pad_id(self) -> int:
        return self.num_codes + 2

    @property
    def max_tokens(self) -> int:
        return self.max_positions - 1


class ARTransformer(PretrainedMixin, nn.Module):
    """``forward(inputs, text)`` -> (B, N, K + 1) next-token logits; ``loss`` trains, ``generate`` samples."""

    config_class = ARConfig
    component_name = "AR peer"

    def __init__(self, config: ARConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.trunk = Trunk(c.num_codes + 3, c.num_codes + 1, width=c.width, num_layers=c.num_layers,
                           num_heads=c.num_heads, condition_dim=c.condition_dim, max_positions=c.max_positions,
                           mlp_ratio=c.mlp_ratio)

    def precompute_text(self, condition: torch.Tensor, condition_mask: torch.Tensor) -> TextCache:
        return self.trunk.precompute_text(condition, condition_mask)

    def forward(self, inputs: torch.Tensor, text: TextCache) -> torch.Tensor:
        """Logits (B, N, K + 1) of the next token at every position; position i sees inputs 0..i only."""
        n = inputs.shape[1]
        return self.trunk(inputs, causal_mask(n, inputs.device, self.trunk.head.weight.dtype), text)

    # -- training -------------------------------------------------------------------------------

    def teacher_forcing(self, tokens: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(inputs, targets), both (B, N + 1): ``[BOS, x]`` (PAD past each length) and ``[x, END]`` (-100,
        ignored, past it)."""
        c = self.config
        b, n = tokens.shape
        pos = torch.arange(n + 1, device=tokens.device)[None, :]
        lengths = lengths.to(tokens.device)[:, None]
        codes = torch.where(pos[:, :n] < lengths, tokens, c.pad_id)
        inputs = torch.cat([torch.full((b, 1), c.bos_id, dtype=torch.long, device=tokens.device), codes], dim=1)
        targets = torch.cat([codes, torch.full((b, 1), c.pad_id, dtype=torch.long, device=tokens.device)], dim=1)
        targets = torch.where(pos == lengths, c.end_id, targets)
        return inputs, targets.masked_fill(pos > lengths, -100)

    def corrupt(self, inputs: torch.Tensor, lengths: torch.Tensor, generator: torch.Generator | None = None
                ) -> torch.Tensor:
        """T2M-GPT's trick: replace a share tau of the input codes (not BOS, not PAD) by random codes."""
        c = self.config
        b, n = inputs.shape

        def rand(*shape: int) -> torch.Tensor:
            return torch.rand(shape, generator=generator).to(inputs.device) if generator is not None \
                else torch.rand(shape, device=inputs.device)

        tau = rand(b, 1) if c.corruption is None else torch.full((b, 1), c.corruption, device=inputs.device)
        pos = torch.arange(n, device=inputs.device)[None, :]
        is_code = (pos >= 1) & (pos <= lengths.to(inputs.device)[:, None])
        replace = is_code & (rand(b, n) < tau)
        if generator is not None:
            random_codes = torch.randint(0, c.num_codes, (b, n), generator=generator).to(inputs.device)
        else:
            random_codes = torch.randint(0, c.num_codes, (b, n), device=inputs.device)
        return torch.where(replace, random_codes, inputs)

    def loss(self, tokens: torch.Tensor, lengths: torch.Tensor, text: TextCache, *,
             generator: torch.Generator | None = None, corrupt: bool = True) -> tuple[torch.Tensor, dict]:
        """Mean cross-entropy of the next token over every target (the codes and END) of the batch."""
        inputs, targets = self.teacher_forcing(tokens, lengths)
        if corrupt:
            inputs = self.corrupt(inputs, lengths, generator)
        logits = self(inputs, text)
        loss = F.cross_entropy(logits.transpose(1, 2).float(), targets, ignore_index=-100)
        with torch.no_grad():
            valid = targets != -100
            acc = ((logits.argmax(-1) == targets) & valid).sum() / valid.sum()
        return loss, {"loss": loss.detach(), "acc": acc}

    # -- generation -----------------------------------------------------------------------------

    @torch.no_grad()
    def generate(self, condition: torch.Tensor, condition_mask: torch.Tensor, lengths: Sequence[int] | None, *,
                 generator: torch.Generator, null: tuple[torch.Tensor, torch.Tensor] | None = None,
                 scale: float = 0.0, temperature: float = 1.0, top_k: int = 0, min_tokens: int = 1,
                 callback: Callable[[int, int], None] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens (B, N) (PAD past each length) and the lengths (B,) for B conditions.

        ``lengths``: tokens per row (the given-length regime: END is never sampled), or None to let
        the model stop with END (not before ``min_tokens``; at most ``max_tokens``). ``null``: the null
        condition's (states, mask) for guidance at ``scale``."""
        c = self.config
        b, device = condition.shape[0], condition.device
        given = lengths is not None
        target = check_lengths(lengths, c.max_tokens) if given else [c.max_tokens] * b
        if len(target) != b:
            raise ValueError(f"{len(target)} lengths for {b} conditions")
        guide = scale > 0 and null is not None
        states, mask = with_null(condition, condition_mask, *null) if guide else (condition, condition_mask)
        text = self.precompute_text(states, mask)
        need = torch.tensor(target, device=device)
        done = torch.zeros(b, dtype=torch.bool, device=device)
        out_lengths = need.clone()
        seq = torch.full((b, 1), c.bos_id, dtype=torch.long, device=device)
        steps = max(target)
        for i in range(steps):
            inputs = torch.cat([seq, seq]) if guide else seq
            logits = self(inputs, text)[:, -1]
            logits = guided(logits, scale) if guide else logits.float()
            if given or i < min_tokens:
                logits[:, c.end_id] = float("-inf")
            ids, _ = sample(logits, generator, temperature=temperature, top_k=top_k)
            if not given:
                stop = (ids == c.end_id) & ~done
                out_lengths = torch.where(stop, i, out_lengths)
                done |= stop
            ids = torch.where(done | (i >= need), c.pad_id, ids)
            seq = torch.cat([seq, ids[:, None]], dim=1)
            if callback is not None:
                callback(i + 1, steps)
            if not given and bool(done.all()):
                break
        return seq[:, 1:], out_lengths
