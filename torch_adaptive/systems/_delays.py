"""Input delay models tau(t) of plant (1) (spec §7): constant per plant, or a function of time.

The delay history (the queue of past controls read at u(t - tau(t))) is the simulator's:
:mod:`torch_adaptive.sim._history`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn

from ..base._checks import TAU, check_batch_size, check_float_dtype, per_plant


class ConstantDelay(nn.Module):
    """Constant delay tau_b > 0 per plant (both examples), taudot = 0.

    Args:
        delay: tau, a scalar or a (B,) tensor (messages name it ``tau``).
        batch: B.
    """

    def __init__(self, delay, batch: int, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        batch = check_batch_size(batch)
        tau = per_plant(delay, batch, check_float_dtype(dtype), TAU)
        if bool((tau <= 0).any()):
            raise ValueError(f"{TAU}: expected delays tau > 0, got {tau.tolist()[:8]}")
        self.register_buffer("tau", tau)  # (B,)

    @property
    def max_delay(self) -> float:
        return float(self.tau.detach().max())

    def forward(self, t: Tensor) -> Tensor:
        """tau(t): (B,)."""
        return self.tau

    def rate(self, t: Tensor) -> Tensor:
        """taudot(t): (B,)."""
        return torch.zeros_like(self.tau)


class TimeVaryingDelay(nn.Module):
    """Time-varying delay tau_b(t) with known derivative (Assumption 3).

    Args:
        delay_fn: t (0-d tensor) -> tau(t), (B,).
        rate_fn: t -> taudot(t), (B,); taudot < 1 is required by the integral compensator.
        max_delay: an upper bound of tau(t) over the horizon (sizes the queue).
    """

    def __init__(self, delay_fn: Callable[[Tensor], Tensor], rate_fn: Callable[[Tensor], Tensor],
                 max_delay: float) -> None:
        super().__init__()
        if not (max_delay > 0 and math.isfinite(max_delay)):
            raise ValueError(f"max_delay: expected a positive finite bound, got {max_delay!r}")
        self.delay_fn, self.rate_fn, self._max_delay = delay_fn, rate_fn, float(max_delay)

    @property
    def max_delay(self) -> float:
        return self._max_delay

    def forward(self, t: Tensor) -> Tensor:
        return self.delay_fn(t)

    def rate(self, t: Tensor) -> Tensor:
        return self.rate_fn(t)
