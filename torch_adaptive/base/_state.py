"""Stateful modules: evolving states kept as buffers, packed by the simulator into the ODE state.

A :class:`StatefulModule` declares each of its states once, with a unique name and a (B, size)
initial value. The committed value is a buffer (saved by ``state_dict()``, moved by ``.to()``);
the right-hand side never writes it: the simulator packs the committed values into the ODE state,
integrates, and commits the final values back (a second run warm-starts).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

State = dict[str, Tensor]  # state name -> (B, size) view of the packed ODE state


class StatefulModule(nn.Module):
    """Base of every module with integrated states."""

    def __init__(self) -> None:
        super().__init__()
        self._state_names: list[str] = []

    def declare_state(self, name: str, initial: Tensor) -> None:
        """Declare a state ``name`` with initial value (B, size); the buffer ``name`` holds it."""
        if initial.ndim != 2:
            raise ValueError(f"{name}: expected a (B, size) initial value, got shape {tuple(initial.shape)}")
        self._state_names.append(name)
        self.register_buffer(name, initial.clone())
        self.register_buffer(f"{name}_initial", initial.clone())

    def own_state_layout(self) -> list[tuple[str, int]]:
        return [(name, getattr(self, name).shape[1]) for name in self._state_names]

    def lowrank_states(self) -> dict[str, tuple]:
        """States the integrator may carry in low-rank form (:mod:`torch_adaptive.control._lowrank`).

        name -> (regressor, leak sigma (B,), W^0) for each weight state whose law is the sigma-modification
        Wdot = a S - sigma (W - W^0) on a separable regressor (one with ``factors``). Such a module must
        accept a :class:`~torch_adaptive.control._lowrank.LowRankStage` in place of the (B, r) view of that state and
        then return a :class:`~torch_adaptive.control._lowrank.LowRankRate` as its derivative. Default: none.
        """
        return {}

    def reset_state(self) -> None:
        """Committed states back to their initial values."""
        for name in self._state_names:
            setattr(self, name, getattr(self, f"{name}_initial").clone())

    def set_initial(self, name: str, value: Tensor) -> None:
        """Change a state's initial (and committed) value, e.g. the filter initialisation of §7."""
        setattr(self, f"{name}_initial", value.clone())
        setattr(self, name, value.clone())


def full(batch: int, size: int, value, dtype: torch.dtype, device=None) -> Tensor:
    """A (B, size) tensor filled with ``value`` (a scalar or a (B,) tensor)."""
    val = torch.as_tensor(value, dtype=dtype, device=device)
    if val.ndim == 0:
        return torch.full((batch, size), float(val), dtype=dtype, device=device)
    return val.reshape(-1, 1).expand(batch, size).clone()
