"""Comparator ``multi_nussbaum`` (spec §8(c)): state-feedback DSC backstepping with one Nussbaum gain
per unknown control coefficient, in the style of refs [11, 13, 29].

Built from the same parts as the proposed scheme (RBF approximators, sigma-modification laws, DSC
filters, saturation). It measures every state x_1..x_n (more information than the observer-based
design) and has no observer, no coordinate change, no lambda system and no integral term.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..base._state import State, StatefulModule, full
from ._actuator import Saturation
from ._controller import Measurements
from ._filters import FirstOrderFilter
from ._nussbaum import NussbaumFunction
from ._rbf import GridRBF, RBFApproximator, sigma_modification


class MultiNussbaumController(StatefulModule):
    """n Nussbaum gains N(zeta_1), ..., N(zeta_n), spec §8(c).

    States: ``zetas`` (zeta_1..zeta_n), ``w_step1`` (W_s1 on x_1), ``w_sf_i`` (W_i on x_1..x_i,
    2 <= i <= n) and the filter's ``filtered_ctrl`` (omega_2..omega_n).

    Args:
        order: n. batch: B.
        step1_regressor: S_s1 on [x_1]. lo, hi, width, nodes_per_dim: grids of the W_i networks.
        dsc_filter: the DSC filters (27). nussbaum: N. saturation: the actuator.
        surface_gain: C_i, (B, n). nussbaum_rates: K_1..K_n, (B, n). leak: sigma, (B,).
        adapt_gain: gamma_s1 for step 1 then gamma_2..gamma_n, (B, n).
        w_step1_init, w_init: W_s1(0), W_i(0). weights_ref: W^0.
    """

    def __init__(self, order: int, batch: int, step1_regressor: GridRBF, lo: float, hi: float, width: float,
                 nodes_per_dim: int, dsc_filter: FirstOrderFilter, nussbaum: NussbaumFunction,
                 saturation: Saturation, surface_gain: Tensor, nussbaum_rates: Tensor, leak: Tensor,
                 adapt_gain: Tensor, w_step1_init=0.0, w_init=0.0, weights_ref: float = 0.0) -> None:
        super().__init__()
        dtype = surface_gain.dtype
        self.order, self.nussbaum, self.dsc_filter, self.saturation = order, nussbaum, dsc_filter, saturation
        self.weights_ref = float(weights_ref)
        self.step1_net = RBFApproximator(step1_regressor, "w_step1", batch, w_step1_init, weights_ref)
        self.nets = torch.nn.ModuleDict({
            str(i): RBFApproximator(GridRBF(i, lo, hi, width, nodes_per_dim, dtype=dtype), f"w_sf_{i}", batch,
                                    w_init, weights_ref)
            for i in range(2, order + 1)
        })
        self.register_buffer("surface_gain", surface_gain.clone())  # C_i, (B, n)
        self.register_buffer("nussbaum_rates", nussbaum_rates.clone())  # K_i, (B, n)
        self.register_buffer("leak", leak.clone())  # sigma, (B,)
        self.register_buffer("adapt_gain", adapt_gain.clone())  # gamma_s1, gamma_2..gamma_n, (B, n)
        self.declare_state("zetas", full(batch, order, 0.0, dtype))

    def _virtual_controls(self, t: Tensor, x: Tensor, s: State, m: Measurements, upto: int):
        n, C = self.order, self.surface_gain
        y_ref, y_ref_dot = m.reference(t)
        zetas = s["zetas"]
        z, beta, alpha, omega_dot, bases, f_hat = {}, {}, {}, {1: y_ref_dot + 0 * x[:, 0]}, {}, {}
        z[1] = x[:, 0] - y_ref  # z_1 = y - y_r
        bases[1] = self.step1_net.regressor.basis(x[:, :1])  # S_s1(x_1)
        f_hat[1] = self.step1_net(s["w_step1"], bases[1])
        for i in range(1, upto + 1):
            if i >= 2:
                omega, omega_dot[i] = self.dsc_filter.track(i, alpha[i - 1], s, None)  # (27)
                z[i] = x[:, i - 1] - omega
                bases[i] = self.nets[str(i)].regressor.basis(x[:, :i])  # S_i(x_1..x_i)
                f_hat[i] = self.nets[str(i)](s[f"w_sf_{i}"], bases[i])
            plus = 5 if i < n else 3
            beta[i] = (C[:, i - 1] + plus) * z[i] + f_hat[i] - omega_dot[i]  # §8(c) beta_i
            alpha[i] = self.nussbaum(zetas[:, i - 1]) * beta[i]  # alpha_i = N(zeta_i) beta_i; i = n: v
        return z, beta, alpha, omega_dot, bases

    def evaluate(self, m: Measurements, s: State) -> tuple[State, dict[str, Tensor]]:
        if m.x is None:
            raise ValueError("multi_nussbaum measures every state: Measurements.x is required")
        n = self.order
        z, beta, alpha, omega_dot, bases = self._virtual_controls(m.t, m.x, s, m, n)
        v = alpha[n]  # v = N(zeta_n) beta_n
        u = self.saturation(v)
        zeta_dot = torch.stack([z[i] * beta[i] / self.nussbaum_rates[:, i - 1] for i in range(1, n + 1)], dim=1)
        derivs: State = {"zetas": zeta_dot}
        derivs["w_step1"] = sigma_modification(s["w_step1"], bases[1], z[1], self.adapt_gain[:, 0], self.leak,
                                               self.weights_ref)
        for i in range(2, n + 1):
            derivs[f"w_sf_{i}"] = sigma_modification(s[f"w_sf_{i}"], bases[i], z[i], self.adapt_gain[:, i - 1],
                                                     self.leak, self.weights_ref)
        derivs.update(self.dsc_filter.derivatives({i: omega_dot[i] for i in range(2, n + 1)}))
        zetas = s["zetas"]
        zero = torch.zeros_like(v)
        signals = {
            "v": v, "u": u, "z1": z[1], "zn": z[n], "zeta": zetas[:, 0], "nussbaum": self.nussbaum(zetas[:, 0]),
            "zeta2": zetas[:, n - 1], "nussbaum2": self.nussbaum(zetas[:, n - 1]), "lambda": zero,
            "h_hat": zero, "I": zero, "M": zero,
        }
        return derivs, signals

    def initialize(self, t: Tensor, y: Tensor, s: State, m: Measurements) -> State:
        """omega_i(0) = alpha_{i-1}(0) sequentially (spec §8(c), §7)."""
        s = dict(s)
        for i in range(2, self.order + 1):
            alpha = self._virtual_controls(t, m.x, s, m, i - 1)[2][i - 1]
            omega = s["filtered_ctrl"].clone()
            omega[:, i - 2] = alpha
            s["filtered_ctrl"] = omega
        return s
