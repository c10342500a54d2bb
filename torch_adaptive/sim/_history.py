"""The delay history: the tensor queue for u(t - tau(t)) and its interpolation (spec §7).

The queue stores the saturated control at grid points t_k = k dt (the stage-1 value of each step),
in a preallocated (B, L) ring buffer; any Runge-Kutta stage time s reads u(s - tau_b(s)) by linear
interpolation between grid samples, with u = u_pre at the grid points before t = 0.
"""

from __future__ import annotations

import math
import numbers

import torch
from torch import Tensor, nn

from ..base._checks import TAU, check_batch_size, check_float_dtype, per_plant
from ..systems._delays import TimeVaryingDelay


def check_delay_on_grid(delay: nn.Module, t_grid: Tensor, dt: float, capacity: int) -> None:
    """Validate tau(t) on the integration grid before any work (spec §7: tau >= dt).

    Raises:
        ValueError: naming ``tau`` (the input delay) and the first offending value.
    """
    times = t_grid if isinstance(delay, TimeVaryingDelay) else t_grid[:1]
    for t in times:
        tau = delay(t)
        rate = delay.rate(t)
        if not bool(torch.isfinite(tau).all()):
            raise ValueError(f"{TAU}: expected finite tau(t), got NaN/inf at t={float(t)}")
        if bool((tau < dt * (1 - 1e-9)).any()):
            raise ValueError(
                f"{TAU}: expected tau(t) >= dt = {dt} (the queue holds grid samples and the stage at t+dt "
                f"reads t+dt-tau), got tau={float(tau.min())} at t={float(t)}"
            )
        if bool((tau > (capacity - 2) * dt).any()) or bool((tau > delay.max_delay * (1 + 1e-12)).any()):
            raise ValueError(
                f"{TAU}: tau(t)={float(tau.max())} at t={float(t)} is longer than the queue "
                f"({capacity} slots of dt={dt}, max_delay={delay.max_delay})"
            )
        if bool((rate >= 1).any()):
            raise ValueError(f"{TAU}: expected taudot(t) < 1, got {float(rate.max())} at t={float(t)}")


class DelayLine(nn.Module):
    """Preallocated (B, L) ring buffer of the saturated control at grid points t_k = k dt.

    ``push`` is called once per step, from the solver's ``callback_step`` (never inside the
    right-hand side); ``read`` is pure and may be called at any stage time.

    Args:
        batch: B.
        dt: the grid step.
        max_delay: the largest delay to serve; L = ceil(max_delay / dt) + 3 slots.
        history: u_pre, the value of u before t = 0 (scalar or (B,)).
        capacity: slots L (default: ceil(max_delay / dt) + 3, the fewest that serve the delay); more slots
            change nothing but the buffer's shape (the simulator rounds L up so that one compiled step
            serves many steps dt).
    """

    def __init__(self, batch: int, dt: float, max_delay: float, history=0.0,
                 dtype: torch.dtype = torch.float64, device=None, capacity: int | None = None) -> None:
        super().__init__()
        batch = check_batch_size(batch)
        check_float_dtype(dtype)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: expected a positive finite step, got {dt!r}")
        if not (max_delay >= 0 and math.isfinite(max_delay)):
            raise ValueError(f"max_delay: expected a finite delay >= 0, got {max_delay!r}")
        self.dt = float(dt)
        needed = int(math.ceil(max_delay / dt)) + 3
        if capacity is not None and (isinstance(capacity, bool) or not isinstance(capacity, numbers.Integral)):
            raise TypeError(f"capacity: expected an integer number of slots, got {capacity!r}")
        if capacity is not None and capacity < needed:
            raise ValueError(f"capacity: expected at least {needed} slots for max_delay={max_delay}, dt={dt}, "
                             f"got {capacity}")
        self.capacity = needed if capacity is None else int(capacity)
        u_pre = per_plant(history, batch, dtype, "history (u_pre)", device=device)
        self.register_buffer("history", u_pre)  # (B,)
        self.register_buffer("samples", u_pre[:, None].repeat(1, self.capacity))  # (B, L)
        self.register_buffer("count", torch.zeros((), dtype=torch.long, device=device))  # samples pushed
        self.register_buffer("_rows", torch.arange(batch, device=device))

    def reset(self) -> None:
        """Empty the queue (u = u_pre everywhere)."""
        self.samples.copy_(self.history[:, None].expand_as(self.samples))
        self.count.zero_()

    def push(self, u: Tensor) -> None:
        """Store u(t_k), (B,), at grid index k = count."""
        self.samples[:, int(self.count) % self.capacity] = u
        self.count += 1

    def read(self, t_query: Tensor, pending: Tensor | None = None) -> Tensor:
        """u(t_query) for per-plant query times (B,), by linear interpolation (spec §7).

        ``pending``, if given, is the sample at grid index ``count`` (u(t_k) of the step being
        taken, not pushed yet); see :func:`read_queue`.
        """
        return read_queue(self.samples, self.count, self.history, self._rows, self.dt, t_query, pending)


def read_queue(samples: Tensor, count: Tensor, history: Tensor, rows: Tensor, dt: float, t_query: Tensor,
               pending: Tensor | None = None) -> Tensor:
    """Pure read of a (B, L) ring buffer holding grid samples 0..count-1 (spec §7).

    The grid samples at negative times are u_pre (``history``), so between -dt and 0 the value
    ramps from u_pre to u(0) (the reading that reproduces the spec's reference numbers). A query
    that is a grid point up to rounding (t_k - tau with tau a multiple of dt) reads exactly that
    sample. Past the newest sample: ``pending`` (the sample at index ``count``) if given, else the
    newest one (reached only with weight ~0, at s = t_k exactly, through rounding).
    """
    capacity = samples.shape[1]
    position = t_query / dt  # (B,)
    nearest = torch.round(position)
    position = torch.where((position - nearest).abs() < 1e-7, nearest, position)
    k0 = torch.floor(position)
    frac = position - k0
    newest = count if pending is not None else count - 1
    k0l = torch.minimum(k0.long(), newest)
    k1l = torch.minimum(k0l + 1, newest)

    def sample(k: Tensor) -> Tensor:
        stored = samples[rows, torch.remainder(k, capacity)]
        if pending is not None:
            stored = torch.where(k == count, pending, stored)
        return torch.where(k < 0, history, stored)

    u0, u1 = sample(k0l), sample(k1l)
    return u0 + frac * (u1 - u0)
