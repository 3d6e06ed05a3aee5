"""Mask-and-replace discrete diffusion over motion tokens (VQ-Diffusion's schedule, R§4).

Classes: ``K`` motion codes ``0..K-1``, then ``MASK = K`` (last, absorbing). ``PAD = K + 1``
marks positions past a sequence's length: it exists only as an input id of the denoiser's
embedding table, never as a class of any distribution here. Every function below carries
PAD through unchanged and leaves it out of every loss term (SPEC §6).

Timesteps are 0-based as in VQ-Diffusion: ``x_t`` at ``t = 0`` has had one corruption step,
``t = T - 1`` is (almost) fully masked, and ``t = -1`` denotes the clean tokens ``x_0``
(the reference's "identity entry" that ``t - 1`` wraps to at ``t = 0``, R§4.2, R Appendix A.22).

Transitions from step ``s`` to a later step ``t`` (``-1 <= s < t``) keep a code with
probability ``alpha + beta``, replace it by each other code with probability ``beta`` and
mask it with ``gamma``; MASK stays MASK. Products of such matrices stay of this form,
with ``alpha_{s->t} = keep[t] / keep[s]``, ``1 - gamma_{s->t} = (1 - mask[t]) / (1 - mask[s])``
and ``beta = (1 - alpha - gamma) / K``; the one-step matrices (``s = t - 1``) and the
cumulative marginals (``s = -1``) are the two special cases. Tables are computed in
float64 and cast to the working dtype on use (float32 for float32 inputs, as VQ-Diffusion
stores them; float64 inputs keep full precision, which the tests use).

Where the project departs from ``diffusers.VQDiffusionScheduler`` (same schedule, same
posterior wherever both are defined; tests compare them):

* PAD: diffusers has no padding class; here PAD positions pass through every call.
* ``strided_timesteps(n)`` is a true stride (``n`` evenly spaced steps, SPEC §8); diffusers'
  ``set_timesteps`` takes steps ``n-1 .. 0`` of the training schedule. The posterior of a skipped span is
  computed exactly (``q_posterior(..., prev_t=...)``), where VQ-Diffusion's ``sample_fast``
  uses the one-step posterior of the earlier timestep (R§4.7).
* ``step`` at ``t = 0`` computes the posterior towards ``x_0`` (equal to the model's
  prediction, as the algebra shows); diffusers returns the prediction directly. Same law.
* Guidance (probability space, paper eq. 8) and fixed tokens live in ``sampling.py``;
  diffusers' pipeline guides in log space.
* No state: the schedule is pure math over its config, shared by a pipeline's concurrent generations
  and by training. A generation's timesteps are its own (``step(..., prev_t=)``); the importance-sampling
  statistics of training are the trainer's (``importance.py``). diffusers stores both on the scheduler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mdd_core.config import ConfigBase
from mdd_core.pretrained import PretrainedMixin

# log of VQ-Diffusion's "zero" (one-hot vectors are clamped at 1e-30 before the log).
LOG_ZERO = math.log(1e-30)
# Posteriors are clamped to [LOG_CLAMP, 0] as in VQ-Diffusion (keeps everything finite).
LOG_CLAMP = -70.0



# ---------------------------------------------------------------------------
# Pure helpers
# ---------------------------------------------------------------------------


def linear_cumulative_schedule(num_timesteps: int, start: float, end: float) -> np.ndarray:
    """Cumulative probability at t = 0..T-1, linear from ``start`` to ``end`` (VQ-Diffusion ``alpha1``)."""
    if num_timesteps < 2:
        raise ValueError(f"num_timesteps must be at least 2, got {num_timesteps}")
    steps = np.arange(num_timesteps, dtype=np.float64)
    return start + steps / (num_timesteps - 1) * (end - start)


def log_onehot(x: torch.Tensor, num_classes: int, dtype: torch.dtype | None = None) -> torch.Tensor:
    """(B, N) class ids -> (B, num_classes, N) log one-hot, zeros clamped to log(1e-30)."""
    dtype = torch.get_default_dtype() if dtype is None else dtype
    out = torch.full((x.shape[0], num_classes, x.shape[1]), LOG_ZERO, dtype=dtype, device=x.device)
    return out.scatter_(1, x.unsqueeze(1), 0.0)


def gumbel_noise(shape: torch.Size | tuple[int, ...], *, generator: torch.Generator | None, device: torch.device,
                 dtype: torch.dtype) -> torch.Tensor:
    """Gumbel(0, 1) noise drawn with ``generator`` (on the generator's device, then moved)."""
    source_device = generator.device if generator is not None else device
    u = torch.rand(shape, generator=generator, device=source_device, dtype=dtype).to(device)
    # -log(-log(u + 1e-30) + 1e-30), in place on the fresh draw (the same values, no temporaries)
    return u.add_(1e-30).log_().neg_().add_(1e-30).log_().neg_()


def gumbel_max(log_probs: torch.Tensor, *, generator: torch.Generator | None = None, dim: int = 1) -> torch.Tensor:
    """Draw one class per position from (unnormalised) log-probabilities along ``dim``."""
    noise = gumbel_noise(log_probs.shape, generator=generator, device=log_probs.device, dtype=log_probs.dtype)
    return noise.add_(log_probs).argmax(dim=dim)  # float addition commutes: log_probs + noise, bit for bit


def categorical_kl(log_p: torch.Tensor, log_q: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """KL(p || q) along ``dim`` for log-probabilities."""
    return (log_p.exp() * (log_p - log_q)).sum(dim=dim)


def _safe_log(x: torch.Tensor) -> torch.Tensor:
    return torch.log(x.clamp(min=1e-30))


# ---------------------------------------------------------------------------
# Configuration and outputs
# ---------------------------------------------------------------------------


@dataclass
class ScheduleConfig(ConfigBase):
    """The schedule's whole configuration (the constructor's arguments, saved as ``schedule/config.json``).

    Cumulative keep (``keep``) and mask (``mask``) probabilities are linear in t between the
    ends; the cumulative replace mass is what is left, ``1 - keep - mask`` (1e-6 for the
    defaults). An ablation with more replacement lowers ``keep_end`` or ``mask_end``.
    """

    num_codes: int = 512
    num_timesteps: int = 100
    keep_start: float = 0.99999
    keep_end: float = 0.000009
    mask_start: float = 0.000009
    mask_end: float = 0.99999
    aux_loss_weight: float = 5.0e-4
    adaptive_aux_loss: bool = True
    # Importance sampling of t (training: importance.TimestepSampler) starts once every t has been seen more
    # than this many times. Kept here, with the schedule it samples, so schedule/config.json is unchanged.
    importance_min_count: int = 10


@dataclass
class ScheduleStepOutput:
    """One reverse step: the sample at the previous timestep and the distribution it was drawn from."""

    prev_sample: torch.Tensor  # (B, N) long; PAD kept where x_t had PAD
    log_probs: torch.Tensor  # (B, K + 1, N) log p(x_prev | x_t)
    prev_timestep: int


@dataclass
class ScheduleLoss:
    """Training loss of one batch (R§4.4) and its per-sample parts, for logging."""

    loss: torch.Tensor  # scalar: sum over the batch / number of valid positions (DEV's reduction)
    vb: torch.Tensor  # (B,) L_t / p_t, summed over valid positions
    aux: torch.Tensor  # (B,) weighted auxiliary x0 term / p_t
    lt: torch.Tensor  # (B,) L_t (KL, or decoder NLL at t = 0), summed over valid positions, detached
    num_valid: torch.Tensor  # scalar: number of valid (non-PAD) positions
    log_model: torch.Tensor  # (B, K + 1, N) the model posterior (for accuracy metrics)


# ---------------------------------------------------------------------------
# The schedule
# ---------------------------------------------------------------------------


class MaskReplaceSchedule(PretrainedMixin):
    """Forward process, posteriors, loss terms and sampling step of mask-and-replace diffusion.

    No parameters, no network and no state: the trainer passes the denoiser's x0 prediction in, a
    sampler the timesteps of its own generation; nothing a call does changes the object.
    """

    config_class = ScheduleConfig
    component_name = "schedule"
    has_weights = False


    def __init__(self, config: ScheduleConfig | None = None, **overrides) -> None:
        if config is None:
            config = ScheduleConfig(**overrides)
        elif overrides:
            raise TypeError("give either a ScheduleConfig or keyword arguments, not both")
        self.config = config
        self._validate_config()
        k, t_max = config.num_codes, config.num_timesteps
        self.num_codes = k
        self.num_classes = k + 1  # codes + MASK: the support of every distribution here
        self.mask_id = k
        self.pad_id = k + 1
        self.num_timesteps = t_max

        keep = linear_cumulative_schedule(t_max, config.keep_start, config.keep_end)
        mask = linear_cumulative_schedule(t_max, config.mask_start, config.mask_end)
        # Index 0 holds t = -1 (clean tokens): keep 1, mask 0.
        self._keep = torch.from_numpy(np.concatenate(([1.0], keep)))
        self._mask = torch.from_numpy(np.concatenate(([0.0], mask)))
        self._check_transitions()
        self._tables: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}

        # VQ-Diffusion's named tables (float32, from float64), for inspection and comparison.
        steps = torch.arange(t_max)
        la, lb, lg = self.log_coefficients(steps - 1, steps, dtype=torch.float64)
        self.log_at, self.log_bt, self.log_ct = la.float(), lb.float(), lg.float()
        lca, lcb, lcg = self.log_coefficients(torch.full_like(steps, -1), steps, dtype=torch.float64)
        self.log_cumprod_at, self.log_cumprod_bt, self.log_cumprod_ct = lca.float(), lcb.float(), lcg.float()

    # -- configuration --------------------------------------------------------

    def _validate_config(self) -> None:
        c = self.config
        if c.num_codes < 2:
            raise ValueError(f"num_codes must be at least 2, got {c.num_codes}")
        if c.num_timesteps < 2:
            raise ValueError(f"num_timesteps must be at least 2, got {c.num_timesteps}")
        for name in ("keep_start", "keep_end", "mask_start", "mask_end"):
            value = getattr(c, name)
            if not 0.0 < value < 1.0:
                raise ValueError(f"{name} must lie strictly between 0 and 1, got {value}")
        if c.keep_end > c.keep_start or c.mask_end < c.mask_start:
            raise ValueError("keep must decrease and mask increase over time "
                             f"(keep {c.keep_start} -> {c.keep_end}, mask {c.mask_start} -> {c.mask_end})")
        if c.keep_start + c.mask_start > 1.0 or c.keep_end + c.mask_end > 1.0:
            raise ValueError("keep + mask must not exceed 1 at either end of the schedule")
        if c.importance_min_count < 0:
            raise ValueError(f"importance_min_count must be >= 0, got {c.importance_min_count}")

    def _check_transitions(self) -> None:
        """Every one-step matrix must be stochastic: beta >= 0 (up to rounding)."""
        alpha = self._keep[1:] / self._keep[:-1]
        one_minus_gamma = (1 - self._mask[1:]) / (1 - self._mask[:-1])
        beta = (one_minus_gamma - alpha) / self.num_codes
        if (beta < -1e-15).any():
            bad = int(torch.nonzero(beta < -1e-15)[0])
            raise ValueError(f"schedule gives a negative replace probability at t={bad}; "
                             "the replace mass 1 - keep - mask must not shrink faster than the keep mass")

    # -- coefficient tables ---------------------------------------------------

    def _table(self, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """(4, T+1, T+1): log alpha, beta, gamma, alpha + beta for spans s -> t, indexed [:, s + 1, t + 1]."""
        key = (torch.device(device), dtype)
        if key not in self._tables:
            keep, mask = self._keep, self._mask
            alpha = keep[None, :] / keep[:, None]
            one_minus_gamma = (1 - mask[None, :]) / (1 - mask[:, None])
            gamma = 1 - one_minus_gamma
            beta = ((one_minus_gamma - alpha) / self.num_codes).clamp(min=0.0)
            # Only s <= t is meaningful; the lower triangle (s > t) is never read. One stacked
            # tensor, so that a posterior reads all four coefficients of a span in one lookup.
            tables = torch.stack([_safe_log(x) for x in (alpha, beta, gamma, alpha + beta)])
            self._tables[key] = tables.to(device=device, dtype=dtype)
        return self._tables[key]

    def log_coefficients(self, s: torch.Tensor | int, t: torch.Tensor | int, *, dtype: torch.dtype = torch.float32,
                         device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """log (alpha, beta, gamma) of the transition from step ``s`` to step ``t`` (-1 <= s <= t <= T-1)."""
        s = torch.as_tensor(s, device=device)
        t = torch.as_tensor(t, device=device)
        if (s < -1).any() or (t > self.num_timesteps - 1).any() or (s > t).any():
            raise ValueError(f"need -1 <= s <= t <= {self.num_timesteps - 1}, got s={s.tolist()} t={t.tolist()}")
        la, lb, lg = self._table(s.device, dtype)[:3, s + 1, t + 1]
        return la, lb, lg

    def transition_matrix(self, t: int, s: int | None = None) -> torch.Tensor:
        """Float64 (K+1, K+1) matrix Q[i, j] = q(x_t = i | x_s = j); ``s`` defaults to t - 1 (one step)."""
        s = t - 1 if s is None else s
        la, lb, lg = (x.exp() for x in self.log_coefficients(s, t, dtype=torch.float64))
        k = self.num_codes
        q = torch.zeros(k + 1, k + 1, dtype=torch.float64)
        q[:k, :k] = lb
        q[:k, :k] += torch.eye(k, dtype=torch.float64) * la
        q[k, :k] = lg
        q[k, k] = 1.0
        return q

    # -- forward process ------------------------------------------------------

    def _as_batch_timesteps(self, t: torch.Tensor | int, batch: int, device: torch.device, name: str) -> torch.Tensor:
        t = torch.as_tensor(t, device=device, dtype=torch.long)
        if t.ndim == 0:
            t = t.expand(batch)
        if t.shape != (batch,):
            raise ValueError(f"{name} must be an int or a ({batch},) tensor, got shape {tuple(t.shape)}")
        return t

    def _transition(self, log_x: torch.Tensor, s: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Apply the s -> t transition to distributions ``log_x`` (B, K+1, N) over codes + MASK."""
        k = self.num_codes
        la, lb, lg = (c.view(-1, 1, 1) for c in self.log_coefficients(s, t, dtype=log_x.dtype, device=log_x.device))
        log_codes = torch.logsumexp(log_x[:, :k], dim=1, keepdim=True)  # mass on codes
        codes = torch.logaddexp(log_x[:, :k] + la, lb + log_codes)
        masked = torch.logaddexp(log_x[:, k:], lg + log_codes)  # MASK is absorbing
        return torch.cat([codes, masked], dim=1)

    def q_pred(self, log_x0: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """log q(x_t | x_0) for distributions ``log_x0`` (B, K+1, N); t = -1 is the identity."""
        t = self._as_batch_timesteps(t, log_x0.shape[0], log_x0.device, "t")
        return self._transition(log_x0, torch.full_like(t, -1), t)

    def q_pred_one_timestep(self, log_x_prev: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
        """log q(x_t | x_{t-1}) for distributions ``log_x_prev`` (B, K+1, N)."""
        t = self._as_batch_timesteps(t, log_x_prev.shape[0], log_x_prev.device, "t")
        return self._transition(log_x_prev, t - 1, t)

    def _without_pad(self, x: torch.Tensor, name: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(ids with PAD replaced by MASK, valid mask). Raises on ids outside 0..K+1."""
        if x.dtype != torch.long:
            raise ValueError(f"{name} must hold long class ids, got {x.dtype}")
        if x.numel() and (x.min() < 0 or x.max() > self.pad_id):
            raise ValueError(f"{name} holds ids outside 0..{self.pad_id} "
                             f"(codes, MASK={self.mask_id}, PAD={self.pad_id})")
        valid = x != self.pad_id
        return torch.where(valid, x, torch.full_like(x, self.mask_id)), valid

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor | int, *, generator: torch.Generator | None = None
                 ) -> torch.Tensor:
        """Draw x_t ~ q(x_t | x_0) for tokens ``x0`` (B, N) (codes or PAD); PAD stays PAD."""
        ids, valid = self._without_pad(x0, "x0")
        log_x0 = log_onehot(ids, self.num_classes, torch.float32)
        x_t = gumbel_max(self.q_pred(log_x0, t), generator=generator)
        return torch.where(valid, x_t, x0)

    # -- posterior ------------------------------------------------------------

    def q_posterior(self, log_x0_hat: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor | int,
                    prev_t: torch.Tensor | int | None = None) -> torch.Tensor:
        """log p(x_s | x_t) = log sum_j p_hat(x_0 = j) q(x_s | x_t, x_0 = j), with s = ``prev_t`` (default t - 1).

        ``log_x0_hat``: (B, K, N) normalised log-probabilities over the codes (x_0 is never MASK).
        ``x_t``: (B, N) ids (PAD positions are computed as MASK; their result is meaningless).
        Returns (B, K+1, N), clamped to [-70, 0] as VQ-Diffusion does. ``prev_t = -1`` gives the
        distribution of x_0 itself (the t = 0 wrap, and the last step of strided sampling).

        Bayes with the Markov property: q(x_s = i | x_t, x_0 = j) = q(x_t | x_s = i) q(x_s = i | x_0 = j)
        / q(x_t | x_0 = j), so the result is q(x_t | x_s = i) * [Qbar_s (p_hat / q(x_t | x_0))](i).
        For s = t - 1 this is VQ-Diffusion's and diffusers' q_posterior; for s < t - 1 it is the exact
        posterior of the skipped span, q(x_t | x_s) being the s -> t product of one-step matrices.
        """
        b, k, n = log_x0_hat.shape
        if k != self.num_codes:
            raise ValueError(f"log_x0_hat must have {self.num_codes} code rows, got {k}")
        if x_t.shape != (b, n):
            raise ValueError(f"x_t must have shape {(b, n)}, got {tuple(x_t.shape)}")
        device = log_x0_hat.device
        t = self._as_batch_timesteps(t, b, device, "t")
        s = t - 1 if prev_t is None else self._as_batch_timesteps(prev_t, b, device, "prev_t")
        if (s >= t).any() or (s < -1).any():
            raise ValueError(f"prev_t must satisfy -1 <= prev_t < t, got prev_t={s.tolist()} t={t.tolist()}")
        ids, _ = self._without_pad(x_t, "x_t")
        if torch.is_grad_enabled() and log_x0_hat.requires_grad:
            return self._q_posterior_autograd(log_x0_hat, ids, t, s)
        return self._q_posterior_inplace(log_x0_hat, ids, t, s)

    def _q_posterior_autograd(self, log_x0_hat: torch.Tensor, ids: torch.Tensor, t: torch.Tensor, s: torch.Tensor
                              ) -> torch.Tensor:
        """q_posterior written plainly (out of place, differentiable): the training path."""
        k = self.num_codes
        is_mask = (ids == self.mask_id).unsqueeze(1)  # (B, 1, N)
        hit = ids.unsqueeze(1) == torch.arange(k, device=ids.device).view(1, k, 1)  # (B, K, N): x_t == j
        tables = self._table(log_x0_hat.device, log_x0_hat.dtype)

        def coefficients(a: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, ...]:
            return tuple(table[a + 1, z + 1].view(-1, 1, 1) for table in tables)

        def likelihood(a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            """log q(x_t | x_a = j) for codes j (x_t seen at step z): keep+replace, replace or mask."""
            _, lb, lg, lab = coefficients(a, z)
            return torch.where(is_mask, lg, torch.where(hit, lab, lb))

        # ratio_j = p_hat(j) / q(x_t | x_0 = j), normalised for stability (the norm is added back)
        ratio = log_x0_hat - likelihood(torch.full_like(t, -1), t)
        norm = torch.logsumexp(ratio, dim=1, keepdim=True)
        # Qbar_s applied to the ratio (a distribution over codes only, so the MASK row is gamma_bar_s)
        la, lb, lg, _ = coefficients(torch.full_like(s, -1), s)
        codes = torch.logaddexp(ratio - norm + la, lb) + likelihood(s, t) + norm
        # MASK at s: q(x_t | x_s = MASK) is 1 if x_t is MASK, else 0
        masked = torch.where(is_mask, lg + norm, torch.full_like(norm, LOG_ZERO))
        return torch.cat([codes, masked], dim=1).clamp(LOG_CLAMP, 0.0)

    def _q_posterior_inplace(self, log_x0_hat: torch.Tensor, ids: torch.Tensor, t: torch.Tensor, s: torch.Tensor
                             ) -> torch.Tensor:
        """The same values as ``_q_posterior_autograd``, bit for bit, in fewer and in-place ops (sampling).

        The likelihood tensors are never built: the (B, 1, N) value of all rows but x_t's is broadcast
        and row x_t is patched with gather/scatter; the four tables are read in one lookup; the result
        is written into its (B, K+1, N) tensor directly.
        """
        b, k, n = log_x0_hat.shape
        device, dtype = log_x0_hat.device, log_x0_hat.dtype
        is_mask = (ids == self.mask_id).unsqueeze(1)  # (B, 1, N)
        # Row x_t of each column (any code row for MASK columns: there every row gets the same value).
        hit = ids.clamp(max=k - 1).unsqueeze(1)  # (B, 1, N)
        # Coefficients of the spans -1 -> t, s -> t and -1 -> s in one lookup: (4 tables, 3 spans, B, 1, 1).
        rows = torch.cat([torch.zeros_like(t), s + 1, torch.zeros_like(s)])
        cols = torch.cat([t + 1, t + 1, s + 1])
        coef = self._table(device, dtype)[:, rows, cols].view(4, 3, b, 1, 1)
        (_, _, la_0s), (lb_0t, lb_st, lb_0s), (lg_0t, lg_st, lg_0s), (lab_0t, lab_st, _) = coef

        def add_likelihood(out: torch.Tensor, lb: torch.Tensor, lg: torch.Tensor, lab: torch.Tensor, sign: int
                           ) -> torch.Tensor:
            """out +/- log q(x_t | x_a = j): lb in every row but x_t's (lab), lg in MASK columns."""
            at_hit = out.gather(1, hit).add_(torch.where(is_mask, lg, lab), alpha=sign)
            return out.add_(torch.where(is_mask, lg, lb), alpha=sign).scatter_(1, hit, at_hit)

        ratio = add_likelihood(log_x0_hat.clone(), lb_0t, lg_0t, lab_0t, -1)
        norm = torch.logsumexp(ratio, dim=1, keepdim=True)
        shifted = ratio.sub_(norm).add_(la_0s)
        # Far below lb, logaddexp(x, lb) rounds to lb exactly, and float32 log1p is ~15x slower on the
        # tiny exp(x - lb) there (denormal intermediates): raise such x to where the sum still rounds
        # to lb. lb <= log(1/2), so exp(-margin) = eps / 64 stays far under half an ulp of lb.
        margin = -math.log(torch.finfo(dtype).eps / 64)
        shifted = torch.maximum(shifted, lb_0s - margin, out=shifted)
        out = torch.empty(b, k + 1, n, device=device, dtype=dtype)
        codes = torch.logaddexp(shifted, lb_0s, out=out[:, :k])
        add_likelihood(codes, lb_st, lg_st, lab_st, 1).add_(norm)
        torch.where(is_mask, lg_0s + norm, torch.full_like(norm, LOG_ZERO), out=out[:, k:])
        return out.clamp_(LOG_CLAMP, 0.0)

    # -- sampling -------------------------------------------------------------

    def strided_timesteps(self, num_steps: int) -> torch.Tensor:
        """``num_steps`` evenly spaced steps (a true stride): t_i = floor(T (n - i) / n) - 1. Changes nothing.

        n = T gives T-1, ..., 0; n < T skips equal spans, the last step going from T/n - 1 to x_0.
        """
        if isinstance(num_steps, bool) or not isinstance(num_steps, int) or not 1 <= num_steps <= self.num_timesteps:
            raise ValueError(f"num_steps must be an integer in 1..{self.num_timesteps}, got {num_steps!r}")
        t_max, n = self.num_timesteps, num_steps
        return torch.tensor([(t_max * (n - i)) // n - 1 for i in range(n)], dtype=torch.long)

    def timestep_pairs(self, num_steps: int) -> list[tuple[int, int]]:
        """(t, prev_t) of each step of ``strided_timesteps(num_steps)``; prev_t = -1 after the last (x_0)."""
        steps = self.strided_timesteps(num_steps).tolist()
        return list(zip(steps, steps[1:] + [-1], strict=True))

    def step(self, log_p_x0: torch.Tensor, t: int, x_t: torch.Tensor, *, generator: torch.Generator | None = None,
             prev_t: int | None = None) -> ScheduleStepOutput:
        """One reverse step from ``x_t`` at ``t`` to ``prev_t`` (default ``t - 1``; -1: the clean tokens).

        ``log_p_x0``: (B, K, N) normalised log p(x_0 | x_t) (after any guidance). PAD is kept;
        the last step (to x_0) never produces MASK.
        """
        t = int(t)
        prev = t - 1 if prev_t is None else int(prev_t)
        log_probs = self.q_posterior(log_p_x0, x_t, t, prev)  # a fresh tensor: ours to change
        if prev == -1:
            log_probs[:, self.mask_id] = -math.inf  # x_0 holds codes only
        sample = gumbel_max(log_probs, generator=generator)
        sample = torch.where(x_t == self.pad_id, x_t, sample)
        return ScheduleStepOutput(prev_sample=sample, log_probs=log_probs, prev_timestep=prev)

    # -- training -------------------------------------------------------------

    def predict_log_x0(self, logits: torch.Tensor) -> torch.Tensor:
        """Network logits (B, K, N) -> log p(x_0 | x_t): log_softmax in float64, clamped to [-70, 0] (R§4.3)."""
        # Cast straight into the contiguous layout log_softmax would copy a transposed input into.
        log_p = F.log_softmax(logits.to(torch.float64, memory_format=torch.contiguous_format), dim=1).to(logits.dtype)
        return log_p.clamp(LOG_CLAMP, 0.0) if log_p.requires_grad else log_p.clamp_(LOG_CLAMP, 0.0)

    def training_loss(self, log_x0_hat: torch.Tensor, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor,
                      pt: torch.Tensor) -> ScheduleLoss:
        """VB loss with importance weights plus the auxiliary x0 loss (R§4.4), over valid positions.

        ``log_x0_hat``: (B, K, N) from ``predict_log_x0``; ``x0``: (B, N) codes or PAD; ``x_t``: the
        ``q_sample`` of x0 at ``t``; ``pt``: the probabilities t was drawn with (``TimestepSampler``).
        Every term is summed over valid positions per sample (PAD positions count nothing) and the
        batch total is divided by the number of valid positions (DEV's sum-of-lengths reduction;
        VQ-Diffusion divides by B * N, the same when nothing is padded).
        """
        k = self.num_codes
        ids, valid = self._without_pad(x0, "x0")
        if bool((ids[valid] >= k).any()):
            raise ValueError(f"x0 must hold codes 0..{k - 1} or PAD={self.pad_id}, not MASK")
        num_valid = valid.sum()
        if int(num_valid) == 0:
            raise ValueError("x0 has no valid (non-PAD) position")
        t = self._as_batch_timesteps(t, x0.shape[0], x0.device, "t")
        dtype = log_x0_hat.dtype
        weight = valid.to(dtype)
        log_x0 = log_onehot(ids.clamp(max=k - 1), self.num_classes, dtype)

        log_model = self.q_posterior(log_x0_hat, x_t, t)
        log_true = self.q_posterior(log_x0[:, :k], x_t, t)
        kl = (categorical_kl(log_true, log_model) * weight).sum(dim=1)
        decoder_nll = (-(log_x0.exp() * log_model).sum(dim=1) * weight).sum(dim=1)
        at_start = t == 0
        lt = torch.where(at_start, decoder_nll, kl)
        pt = pt.to(dtype)
        vb = lt / pt

        aux = torch.zeros_like(vb)
        if self.config.aux_loss_weight != 0:
            kl_aux = (categorical_kl(log_x0[:, :k], log_x0_hat) * weight).sum(dim=1)
            aux_term = torch.where(at_start, decoder_nll, kl_aux)
            factor = (1 - t.to(dtype) / self.num_timesteps) + 1.0 if self.config.adaptive_aux_loss else 1.0
            aux = factor * self.config.aux_loss_weight * aux_term / pt
        loss = (vb + aux).sum() / num_valid.to(dtype)
        return ScheduleLoss(loss=loss, vb=vb, aux=aux, lt=lt.detach(), num_valid=num_valid, log_model=log_model)
