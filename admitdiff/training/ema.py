"""Exponential moving average of a policy's weights (the weights that are validated and exported).

Schedule of Diffusion Policy's ``EMAModel`` (after @crowsonkb's notes): at optimizer step k,
    decay(k) = clip(1 - (1 + k / inv_gamma) ** -power, min_decay, max_decay)
so early averages forget fast and late ones slowly (power 0.75: 0.83 at k = 10, 0.994 at k = 1000).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from torch import nn

from admitdiff.models.ctm import ema_update_


@dataclass
class EMA:
    power: float = 0.75
    max_decay: float = 0.9999
    min_decay: float = 0.0
    inv_gamma: float = 1.0
    update_after_step: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_decay <= self.max_decay < 1.0:
            raise ValueError(f"EMA: need 0 <= min_decay <= max_decay < 1, got {self.min_decay}, {self.max_decay}")
        if self.power <= 0 or self.inv_gamma <= 0:
            raise ValueError(f"EMA: power and inv_gamma must be > 0, got {self.power}, {self.inv_gamma}")

    def decay(self, step: int) -> float:
        k = max(0, step - self.update_after_step - 1)
        if k <= 0:
            return 0.0
        value = 1 - (1 + k / self.inv_gamma) ** -self.power
        return min(max(value, self.min_decay), self.max_decay)

    def update(self, ema_model: nn.Module, model: nn.Module, step: int) -> float:
        """ema <- decay * ema + (1 - decay) * model (buffers copied); returns the decay used."""
        d = self.decay(step)
        ema_update_(ema_model, model, d)
        return d


def frozen_copy(model: nn.Module) -> nn.Module:
    """A deep copy with requires_grad=False, in eval mode (EMA / target / teacher networks)."""
    out = copy.deepcopy(model)
    out.requires_grad_(False)
    return out.eval()
