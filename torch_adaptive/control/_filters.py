"""How the controller obtains omega_i and omegadot_i: the DSC first-order filter (27), or none.

Both parts answer ``track(i, alpha_prev, s, exact_rate) -> (omega_i, omegadot_i)``:
:class:`FirstOrderFilter` is the dynamic surface control of the paper; :class:`ExactDerivative`
is conventional backstepping (variant ``no_dsc``), omega_i := alpha_{i-1} with its total time
derivative from forward-mode AD (``exact_rate``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule


class FirstOrderFilter(StatefulModule):
    """DSC filters, eq. (27): pi_i omegadot_i + omega_i = alpha_{i-1}, 2 <= i <= n.

    State ``filtered_ctrl``: omega_2..omega_n, (B, n-1) (initialised to alpha_{i-1}(0), spec §7).

    Args:
        order: n. batch: B.
        filter_tau: pi_2..pi_n, (n-1,) or (B, n-1), each > 0.
    """

    def __init__(self, order: int, batch: int, filter_tau, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        pi = torch.as_tensor(filter_tau, dtype=dtype)
        if pi.ndim <= 1:
            pi = pi.reshape(1, -1).expand(batch, -1)
        if pi.shape != (batch, order - 1):
            raise ValueError(f"filter_tau: expected shape ({order - 1},) or ({batch}, {order - 1}), "
                             f"got {tuple(pi.shape)}")
        if not bool((pi > 0).all()):
            raise ValueError(f"pi_2..pi_n (filter_tau): expected time constants > 0, got {pi.min().item()}")
        self.register_buffer("filter_tau", pi.clone())  # pi_i, (B, n-1)
        self.declare_state("filtered_ctrl", torch.zeros(batch, order - 1, dtype=dtype))

    def track(self, i: int, alpha_prev: Tensor, s: State, exact_rate: Callable[[], Tensor]) -> tuple[Tensor, Tensor]:
        omega = s["filtered_ctrl"][:, i - 2]
        return omega, (alpha_prev - omega) / self.filter_tau[:, i - 2]  # (27)

    def derivatives(self, omega_dot: dict[int, Tensor]) -> State:
        return {"filtered_ctrl": torch.stack([omega_dot[i] for i in sorted(omega_dot)], dim=1)}


class ExactDerivative(nn.Module):
    """No filter (variant ``no_dsc``): omega_i := alpha_{i-1}, omegadot_i := d alpha_{i-1}/dt (§8(b)).

    Not compilable: torch.compile cannot trace the nested ``torch.func.jvp`` (the simulator's
    ``"auto"`` path then stays eager).
    """

    compilable = False

    def track(self, i: int, alpha_prev: Tensor, s: State, exact_rate: Callable[[], Tensor]) -> tuple[Tensor, Tensor]:
        return alpha_prev, exact_rate()

    def derivatives(self, omega_dot: dict[int, Tensor]) -> State:
        return {}
