"""Exponential moving average of a model's weights (optional; used for sampling and validation).

Floating-point parameters are averaged; buffers (e.g. the VQ codebook, which is an EMA already,
and normalisation statistics) are copied as they are.
"""

from __future__ import annotations

import torch
from torch import nn


class EMAWeights:
    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = decay
        self._params = {name for name, p in model.named_parameters() if p.dtype.is_floating_point}
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        for name, value in model.state_dict().items():
            if name in self._params:
                self.shadow[name].lerp_(value, 1.0 - self.decay)
            else:
                self.shadow[name].copy_(value)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.shadow)

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        if set(state) != set(self.shadow):
            raise KeyError(f"EMA state keys differ: {sorted(set(state) ^ set(self.shadow))[:5]}")
        for k, v in state.items():
            self.shadow[k].copy_(v)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        model.load_state_dict(self.shadow, strict=True)
