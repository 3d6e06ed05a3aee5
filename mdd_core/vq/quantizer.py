"""T2M-GPT's ``QuantizeEMAReset``: a codebook updated by EMA, dead codes reset from the batch (R§2.2).

Semantics kept from the reference:

* The codebook is a buffer, not a parameter: the optimiser never sees it (R Appendix A.19).
* First training forward: the codebook is the first ``nb_code`` rows of the current batch,
  tiled (repeated, plus N(0, (0.01/sqrt(d))^2) noise) when the batch has fewer rows.
* EMA with decay ``mu`` (0.99) of the per-code sums and counts; codes whose EMA count falls
  below 1 are reset to the first ``nb_code`` rows of the (tiled) current batch, their sums and
  counts are not reset.
* Commitment loss MSE(x, sg(x_q)), straight-through estimator, perplexity from the batch counts.

Departures, both needed for exact resume and multi-process training:

* ``code_sum``, ``code_count`` and ``initialised`` are persistent buffers (the reference keeps
  them as plain attributes, so its resumed runs restart the EMA from the saved codebook).
* When ``torch.distributed`` is initialised, the batch statistics are summed over ranks and the
  reset candidates are the first ``nb_code`` rows of the ranks' batches concatenated in rank
  order, computed on rank 0 and broadcast. Every rank then holds the same codebook, equal to a
  single process fed the concatenated global batch.
"""

from __future__ import annotations

import math

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def _tile(x: torch.Tensor, nb_code: int) -> torch.Tensor:
    """Repeat the rows of ``x`` (N, d) until there are at least ``nb_code``, adding small noise."""
    n, d = x.shape
    if n >= nb_code:
        return x
    repeats = (nb_code + n - 1) // n
    out = x.repeat(repeats, 1)
    return out + torch.randn_like(out) * (0.01 / math.sqrt(d))


