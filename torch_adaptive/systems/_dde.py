"""A linear scalar delay differential equation as a delay system, for validating the simulator.

    y'(t) = a y(t) + b y(t - tau),   y(s) = history for s <= 0

It has the same members as a :class:`~torch_adaptive.control._closed_loop.ClosedLoop` (``batch``, ``delay``,
``history``, ``pack``, ``commit``, ``evaluate``, ``pushed_signal``): the signal pushed into the delay
queue is y itself. ``a = 0, b = -1, tau = 1, history = 1`` is the classic y' = -y(t - 1).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..base._checks import check_batch_size, check_float_dtype, per_plant
from ._delays import ConstantDelay


class LinearDDE(nn.Module):
    """y' = a y + b y(t - tau) for B plants, each with its own a, b, tau (all (B,) buffers).

    Args:
        a, b: coefficients (scalars or (B,)). delay: tau (scalar or (B,)), or a delay model.
        history: y(s) for s <= 0 (also y(0)), one number for every plant. batch: B.

    Raises:
        TypeError, ValueError: naming the argument (a, b, tau of a wrong shape or not finite, a history that
            is not one finite number, a batch that is not an integer >= 1, a dtype that is not floating).
    """

    def __init__(self, a=0.0, b=-1.0, delay=1.0, history: float = 1.0, batch: int = 1,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        batch = check_batch_size(batch)
        check_float_dtype(dtype)
        self.batch = batch
        self.history = _history(history)
        self.register_buffer("a", per_plant(a, batch, dtype, "a"))
        self.register_buffer("b", per_plant(b, batch, dtype, "b"))
        self.delay = delay if isinstance(delay, nn.Module) else ConstantDelay(delay, batch, dtype)
        self.register_buffer("y", torch.full((batch, 1), float(history), dtype=dtype))

    def pack(self) -> Tensor:
        return self.y.clone()

    def commit(self, state: Tensor) -> None:
        self.y = state.clone()

    def evaluate(self, t: Tensor, state: Tensor, y_delayed: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        y = state[:, 0]
        dy = self.a * y + self.b * y_delayed  # y' = a y + b y(t - tau)
        return dy[:, None], {"y": y, "u": y, "y_delayed": y_delayed}

    def pushed_signal(self, signals: dict[str, Tensor]) -> Tensor:
        return signals["u"]


def _history(value) -> float:
    """y(s), s <= 0: one finite number (or a one-element tensor) for every plant."""
    expected = "expected one number y(s), s <= 0, for every plant"
    if value is None or isinstance(value, (str, bytes, bool)):
        raise TypeError(f"history: {expected}, got {value!r} ({type(value).__name__})")
    try:
        history = float(value)
    except (TypeError, ValueError, RuntimeError):
        shape = tuple(getattr(value, "shape", ()))
        raise TypeError(f"history: {expected}, got {type(value).__name__} of shape {shape}") from None
    if not math.isfinite(history):
        raise ValueError(f"history: expected a finite y(s), s <= 0, got {history!r}")
    return history
