"""The whole-steps rule, written once: a span ``a`` is on the RK4 grid of step ``dt`` when ``a / dt`` is a whole
number >= 1, to a relative tolerance of :data:`GRID_TOLERANCE` (spec §7: T, the recording interval, the metric
windows and the delays' sub-steps are whole numbers of steps). Every layer asks these functions; nothing here
imports torch.
"""

from __future__ import annotations

import math

GRID_TOLERANCE = 1e-9  # relative: a / dt is "whole" within this (of max(1, |a|))

MAX_STEPS = 2**53  # step counts beyond this are not exact in float64
RECORD_AT_LEAST = 0.05  # the default recording interval: the smallest multiple of dt >= this


def whole_steps(value: float, dt: float) -> int | None:
    """``value / dt`` as an int where it is a whole number >= 1 (within :data:`GRID_TOLERANCE`), else None."""
    ratio = value / dt
    if not math.isfinite(ratio) or abs(ratio) > MAX_STEPS:  # no int for it (round(inf) overflows)
        return None
    steps = round(ratio)
    if steps >= 1 and abs(steps * dt - value) <= GRID_TOLERANCE * max(1.0, abs(value)):
        return steps
    return None


def is_multiple(value: float, dt: float) -> bool:
    """Whether ``value`` is a whole number (>= 1) of steps ``dt`` (:func:`whole_steps`)."""
    return whole_steps(value, dt) is not None


def check_whole_steps(value: float, dt: float, name: str) -> int:
    """``value / dt`` as an int, or a ValueError naming ``name``: ``T=0.3: expected a whole number of steps
    dt=0.04 (7.5 steps)``."""
    steps = whole_steps(value, dt)
    if steps is None:
        raise ValueError(f"{name}={value:g}: expected a whole number of steps dt={dt:g} ({value / dt:g} steps)")
    return steps


def default_record_every(dt: float, at_least: float = RECORD_AT_LEAST) -> float:
    """The default recording interval: the smallest multiple of dt that is >= ``at_least`` (0.05)."""
    return max(1, math.ceil(at_least / dt - GRID_TOLERANCE)) * dt
