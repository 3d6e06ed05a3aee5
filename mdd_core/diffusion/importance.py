"""Importance sampling of training timesteps (VQ-Diffusion): the trainer's statistics, not the schedule's.

The schedule is pure math shared by training and sampling; what a run learns about its timesteps
(E[L_t^2] and how often each t was seen) is training state. :class:`TimestepSampler` holds it, draws
timesteps from it and updates it; the trainer keeps the tensors (module buffers, so checkpoints carry them).
"""

from __future__ import annotations

import torch

from mdd_core.errors import CheckpointError


class TimestepSampler:
    """Draw t uniformly until every t was seen more than ``min_count`` times, then with p(t) proportional
    to sqrt(E[L_t^2]) + 1e-4, p(0) := p(1). ``history``/``count``: the statistics (float64, int64; zeros
    when not given), updated in place by :meth:`update`."""

    def __init__(self, num_timesteps: int, min_count: int = 10, *, history: torch.Tensor | None = None,
                 count: torch.Tensor | None = None) -> None:
        self.num_timesteps = num_timesteps
        self.min_count = min_count
        self.history = torch.zeros(num_timesteps, dtype=torch.float64) if history is None else history
        self.count = torch.zeros(num_timesteps, dtype=torch.int64) if count is None else count

    def sample(self, batch_size: int, *, generator: torch.Generator | None = None,
               device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """(t, p_t) for one batch; p_t is the probability t was drawn with (the loss divides by it)."""
        t_max = self.num_timesteps
        if bool((self.count <= self.min_count).any()):
            t = torch.randint(0, t_max, (batch_size,), generator=generator)
            pt = torch.full((batch_size,), 1.0 / t_max, dtype=torch.float64)
        else:
            weight = torch.sqrt(self.history + 1e-10) + 1e-4
            weight[0] = weight[1]  # the decoder term at t = 0 gets L_1's weight
            p = weight / weight.sum()
            t = torch.multinomial(p, batch_size, replacement=True, generator=generator)
            pt = p[t]
        return t.to(device), pt.to(device=device, dtype=torch.float32)

    def update(self, t: torch.Tensor, lt: torch.Tensor) -> None:
        """E[L_t^2] <- 0.9 E[L_t^2] + 0.1 L_t^2 per sample, in batch order (deterministic with repeated t)."""
        for step, value in zip(t.tolist(), lt.detach().double().cpu().tolist(), strict=True):
            self.history[step] = 0.9 * self.history[step] + 0.1 * value * value
            self.count[step] += 1

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The statistics, for checkpoints (safetensors-compatible)."""
        return {"lt_history": self.history.clone(), "lt_count": self.count.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        expected = {"lt_history": self.history.shape, "lt_count": self.count.shape}
        if set(state) != set(expected):
            raise CheckpointError(f"timestep statistics must hold {sorted(expected)}, got {sorted(state)}")
        for name, shape in expected.items():
            value = state[name]
            if value.shape != shape:
                raise CheckpointError(f"timestep statistics {name}: shape {tuple(value.shape)}, "
                                      f"expected {tuple(shape)}")
        self.history = state["lt_history"].detach().to(device="cpu", dtype=torch.float64).clone()
        self.count = state["lt_count"].detach().to(device="cpu", dtype=torch.int64).clone()
