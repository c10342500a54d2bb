"""A linear scalar delay differential equation as a delay system, for validating the simulator.

    y'(t) = a y(t) + b y(t - tau),   y(s) = history for s <= 0

It has the same members as a :class:`~torch_adaptive.closed_loop.ClosedLoop` (``batch``, ``delay``,
``history``, ``pack``, ``commit``, ``evaluate``, ``pushed_signal``): the signal pushed into the delay
queue is y itself. ``a = 0, b = -1, tau = 1, history = 1`` is the classic y' = -y(t - 1).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .delay import ConstantDelay


class LinearDDE(nn.Module):
    """y' = a y + b y(t - tau) for B plants, each with its own a, b, tau (all (B,) buffers).

    Args:
        a, b: coefficients (scalars or (B,)). delay: tau (scalar or (B,)), or a delay model.
        history: y(s) for s <= 0 (also y(0)). batch: B.
    """

    def __init__(self, a=0.0, b=-1.0, delay=1.0, history: float = 1.0, batch: int = 1,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.batch = batch
        self.history = float(history)
        self.register_buffer("a", torch.as_tensor(a, dtype=dtype).expand(batch).clone())
        self.register_buffer("b", torch.as_tensor(b, dtype=dtype).expand(batch).clone())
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
