"""What one fused step carries from t_k to t_{k+1}: a named tuple instead of seven positional tensors.

Every fused step (:mod:`._step`: the dense and low-rank Runge-Kutta steps, :mod:`._order4`: the order-4 scheme)
is ``step(k, t_start, windows, carry) -> (carry, signals)``. A named tuple is a pytree, so ``torch.compile``
traces it as its tensors; :meth:`StepCarry.flat` and :meth:`StepCarry.of_flat` are the flat form that the
compiled call and the checkpointed chunks pass (the order of :attr:`StepCarry.metrics`' keys fixed by the caller).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from torch import Tensor

CARRIED = 5  # the tensors before the metrics in the flat form: state, samples, count, active, t_div


class StepCarry(NamedTuple):
    """The loop's state between two steps (B plants, N states, R queue rows, L queue slots)."""

    state: Tensor  # (N, B) the closed loop's state, feature-major (every per-plant signal a contiguous row)
    samples: Tensor  # (R, L) the delay queue's ring buffer of pushed signals (spec §7)
    count: Tensor  # () int64: samples pushed so far (the next push goes to slot count mod L)
    active: Tensor  # (B,) bool: plants not diverged (a diverged plant is frozen)
    t_div: Tensor  # (B,) the time a plant was flagged as diverged, NaN while bounded
    metrics: dict[str, Tensor]  # the running metric accumulators (spec §9), (B,) each

    def flat(self, keys: Sequence[str]) -> tuple[Tensor, ...]:
        """``(state, samples, count, active, t_div, *metrics[key] for key in keys)``."""
        return (self.state, self.samples, self.count, self.active, self.t_div, *(self.metrics[k] for k in keys))

    @classmethod
    def of_flat(cls, tensors: Sequence[Tensor], keys: Sequence[str]) -> StepCarry:
        """The inverse of :meth:`flat`."""
        return cls(*tensors[:CARRIED], dict(zip(keys, tensors[CARRIED:])))