class QuantizeEMAReset(nn.Module):
    """Vector quantiser with an EMA codebook of ``nb_code`` x ``code_dim`` (ids 0..nb_code-1)."""

    def __init__(self, nb_code: int, code_dim: int, mu: float = 0.99) -> None:
        super().__init__()
        if nb_code < 1 or code_dim < 1:
            raise ValueError(f"nb_code and code_dim must be >= 1, got {nb_code} and {code_dim}")
        if not 0.0 <= mu < 1.0:
            raise ValueError(f"mu must be in [0, 1), got {mu}")
        self.nb_code = nb_code
        self.code_dim = code_dim
        self.mu = mu
        self.register_buffer("codebook", torch.zeros(nb_code, code_dim))
        self.register_buffer("code_sum", torch.zeros(nb_code, code_dim))
        self.register_buffer("code_count", torch.zeros(nb_code))
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))
        self.last_code_count: torch.Tensor | None = None  # counts of the last batch (all ranks), for logging
        # Host-side memo of ``initialised`` once seen true, so that a training step reads no device
        # flag back (a GPU sync); loading a state dict clears it.
        self._initialised_seen = False
        self._sizes_checked = False

    def _load_from_state_dict(self, *args, **kwargs) -> None:
        self._initialised_seen = False
        super()._load_from_state_dict(*args, **kwargs)

    # -- reset candidates and EMA statistics, identical on every rank -------------------------

    def _reset_candidates(self, x: torch.Tensor) -> torch.Tensor:
        """The first ``nb_code`` rows of the (global, rank-ordered) batch, tiled when too few."""
        if not _distributed():
            return _tile(x, self.nb_code)[: self.nb_code]
        # Each rank's first min(N, K) rows suffice to form the first K rows of the concatenation.
        # Ranks hold equal batch sizes under DDP; the size is checked so a mismatch fails loudly.
        world = dist.get_world_size()
        m = min(x.shape[0], self.nb_code)
        if not self._sizes_checked:  # once: the loop's batches keep their size (a check per step would sync)
            sizes = [torch.zeros(1, dtype=torch.long, device=x.device) for _ in range(world)]
            dist.all_gather(sizes, torch.tensor([m], device=x.device))
            if any(int(s) != m for s in sizes):
                raise RuntimeError(f"quantizer: ranks hold different batch sizes {[int(s) for s in sizes]}")
            self._sizes_checked = True
        head = x[:m].contiguous()
        gathered = [torch.empty_like(head) for _ in range(world)]
        dist.all_gather(gathered, head)
        out = _tile(torch.cat(gathered), self.nb_code)[: self.nb_code].contiguous()
        dist.broadcast(out, src=0)  # the tiling noise comes from rank 0's generator
        return out

    def _batch_stats(
        self, x: torch.Tensor, idx: torch.Tensor, reduce: bool
    ) -> tuple[torch.Tensor, torch.Tensor]:
        onehot = F.one_hot(idx, self.nb_code).to(x.dtype)  # (N, K)
        code_sum = onehot.t() @ x  # (K, d)
        code_count = onehot.sum(0)  # (K,)
        if reduce and _distributed():
            dist.all_reduce(code_sum)
            dist.all_reduce(code_count)
        return code_sum, code_count

    @torch.no_grad()
    def _init_codebook(self, x: torch.Tensor) -> None:
        cand = self._reset_candidates(x)
        self.codebook.copy_(cand)
        self.code_sum.copy_(cand)
        self.code_count.fill_(1.0)
        self.initialised.fill_(True)

    @torch.no_grad()
    def _ema_update(self, x: torch.Tensor, code_sum: torch.Tensor, code_count: torch.Tensor) -> None:
        cand = self._reset_candidates(x)
        self.code_sum.mul_(self.mu).add_(code_sum, alpha=1.0 - self.mu)
        self.code_count.mul_(self.mu).add_(code_count, alpha=1.0 - self.mu)
        usage = (self.code_count >= 1.0).to(x.dtype).unsqueeze(1)
        ema_codes = self.code_sum / self.code_count.unsqueeze(1)
        self.codebook.copy_(usage * ema_codes + (1.0 - usage) * cand)

    # -- public API ----------------------------------------------------------------------------

    def quantize(self, x: torch.Tensor) -> torch.Tensor:
        """Nearest code id for each row of ``x`` (N, code_dim) -> (N,) long."""
        cb = self.codebook
        dist2 = x.pow(2).sum(-1, keepdim=True) - 2.0 * x @ cb.t() + cb.pow(2).sum(-1)[None, :]
        return dist2.argmin(dim=-1)

    def dequantize(self, idx: torch.Tensor) -> torch.Tensor:
        """Code vectors of ids ``idx`` (any shape) -> idx.shape + (code_dim,)."""
        return F.embedding(idx, self.codebook)

    @staticmethod
    def perplexity(code_count: torch.Tensor) -> torch.Tensor:
        p = code_count / code_count.sum().clamp_min(1e-12)
        return torch.exp(-(p * torch.log(p + 1e-7)).sum())

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Quantise ``x`` (B, code_dim, T') -> (x_q straight-through, commitment loss, perplexity).

        Always in float32, also under autocast: bf16 distances would pick other codes and bf16 sums
        would lose most of the EMA statistics."""
        with torch.autocast(x.device.type, enabled=False):
            return self._forward(x.float())

    def _forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        b, d, t = x.shape
        if d != self.code_dim:
            raise ValueError(f"quantizer: expected {self.code_dim} channels, got {d}")
        flat = x.permute(0, 2, 1).reshape(-1, d)
        if self.training and not self._initialised_seen:
            if not bool(self.initialised):
                self._init_codebook(flat.detach())
            self._initialised_seen = True
        idx = self.quantize(flat)
        x_q = self.dequantize(idx)  # codes as they were before this batch's update, as the reference
        # Statistics are summed over ranks only in training: evaluation may run on one rank alone.
        code_sum, code_count = self._batch_stats(flat.detach(), idx, reduce=self.training)
        if self.training:
            self._ema_update(flat.detach(), code_sum, code_count)
        self.last_code_count = code_count
        commit = F.mse_loss(flat, x_q.detach())
        x_q = flat + (x_q - flat).detach()
        x_q = x_q.view(b, t, d).permute(0, 2, 1).contiguous()
        return x_q, commit, self.perplexity(code_count)
