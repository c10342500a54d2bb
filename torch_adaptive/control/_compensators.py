"""Delay compensation (integral state I, eqs. (26), (64), (66), (74)) and saturation compensation
(the auxiliary lambda system, eq. (63)), each as a part with a "none" alternative (spec §8 d, e, e2).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule, full
from ._lowrank import LowRankRate, LowRankStage
from ._observer import ObserverApproximations
from ._rbf import GridRBF, RBFApproximator, sigma_modification


class NetworkResidual(StatefulModule):
    r"""The part of d(Hhat I)/dt not in C_H, approximated by the network W_S on
    psi = [y, Xhat_2..Xhat_n, Hhat, I] (66), with the sigma-modified law (74). State ``w_delay_comp``.

    Args:
        order: n. batch: B.
        lo, hi, width, nodes_per_dim: the grid of S_S (4^(n+2) nodes by default).
        adapt_gain: gamma_S, (B,). leak: sigma, (B,). weights_ref: W^0. weights_init: W_S(0).
    """

    def __init__(self, order: int, batch: int, lo: float, hi: float, width: float, nodes_per_dim: int,
                 adapt_gain: Tensor, leak: Tensor, weights_ref: float, weights_init=0.0,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.order = order
        regressor = GridRBF(order + 2, lo, hi, width, nodes_per_dim, dtype=dtype)
        self.net = RBFApproximator(regressor, "w_delay_comp", batch, weights_init, weights_ref)
        self.register_buffer("adapt_gain", adapt_gain.clone())  # gamma_S
        self.register_buffer("leak", leak.clone())  # sigma

    def lowrank_states(self) -> dict[str, tuple]:
        """W_S (74) is a sigma-modified network on a separable grid: the integrator may carry it in low rank."""
        if not self.net.regressor.separable:
            return {}
        return {"w_delay_comp": (self.net.regressor, self.leak, self.net.weights_ref)}

    def term(self, y: Tensor, obs: ObserverApproximations, w_input_gain: Tensor, x_hat_dot: Tensor,
             h_hat: Tensor, integral: Tensor, s: State) -> tuple[Tensor, Tensor]:
        """W_S^T S_S(psi) (66) and S_S (or its factors, on the integrator's low-rank stage)."""
        n = self.order
        psi = torch.cat([y[:, None], s["x_hat"][:, 1:n], h_hat[:, None], integral[:, None]], dim=1)  # (R3)
        weights = s["w_delay_comp"]
        if isinstance(weights, LowRankStage):  # the integrator's low-rank stage value (lowrank.py)
            factors = self.net.regressor.factors(psi)  # S_S(psi) = s_1 (x) ... (x) s_{n+2}, each (q, B)
            return weights.dot(factors), factors  # W_S^T S_S (66)
        basis = self.net.regressor.basis(psi)  # S_S(psi), (B, 4^(n+2))
        return self.net(weights, basis), basis  # W_S^T S_S (66)

    def derivatives(self, z_n: Tensor, basis: Tensor, s: State) -> State:
        if isinstance(s["w_delay_comp"], LowRankStage):
            return {"w_delay_comp": LowRankRate(self.adapt_gain * z_n, basis)}  # (74); -sigma (W_S - W^0) implied
        return {"w_delay_comp": sigma_modification(s["w_delay_comp"], basis, z_n, self.adapt_gain, self.leak,
                                                   self.net.weights_ref)}  # (74)


class ExactResidual(nn.Module):
    """Variant ``exact_hdot`` (§8(f5)): the residual of (66) computed exactly, W_H^T Sdot_H I, with Zdot
    from the observer (no W_S network, no state)."""

    def __init__(self, order: int) -> None:
        super().__init__()
        self.order = order

    def term(self, y: Tensor, obs: ObserverApproximations, w_input_gain: Tensor, x_hat_dot: Tensor,
             h_hat: Tensor, integral: Tensor, s: State) -> tuple[Tensor, None]:
        n = self.order
        z = obs.inputs[n]  # Z = [y, Xhat_2..Xhat_n]
        z_dot = x_hat_dot  # Zdot = [Xhatdot_1 (for ydot, f5), Xhatdot_2..Xhatdot_n]
        grad = obs.regressors[n].basis_grad(z, obs.bases[n])  # dS_H/dZ, (B, r, n)
        s_dot = (grad * z_dot[:, None, :]).sum(-1)  # dS_H/dt, (B, r)
        return (w_input_gain * s_dot).sum(-1) * integral, None  # W_H^T Sdot_H I

    def derivatives(self, z_n: Tensor, basis: None, s: State) -> State:
        return {}


class AdaptedInputGainTerm(nn.Module):
    """The delay term of C_H as the paper adapts it: (Wdot_H^T S_H) I, eq. (64)."""

    def term(self, dw_input_gain: Tensor, basis_input_gain: Tensor, h_hat: Tensor, integral: Tensor) -> Tensor:
        return (dw_input_gain * basis_input_gain).sum(-1) * integral  # (64)


class LiteralInputGainTerm(nn.Module):
    """Variant ``CH_hatI`` (§8(f6)): the delay term of C_H read literally from (91), Hhat I."""

    def term(self, dw_input_gain: Tensor, basis_input_gain: Tensor, h_hat: Tensor, integral: Tensor) -> Tensor:
        return h_hat * integral  # (91)


class IntegralDelayCompensator(StatefulModule):
    r"""Integral compensation of the input delay: I(t) = int_{t-tau}^t u(s) ds (spec §2, §5).

    Enters z_n as + Hhat I (26), C_H through its ``ch_term`` part and M through its ``residual`` part,
    the rest of d(Hhat I)/dt (66), (74). State ``delay_integral`` (I), plus those of the residual part.

    Args:
        order: n. batch: B.
        residual: :class:`NetworkResidual` (W_S, the paper) or :class:`ExactResidual` (``exact_hdot``, §8(f5)).
        ch_term: :class:`AdaptedInputGainTerm` ((64)) or :class:`LiteralInputGainTerm` ((91); ``CH_hatI``).
    """

    def __init__(self, order: int, batch: int, residual: nn.Module, ch_term: nn.Module,
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.order = order
        self.declare_state("delay_integral", full(batch, 1, 0.0, dtype))  # I(0) = tau(0) u_pre
        self.residual, self.ch_form = residual, ch_term

    def integral(self, s: State) -> Tensor:
        return s["delay_integral"][:, 0]

    def surface_term(self, h_hat: Tensor, integral: Tensor) -> Tensor:
        return h_hat * integral  # + Hhat I in z_n (26)

    def ch_term(self, dw_input_gain: Tensor, basis_input_gain: Tensor, h_hat: Tensor, integral: Tensor) -> Tensor:
        return self.ch_form.term(dw_input_gain, basis_input_gain, h_hat, integral)  # (64) / (91)

    def predictor_rate(self, taudot: Tensor, u_delayed: Tensor) -> Tensor:
        return taudot * u_delayed  # the taudot u(t - tau) term of (71)

    def residual_term(self, y: Tensor, obs: ObserverApproximations, w_input_gain: Tensor, x_hat_dot: Tensor,
                      h_hat: Tensor, integral: Tensor, s: State) -> tuple[Tensor, Tensor | None]:
        """The M term for d(Hhat)/dt I not in C_H (66), and the basis its law needs."""
        return self.residual.term(y, obs, w_input_gain, x_hat_dot, h_hat, integral, s)

    def derivatives(self, z_n: Tensor, basis: Tensor | None, u: Tensor, u_delayed: Tensor, taudot: Tensor,
                    s: State) -> State:
        derivs = {"delay_integral": (u - (1 - taudot) * u_delayed)[:, None]}  # Idot
        derivs.update(self.residual.derivatives(z_n, basis, s))  # (74)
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
    """The auxiliary lambda system, eq. (63): lambdadot = residual + Hhat (u - v). State ``sat_aux`` (lambda;
    ``lambda`` is reserved in Python)."""

    def __init__(self, batch: int, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.declare_state("sat_aux", full(batch, 1, 0.0, dtype))

    def value(self, s: State) -> Tensor:
        return s["sat_aux"][:, 0]

    def derivatives(self, residual: Tensor, h_hat: Tensor, u: Tensor, v: Tensor) -> State:
        return {"sat_aux": (residual + h_hat * (u - v))[:, None]}  # (63)


class OpenLoopAuxiliarySystem(StatefulModule):
    """Variant ``no_sat_comp`` (§8(e)): the lambda system without the saturation feedback Hhat (u - v),
    lambdadot = residual. State ``sat_aux``."""

    def __init__(self, batch: int, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.declare_state("sat_aux", full(batch, 1, 0.0, dtype))

    def value(self, s: State) -> Tensor:
        return s["sat_aux"][:, 0]

    def derivatives(self, residual: Tensor, h_hat: Tensor, u: Tensor, v: Tensor) -> State:
        return {"sat_aux": residual[:, None]}  # (63) without Hhat (u - v)


class NoAuxiliarySystem(nn.Module):
    """Variant ``no_lambda`` (§8(e2)): lambda = 0, no state."""

    def value(self, s: State) -> Tensor:
        return torch.zeros_like(s["x_hat"][:, 0])

    def derivatives(self, residual: Tensor, h_hat: Tensor, u: Tensor, v: Tensor) -> State:
        return {}
