"""Nussbaum functions, Definition 1 and eq. (5), each with its derivative.

A Nussbaum function N satisfies limsup_{s->inf} (1/s) int_0^s N = +inf and
liminf = -inf. Lemma 1 of the paper asks for an even N (zeta^2 cos zeta, the nominal choice, R11).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass(frozen=True)
class NussbaumFunction:
    """A Nussbaum function N(zeta) and its derivative N'(zeta), both elementwise on tensors."""

    name: str
    value: Callable[[Tensor], Tensor]
    derivative: Callable[[Tensor], Tensor]
    even: bool

    def __call__(self, zeta: Tensor) -> Tensor:
        return self.value(zeta)


def _z2cos(z: Tensor) -> Tensor:
    return z**2 * torch.cos(z)  # N = zeta^2 cos zeta (R11)


def _z2cos_d(z: Tensor) -> Tensor:
    return 2 * z * torch.cos(z) - z**2 * torch.sin(z)


def _z2sin(z: Tensor) -> Tensor:
    return z**2 * torch.sin(z)  # variant f1, odd


def _z2sin_d(z: Tensor) -> Tensor:
    return 2 * z * torch.sin(z) + z**2 * torch.cos(z)


def _expcos(z: Tensor) -> Tensor:
    return torch.exp(z**2 / 2) * torch.cos(math.pi * z / 2)  # variant f2


def _expcos_d(z: Tensor) -> Tensor:
    return torch.exp(z**2 / 2) * (z * torch.cos(math.pi * z / 2) - math.pi / 2 * torch.sin(math.pi * z / 2))


NUSSBAUM_FUNCTIONS: dict[str, NussbaumFunction] = {
    "z2cos": NussbaumFunction("z2cos", _z2cos, _z2cos_d, even=True),
    "z2sin": NussbaumFunction("z2sin", _z2sin, _z2sin_d, even=False),
    "expcos": NussbaumFunction("expcos", _expcos, _expcos_d, even=True),
}


def nussbaum_function(name: str | NussbaumFunction) -> NussbaumFunction:
    """Look a Nussbaum function up by name ("z2cos", "z2sin", "expcos")."""
    if isinstance(name, NussbaumFunction):
        return name
    try:
        return NUSSBAUM_FUNCTIONS[name]
    except KeyError:
        raise ValueError(
            f"nussbaum: unknown Nussbaum function {name!r}; expected one of {sorted(NUSSBAUM_FUNCTIONS)}"
        ) from None
