"""Reference signals y_r(t) with their derivatives, as differentiable torch functions of t.

A reference maps a 0-d time tensor to (y_r, ydot_r), each broadcastable to (B,). Being plain
torch functions of t, their higher derivatives (yddot_r for ``no_dsc``) come from forward-mode AD.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class ConstantReference(nn.Module):
    """y_r = value (Example 2: 1.15 mol/L), ydot_r = 0."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = float(value)

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        y_ref = self.value + 0 * t
        return y_ref, 0 * t


class SineReference(nn.Module):
    """y_r = amplitude * sin(frequency t + phase); Example 1: cos t (phase pi/2)."""

    def __init__(self, amplitude: float = 1.0, frequency: float = 1.0, phase: float = 0.0) -> None:
        super().__init__()
        self.amplitude, self.frequency, self.phase = float(amplitude), float(frequency), float(phase)

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        arg = self.frequency * t + self.phase
        return self.amplitude * torch.sin(arg), self.amplitude * self.frequency * torch.cos(arg)


class CosineReference(SineReference):
    """y_r = cos t (Example 1), ydot_r = -sin t."""

    def __init__(self) -> None:
        super().__init__(1.0, 1.0, 0.0)

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        return torch.cos(t), -torch.sin(t)
