"""Delay compensation (integral state I, eqs. (26), (64), (66), (74)) and saturation compensation
(the auxiliary lambda system, eq. (63)), each as a part with a "none" alternative (spec §8 d, e, e2).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ._state import State, StatefulModule, full
from .lowrank import LowRankRate, LowRankStage
from .observer import ObserverApproximations
from .rbf import GridRBF, RBFApproximator, sigma_modification


class IntegralDelayCompensator(StatefulModule):
    r"""Integral compensation of the input delay: I(t) = int_{t-tau}^t u(s) ds (spec §2, §5).

    Enters z_n as + Hhat I (26), C_H as (Wdot_H^T S_H) I (64), and M through the W_S network
    approximating the rest of d(Hhat I)/dt (66), (74). States: ``delay_integral`` (I) and, with
    ``residual="network"``, ``w_delay_comp`` (W_S on psi = [y, Xhat_2..Xhat_n, Hhat, I]).

    Args:
        order: n. batch: B.
        lo, hi, width, nodes_per_dim: the grid of the W_S network (4^(n+2) nodes by default).
        adapt_gain: gamma_S, (B,). leak: sigma, (B,). weights_ref: W^0. weights_init: W_S(0).
        residual: ``"network"`` (W_S, the paper) or ``"exact"`` (variant ``exact_hdot``, §8(f5)).
        ch_form: ``"adapted"`` ((Wdot_H^T S_H) I, (64)) or ``"literal"`` (Hhat I, (91); ``CH_hatI``).
    """

    def __init__(self, order: int, batch: int, lo: float, hi: float, width: float, nodes_per_dim: int,
                 adapt_gain: Tensor, leak: Tensor, weights_ref: float, weights_init=0.0,
                 residual: str = "network", ch_form: str = "adapted", dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if residual not in ("network", "exact"):
            raise ValueError(f"residual: expected 'network' or 'exact', got {residual!r}")
        if ch_form not in ("adapted", "literal"):
            raise ValueError(f"ch_form: expected 'adapted' or 'literal', got {ch_form!r}")
        self.order, self.residual, self.ch_form = order, residual, ch_form
        self.declare_state("delay_integral", full(batch, 1, 0.0, dtype))  # I(0) = tau(0) u_pre
        if residual == "network":
            regressor = GridRBF(order + 2, lo, hi, width, nodes_per_dim, dtype=dtype)
            self.net = RBFApproximator(regressor, "w_delay_comp", batch, weights_init, weights_ref)
            self.register_buffer("adapt_gain", adapt_gain.clone())  # gamma_S
            self.register_buffer("leak", leak.clone())  # sigma

    def lowrank_states(self) -> dict[str, tuple]:
        """W_S (74) is a sigma-modified network on a separable grid: the integrator may carry it in low rank."""
        if self.residual != "network" or not self.net.regressor.separable:
            return {}
        return {"w_delay_comp": (self.net.regressor, self.leak, self.net.weights_ref)}

    def integral(self, s: State) -> Tensor:
        return s["delay_integral"][:, 0]

    def surface_term(self, h_hat: Tensor, integral: Tensor) -> Tensor:
        return h_hat * integral  # + Hhat I in z_n (26)

    def ch_term(self, dw_input_gain: Tensor, basis_input_gain: Tensor, h_hat: Tensor, integral: Tensor) -> Tensor:
        if self.ch_form == "literal":
            return h_hat * integral  # (91), variant CH_hatI
        return (dw_input_gain * basis_input_gain).sum(-1) * integral  # (Wdot_H^T S_H) I, (64)

    def predictor_rate(self, taudot: Tensor, u_delayed: Tensor) -> Tensor:
        return taudot * u_delayed  # the taudot u(t - tau) term of (71)

    def residual_term(self, y: Tensor, obs: ObserverApproximations, w_input_gain: Tensor, x_hat_dot: Tensor,
                      h_hat: Tensor, integral: Tensor, s: State) -> tuple[Tensor, Tensor | None]:
        """The M term for d(Hhat)/dt I not in C_H: W_S^T S_S(psi) (66), or exactly (§8(f5)); and S_S."""
        n = self.order
        if self.residual == "exact":
            z = obs.inputs[n]  # Z = [y, Xhat_2..Xhat_n]
            z_dot = x_hat_dot  # Zdot = [Xhatdot_1 (for ydot, f5), Xhatdot_2..Xhatdot_n]
            grad = obs.regressors[n].basis_grad(z, obs.bases[n])  # dS_H/dZ, (B, r, n)
            s_dot = (grad * z_dot[:, None, :]).sum(-1)  # dS_H/dt, (B, r)
            return (w_input_gain * s_dot).sum(-1) * integral, None  # W_H^T Sdot_H I
        psi = torch.cat([y[:, None], s["x_hat"][:, 1:n], h_hat[:, None], integral[:, None]], dim=1)  # (R3)
        weights = s["w_delay_comp"]
        if isinstance(weights, LowRankStage):  # the integrator's low-rank stage value (lowrank.py)
            factors = self.net.regressor.factors(psi)  # S_S(psi) = s_1 (x) ... (x) s_{n+2}, each (q, B)
            return weights.dot(factors), factors  # W_S^T S_S (66)
        basis = self.net.regressor.basis(psi)  # S_S(psi), (B, 4^(n+2))
        return self.net(weights, basis), basis  # W_S^T S_S (66)

    def derivatives(self, z_n: Tensor, basis: Tensor | None, u: Tensor, u_delayed: Tensor, taudot: Tensor,
                    s: State) -> State:
        derivs = {"delay_integral": (u - (1 - taudot) * u_delayed)[:, None]}  # Idot
        if self.residual == "network" and isinstance(s["w_delay_comp"], LowRankStage):
            derivs["w_delay_comp"] = LowRankRate(self.adapt_gain * z_n, basis)  # (74); -sigma (W_S - W^0) implied
        elif self.residual == "network":
            derivs["w_delay_comp"] = sigma_modification(s["w_delay_comp"], basis, z_n, self.adapt_gain, self.leak,
                                                        self.net.weights_ref)  # (74)
        return derivs


class NoDelayCompensation(StatefulModule):
    """Variant ``no_delay_comp`` (§8(d)): no Hhat I in z_n, C_H = Fhat_n + k_n e_1, no W_S, no taudot term.

    I is still integrated (state ``delay_integral``) so that it can be reported.
    """

    def __init__(self, batch: int, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.declare_state("delay_integral", full(batch, 1, 0.0, dtype))

    def integral(self, s: State) -> Tensor:
        return s["delay_integral"][:, 0]

    def surface_term(self, h_hat: Tensor, integral: Tensor) -> Tensor:
        return torch.zeros_like(h_hat)

    def ch_term(self, dw_input_gain: Tensor, basis_input_gain: Tensor, h_hat: Tensor, integral: Tensor) -> Tensor:
        return torch.zeros_like(h_hat)

    def predictor_rate(self, taudot: Tensor, u_delayed: Tensor) -> Tensor:
        return torch.zeros_like(u_delayed)

    def residual_term(self, y, obs, w_input_gain, x_hat_dot, h_hat, integral, s) -> tuple[Tensor, None]:
        return torch.zeros_like(h_hat), None

    def derivatives(self, z_n, basis, u, u_delayed, taudot, s) -> State:
        return {"delay_integral": (u - (1 - taudot) * u_delayed)[:, None]}


class AuxiliarySystem(StatefulModule):
    """The auxiliary lambda system, eq. (63): lambdadot = residual + Hhat (u - v).

    ``saturation_feedback=False`` drops Hhat (u - v) (variant ``no_sat_comp``, §8(e)).
    State ``sat_aux`` (lambda; ``lambda`` is reserved in Python).
    """

    def __init__(self, batch: int, saturation_feedback: bool = True, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.saturation_feedback = saturation_feedback
        self.declare_state("sat_aux", full(batch, 1, 0.0, dtype))

    def value(self, s: State) -> Tensor:
        return s["sat_aux"][:, 0]

    def derivatives(self, residual: Tensor, h_hat: Tensor, u: Tensor, v: Tensor) -> State:
        lam_dot = residual + h_hat * (u - v) if self.saturation_feedback else residual  # (63)
        return {"sat_aux": lam_dot[:, None]}


class NoAuxiliarySystem(nn.Module):
    """Variant ``no_lambda`` (§8(e2)): lambda = 0, no state."""

    def value(self, s: State) -> Tensor:
        return torch.zeros_like(s["x_hat"][:, 0])

    def derivatives(self, residual: Tensor, h_hat: Tensor, u: Tensor, v: Tensor) -> State:
        return {}
