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


# ------------------------------------------------------------------------- the order-4 history (cubic_v)
SIDE_TOLERANCE = 1e-9  # relative to dt: a step whose start has t - tau(t) >= -1e-9 dt lies on the side s >= 0


def read_history_v(samples: Tensor, count: Tensor, history: Tensor, rows: Tensor, dt, t_query: Tensor,
                   pending: Tensor | None, after_zero: Tensor, saturate=None, k_break: Tensor | None = None) -> Tensor:
    """u(s) = sat(vtilde(s)) of the stored v for per-plant s (B,), spec §7 "An order-4 scheme" item 1.

    The (B, L) ring buffer holds v at grid points 0..count-1 (and ``pending``, v at index ``count``, for
    stages 2-4 of the step being taken: never for its stage 1). For t_j <= s < t_{j+1} the value is the
    4-point cubic Lagrange interpolant through t_{j-1}..t_{j+2}, shifted to the four newest nodes where
    t_{j+2} is not stored, and to nodes t >= 0 only: s = 0 is a known discontinuity of the history, never
    straddled by a stencil (fewer than 4 nodes, m < 4: the degree-(m - 1) interpolant). ``after_zero`` (B,)
    bool: the side of s = 0 the current step lies on (its start); False reads ``history`` (u_pre) at every
    stage of the step, True reads the interpolant at max(s, 0), saturated after the read by ``saturate``
    (v -> sat(v), (B,); None: a system without saturation). ``k_break`` (B,) float or None: the grid index
    of a second known discontinuity of the history (Example 2's load step, ``break_at_load_step``), which no
    stencil straddles either (:func:`stencil_bounds`).
    """
    position = torch.clamp(t_query / dt, min=0.0)  # (B,) s / dt, s >= 0 on the right side
    start, (f0, f1, f2, f3), nodes = history_stencil(samples, count, rows, torch.floor(position), pending, k_break)
    w = position - start  # position in the stencil, nodes at w = 0, 1, 2, 3
    # Newton's forward form on unit spacing, truncated to degree m - 1 (spec §7 item 1)
    d1 = torch.where(nodes > 1, f1 - f0, torch.zeros_like(f0))
    d2 = torch.where(nodes > 2, f2 - 2.0 * f1 + f0, torch.zeros_like(f0))
    d3 = torch.where(nodes > 3, f3 - 3.0 * f2 + 3.0 * f1 - f0, torch.zeros_like(f0))
    value = f0 + w * (d1 + (w - 1.0) * (0.5 * d2 + (w - 2.0) * d3 * (1 / 6)))
    if saturate is not None:
        value = saturate(value)  # (2): sat after the read, never of the stored samples
    return torch.where(after_zero, value, history)


def step_side(t_start_of_step: Tensor, tau: Tensor, dt) -> Tensor:
    """(B,) bool: the step starting at t_k lies on the side s = t - tau(t) >= 0 of the history's jump (§7)."""
    return t_start_of_step - tau >= -SIDE_TOLERANCE * dt


def stencil_bounds(segment: Tensor, newest: Tensor, k_break: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """(first node, node count m <= 4) of the history cubic on [t_j, t_{j+1}], j = ``segment`` (B,) float.

    The nodes t_{j-1}..t_{j+2}, shifted to the newest (index ``newest``, 0-d) where t_{j+2} is not stored and to
    t >= 0 (spec §7 item 1); with ``k_break`` (B,) (``break_at_load_step``): nodes <= t_{k_break} for
    j < k_break and >= t_{k_break} for j >= k_break, so that no stencil mixes samples across the load step.
    Without a break m is 0-d, with one (B,).
    """
    if k_break is None:
        start = torch.minimum(torch.clamp(segment - 1, min=0.0), torch.clamp(newest - 3, min=0).to(segment.dtype))
        return start, torch.clamp(newest + 1, max=4)
    top = newest.to(segment.dtype)
    right = segment >= k_break
    lo = torch.where(right, k_break, torch.zeros_like(k_break))
    hi = torch.where(right, top, torch.minimum(top, k_break))
    start = torch.minimum(torch.maximum(segment - 1, lo), torch.maximum(hi - 3, lo))  # clip(j - 1, lo, hi - 3)
    return start, torch.clamp(hi - lo + 1, max=4)


def history_stencil(samples: Tensor, count: Tensor, rows: Tensor, segment: Tensor, pending: Tensor | None,
                    k_break: Tensor | None = None):
    """The nodes of the history cubic on [t_j, t_{j+1}], j = ``segment`` (B,) (spec §7 item 1).

    Returns (start (B,) float, the four node values (B,) each, m the usable nodes (0-d, or (B,) with
    ``k_break``)): nodes start..start + m - 1 (:func:`stencil_bounds`; ``pending``: v at index ``count``);
    values beyond m are 0 or unused.
    """
    capacity = samples.shape[1]
    newest = count if pending is not None else count - 1  # 0-d: index of the newest node
    start, nodes = stencil_bounds(segment, newest, k_break)
    first = start.long()

    def node(i: int) -> Tensor:  # v at grid index first + i, (B,)
        index = first + i
        stored = samples[rows, torch.remainder(index, capacity)]
        if pending is not None:
            stored = torch.where(index == count, pending, stored)
        return torch.where(index <= newest, stored, torch.zeros_like(stored))

    return start, (node(0), node(1), node(2), node(3)), nodes
