"""What the simulator needs of a delay system, as :class:`typing.Protocol` s (checked with ``isinstance``).

:class:`DelaySystem` is required (the closed loop of :mod:`~torch_adaptive.control._closed_loop`, the linear
DDE of :mod:`~torch_adaptive.systems._dde`); the others are capabilities a system may add:

* :class:`HasDiscontinuities`: known jump times of its right-hand side (spec §7: Example 2's load step);
* :class:`WarmStartable`: a clock and an input history carried from one ``simulate`` call to the next;
* :class:`LowRankCapable`: states the fused step may carry in low rank (:mod:`~torch_adaptive.control._lowrank`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from torch import Tensor, nn


@runtime_checkable
class DelaySystem(Protocol):
    """A batch of B delay systems x' = f(t, x, u(t - tau(t))) with a pushed signal u (spec §7).

    Attributes:
        batch: B. delay: the delay module (``max_delay``, ``__call__(t) -> (B,)``).
        history: u(t) for t <= t_0 (a callable or a constant).
    """

    batch: int
    delay: nn.Module
    history: object

    def pack(self) -> Tensor:
        """The state, (B, N)."""

    def commit(self, state: Tensor) -> None:
        """Take ``state`` (B, N) as the system's state."""

    def evaluate(self, t: Tensor, state: Tensor, u_delayed: Tensor, *args, **kwargs):
        """(dstate/dt (B, N), signals {name: (B,)}) at time t."""

    def pushed_signal(self, signals: dict) -> Tensor:
        """The signal pushed into the delay queue at each grid point, (B,)."""


@runtime_checkable
class HasDiscontinuities(Protocol):
    """A system whose right-hand side jumps at known times (spec §7: held at the step's start)."""

    def discontinuities(self) -> Tensor | None:
        """The jump times (any shape; None: none)."""


@runtime_checkable
class WarmStartable(Protocol):
    """A system that continues from where the last ``simulate`` stopped (clock and input history)."""

    clock: object

    def store_input_history(self, queue, clock: float) -> None:
        """Keep the delay queue's content at the end of a run."""

    def restore_input_history(self, queue) -> None:
        """Load the kept history into a new run's queue."""


@runtime_checkable
class LowRankCapable(Protocol):
    """A system whose fused step may carry some states in low rank (see :mod:`torch_adaptive.control._lowrank`)."""

    supports_feature_major: bool

    def lowrank_states(self) -> dict:
        """State name -> its low-rank description."""
