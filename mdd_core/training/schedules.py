"""Learning-rate schedules as pure functions of the 0-based optimiser step (STYLE §2: ``get_lr``).

``warmup_step_decay`` is T2M-GPT's VQ schedule (R§2.4): with ``--warm-up-iter W`` the reference runs
W-1 warm-up iterations ``it = 1..W-1`` at ``lr * (it + 1) / (W + 1)``, then its main iterations under
``MultiStepLR`` (milestones counted in main iterations, factor ``gamma``). One departure: the
reference's main phase starts from the last warm-up value, ``lr * W / (W + 1)``, because MultiStepLR
scales the optimiser's current lr; we use ``lr`` itself (0.1 % higher for W = 1000).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

SCHEDULES = ("step", "cosine", "constant")


def warmup_step_decay(step: int, lr: float, warmup: int, milestones: Sequence[int] = (), gamma: float = 0.05) -> float:
    """T2M-GPT's warm-up then step decay; ``step`` 0.. counts every optimiser step."""
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    n_warm = max(warmup - 1, 0)
    if step < n_warm:
        return lr * (step + 2) / (warmup + 1)
    main_done = step - n_warm  # main iterations already finished = scheduler.step() calls so far
    return lr * gamma ** sum(main_done >= m for m in milestones)


def warmup_cosine(step: int, lr: float, warmup: int, total: int, min_lr: float = 0.0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine from ``lr`` to ``min_lr`` at ``total``."""
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    if step < warmup:
        return lr * (step + 1) / warmup
    span = max(total - warmup, 1)
    progress = min((step - warmup) / span, 1.0)
    return min_lr + 0.5 * (lr - min_lr) * (1.0 + math.cos(math.pi * progress))


def learning_rate(
    kind: str,
    step: int,
    lr: float,
    warmup: int,
    total: int,
    milestones: Sequence[int] = (),
    gamma: float = 0.05,
    min_lr: float = 0.0,
) -> float:
    """Dispatch on ``kind`` (one of :data:`SCHEDULES`)."""
    if kind == "step":
        return warmup_step_decay(step, lr, warmup, milestones, gamma)
    if kind == "cosine":
        return warmup_cosine(step, lr, warmup, total, min_lr)
    if kind == "constant":
        return lr * min(1.0, (step + 1) / warmup) if warmup > 0 else lr
    raise ValueError(f"schedule must be one of {SCHEDULES}, got {kind!r}")
