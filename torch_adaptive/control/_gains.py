"""The last-step gain: how v is formed from M (spec §5, §8(c2)).

:class:`RegularizedInverseGain` is the paper's singularity-free inverse Hhat/(Hhat^2 + vartheta),
eq. (71), with the lambda residual of (63); :class:`NussbaumLastStepGain` replaces it by a second
Nussbaum gain (variant ``nussbaum_last_step``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule, full
from ._nussbaum import NussbaumFunction


class RegularizedInverseGain(nn.Module):
    """v = -Hhat/(Hhat^2 + vartheta) M - taudot u(t-tau) - beta lambda sign(Hhat), eq. (71).

    Args:
        singular_eps: vartheta > 0, (B,). sat_aux_decay: beta, (B,).
    """

    def __init__(self, singular_eps: Tensor, sat_aux_decay: Tensor) -> None:
        super().__init__()
        self.register_buffer("singular_eps", singular_eps.clone())  # vartheta
        self.register_buffer("sat_aux_decay", sat_aux_decay.clone())  # beta

    def control(self, M: Tensor, h_hat: Tensor, lam: Tensor, predictor_rate: Tensor, z_n: Tensor,
                s: State) -> tuple[Tensor, Tensor, State, dict[str, Tensor]]:
        """Return v (71), the lambda residual of (63) (without the saturation feedback), derivatives, signals."""
        denom = h_hat**2 + self.singular_eps
        v = -h_hat / denom * M - predictor_rate - self.sat_aux_decay * lam * torch.sign(h_hat)  # (71)
        residual = self.singular_eps / denom * M - self.sat_aux_decay * h_hat.abs() * lam  # (63)
        return v, residual, {}, {}


class NussbaumLastStepGain(StatefulModule):
    """Variant c2: beta_n = M + beta lambda + Hhat taudot u(t-tau), v = N(zeta_2) beta_n (spec §8(c2)).

    State ``zeta_last`` (zeta_2), tuned by zeta_2dot = z_n beta_n / K_2; lambdadot = -beta lambda + ...

    Args:
        nussbaum: N. nussbaum_rate: K_2, (B,). sat_aux_decay: beta, (B,). batch: B.
    """

    def __init__(self, nussbaum: NussbaumFunction, nussbaum_rate: Tensor, sat_aux_decay: Tensor,
                 batch: int) -> None:
        super().__init__()
        self.nussbaum = nussbaum
        self.register_buffer("nussbaum_rate", nussbaum_rate.clone())  # K_2
        self.register_buffer("sat_aux_decay", sat_aux_decay.clone())  # beta
        self.declare_state("zeta_last", full(batch, 1, 0.0, nussbaum_rate.dtype))

    def control(self, M: Tensor, h_hat: Tensor, lam: Tensor, predictor_rate: Tensor, z_n: Tensor,
                s: State) -> tuple[Tensor, Tensor, State, dict[str, Tensor]]:
        zeta_2 = s["zeta_last"][:, 0]
        beta_n = M + self.sat_aux_decay * lam + h_hat * predictor_rate  # §8(c2)
        gain = self.nussbaum(zeta_2)
        v = gain * beta_n  # §8(c2)
        residual = -self.sat_aux_decay * lam  # §8(c2)
        derivs = {"zeta_last": (z_n * beta_n / self.nussbaum_rate)[:, None]}
        return v, residual, derivs, {"zeta2": zeta_2, "nussbaum2": gain}
