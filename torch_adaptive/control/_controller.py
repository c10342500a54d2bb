"""The observer-based DSC controller with one Nussbaum gain, eqs. (26)-(74) (spec §4-§5), for any n >= 2.

The controller is assembled from parts, each one small interface (spec §8):

* ``dsc_filter``: :class:`~torch_adaptive.control._filters.FirstOrderFilter` (27) or
  :class:`~torch_adaptive.control._filters.ExactDerivative` (``no_dsc``);
* ``last_step``: :class:`~torch_adaptive.control._gains.RegularizedInverseGain` (71) or
  :class:`~torch_adaptive.control._gains.NussbaumLastStepGain` (``nussbaum_last_step``);
* ``delay_comp``: :class:`~torch_adaptive.control._compensators.IntegralDelayCompensator` or
  :class:`~torch_adaptive.control._compensators.NoDelayCompensation`;
* ``sat_aux``: :class:`~torch_adaptive.control._compensators.AuxiliarySystem` (63) or
  :class:`~torch_adaptive.control._compensators.NoAuxiliarySystem`;
* ``nussbaum``: a :class:`~torch_adaptive.control._nussbaum.NussbaumFunction`;
* ``cross_term``: :class:`SurfaceCrossTerm` (91) or :class:`SquaredSurfaceCrossTerm` (``cross_z1sq``), the
  coupling term of the last step for n = 2.

:meth:`evaluate` is pure: it reads a state dictionary and returns derivatives and signals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule, full
from ._actuator import Saturation
from ._nussbaum import NussbaumFunction
from ._observer import NNObserver, ObserverApproximations
from ._rbf import GridRBF, RBFApproximator, sigma_modification


@dataclass
class Measurements:
    """What the controller may use at one stage."""

    t: Tensor  # 0-d time
    y: Tensor  # (B,) measured output
    u_delayed: Tensor  # (B,) u(t - tau(t)) from the delay queue
    taudot: Tensor  # (B,) known delay rate
    reference: nn.Module  # t -> (y_r, ydot_r)
    x: Tensor | None = None  # (B, n) full state, only for state-feedback comparators


@dataclass
class StepsContext:
    """Signals of steps 1..upto (spec §4); dictionaries keyed by the step index i."""

    obs: ObserverApproximations
    e1: Tensor
    z: dict[int, Tensor]
    alpha: dict[int, Tensor]
    omega: dict[int, Tensor] = field(default_factory=dict)
    omega_dot: dict[int, Tensor] = field(default_factory=dict)
    nussbaum_gain: Tensor | None = None
    zeta_dot: Tensor | None = None
    weight_derivs: State = field(default_factory=dict)


class SurfaceCrossTerm(nn.Module):
    """The coupling term of the last step (71) for n = 2 as the paper writes it: c_prev = z_1 (91)."""

    orders = None  # every n (for n >= 3 the last step couples to z_(n-1), (71), whatever the part)

    def term(self, z1: Tensor, z_n: Tensor) -> Tensor:  # a method, not forward: no Module.__call__ in the step
        return z1  # (91)


class SquaredSurfaceCrossTerm(nn.Module):
    """Variant ``cross_z1sq`` (§8(f4), R9): c_prev = z_1^2 z_2, the cross term of (51) carried into (71); n = 2."""

    orders = (2,)

    def term(self, z1: Tensor, z_n: Tensor) -> Tensor:
        return z1**2 * z_n  # R9


class ObserverDSCController(StatefulModule):
    """Observer-based adaptive NN DSC controller with one Nussbaum gain (the ``proposed`` scheme).

    States: ``zeta`` (40), ``w_step1`` (W_s1, (42)), plus those of the observer and of the parts.

    Args:
        order: n >= 2. batch: B.
        observer: the NN observer (16).
        step1_regressor: S_s1 on [y] (q nodes).
        dsc_filter, last_step, delay_comp, sat_aux, nussbaum: the parts (module docstring).
        saturation: the actuator (2).
        surface_gain: C_1..C_n, (B, n). nussbaum_rate: K, (B,). leak: sigma, (B,).
        adapt_gain: gamma_1..gamma_n, (B, n). adapt_gain_step1: gamma_s1, (B,). adapt_gain_input: gamma_H, (B,).
        w_step1_init: W_s1(0). weights_ref: W^0. zeta0: zeta(0).
        cross_term: the coupling part of the last step for n = 2: :class:`SurfaceCrossTerm` (91, the default)
            or :class:`SquaredSurfaceCrossTerm` (variant ``cross_z1sq``, n = 2 only).
        leak_step1: sigma of the W_s1 law (42) alone (default: ``leak``); spec §12 studies sigma_s1 = 0.
    """

    def __init__(self, order: int, batch: int, observer: NNObserver, step1_regressor: GridRBF,
                 dsc_filter: nn.Module, last_step: nn.Module, delay_comp: nn.Module, sat_aux: nn.Module,
                 nussbaum: NussbaumFunction, saturation: Saturation, surface_gain: Tensor, nussbaum_rate: Tensor,
                 leak: Tensor, adapt_gain: Tensor, adapt_gain_step1: Tensor, adapt_gain_input: Tensor,
                 w_step1_init=0.0, weights_ref: float = 0.0, zeta0=0.0, cross_term: nn.Module | None = None,
                 leak_step1: Tensor | None = None) -> None:
        super().__init__()
        cross_term = SurfaceCrossTerm() if cross_term is None else cross_term
        if not isinstance(cross_term, nn.Module):
            raise TypeError(f"cross_term: expected a module with term(z_1, z_n) -> c_prev (SurfaceCrossTerm), got "
                            f"{type(cross_term).__name__}")
        orders = getattr(cross_term, "orders", None)  # the orders the part is defined for (None: any)
        if orders is not None and order not in orders:
            raise ValueError(f"cross_term: {type(cross_term).__name__} (variant cross_z1sq) is defined for "
                             f"n in {orders} only, got n = {order}")
        dtype = surface_gain.dtype
        self.order, self.cross_term, self.nussbaum = order, cross_term, nussbaum
        self.observer, self.dsc_filter, self.last_step = observer, dsc_filter, last_step
        self.delay_comp, self.sat_aux, self.saturation = delay_comp, sat_aux, saturation
        self.step1_net = RBFApproximator(step1_regressor, "w_step1", batch, w_step1_init, weights_ref)
        self.weights_ref = float(weights_ref)
        self.register_buffer("surface_gain", surface_gain.clone())  # C_i, (B, n)
        self.register_buffer("nussbaum_rate", nussbaum_rate.clone())  # K, (B,)
        self.register_buffer("leak", leak.clone())  # sigma, (B,)
        self.register_buffer("leak_step1", (leak if leak_step1 is None else leak_step1).clone())  # sigma of (42)
        self.register_buffer("adapt_gain", adapt_gain.clone())  # gamma_i, (B, n)
        self.register_buffer("adapt_gain_step1", adapt_gain_step1.clone())  # gamma_s1, (B,)
        self.register_buffer("adapt_gain_input", adapt_gain_input.clone())  # gamma_H, (B,)
        self.declare_state("zeta", full(batch, 1, zeta0, dtype))

    # ------------------------------------------------------------------ steps 1..n-1
    def _law(self, s: State, name: str, basis: Tensor, surface: Tensor, gain: Tensor,
             leak: Tensor | None = None) -> Tensor:
        leak = self.leak if leak is None else leak
        return sigma_modification(s[name], basis, surface, gain, leak, self.weights_ref)  # (41)

    def steps(self, t: Tensor, y: Tensor, s: State, m: Measurements, upto: int) -> StepsContext:
        """Steps 1..upto (upto <= n-1): surfaces, virtual controls, their adaptation laws. Pure."""
        obs = self.observer.approximations(y, s)
        x_hat = s["x_hat"]
        e1 = y - x_hat[:, 0]  # e_1 (R6)
        k = self.observer.observer_gain
        C, gamma = self.surface_gain, self.adapt_gain
        y_ref, y_ref_dot = m.reference(t)
        # step 1, (39)-(42)
        basis_s1 = self.step1_net.regressor.basis(y[:, None])  # S_s1(y), (B, q)
        z1 = y - y_ref  # (26)
        beta1 = (C[:, 0] + 5) * z1 + self.step1_net(s["w_step1"], basis_s1) - y_ref_dot  # (39)
        zeta = s["zeta"][:, 0]
        gain = self.nussbaum(zeta)  # N(zeta)
        ctx = StepsContext(obs, e1, {1: z1}, {1: gain * beta1}, nussbaum_gain=gain)  # alpha_1 (39)
        ctx.zeta_dot = z1 * beta1 / self.nussbaum_rate  # (40)
        ctx.weight_derivs["w_obs_1"] = self._law(s, "w_obs_1", obs.basis_of(1), z1, gamma[:, 0])  # (41)
        ctx.weight_derivs["w_step1"] = self._law(s, "w_step1", basis_s1, z1, self.adapt_gain_step1,
                                               self.leak_step1)  # (42)
        # steps 2..upto, (51)-(52), (60)-(61)
        for i in range(2, upto + 1):
            omega, omega_dot = self.dsc_filter.track(
                i, ctx.alpha[i - 1], s, lambda i=i: self.virtual_control_rate(i - 1, t, y, s, m))
            ctx.omega[i], ctx.omega_dot[i] = omega, omega_dot
            z_i = x_hat[:, i - 1] - omega  # (26)
            cross = z_i * z1**2 if i == 2 else ctx.z[i - 1]  # (51) / (60)
            ctx.z[i] = z_i
            ctx.alpha[i] = -(C[:, i - 1] + 2) * z_i - cross - obs.f_hat[i] - k[:, i - 1] * e1 + omega_dot  # (51)/(60)
            ctx.weight_derivs[f"w_obs_{i}"] = self._law(s, f"w_obs_{i}", obs.basis_of(i), z_i, gamma[:, i - 1])
        return ctx

    def known_field(self, t: Tensor, y: Tensor, s: State, m: Measurements, level: int):
        """Tangent (dt, dy, ds) along the known signals, for functions of alpha_1..alpha_level (§8(b)).

        ydot is not measured: it is replaced by the observer's Xhatdot_1. States that alpha_level
        does not depend on get a zero tangent.
        """
        ctx = self.steps(t, y, s, m, level)
        x_hat_dot = self.observer.derivative(y, s["x_hat"], ctx.obs, m.u_delayed)  # (16)
        tangent = {name: torch.zeros_like(value) for name, value in s.items()}
        tangent["x_hat"] = x_hat_dot
        tangent["zeta"] = ctx.zeta_dot[:, None]
        tangent.update(ctx.weight_derivs)
        return torch.ones_like(t), x_hat_dot[:, 0], tangent

    def virtual_control_rate(self, level: int, t: Tensor, y: Tensor, s: State, m: Measurements) -> Tensor:
        """d alpha_level / dt along the known signals, by forward-mode AD (nested once per level)."""

        def alpha(t_, y_, s_):
            return self.steps(t_, y_, s_, m, level).alpha[level]

        _, rate = torch.func.jvp(alpha, (t, y, s), self.known_field(t, y, s, m, level))
        return rate

    # ------------------------------------------------------------------ the whole law
    def evaluate(self, m: Measurements, s: State) -> tuple[State, dict[str, Tensor]]:
        """Derivatives of every controller state and the signals v, u, z, ... at one stage. Pure."""
        n, y = self.order, m.y
        ctx = self.steps(m.t, y, s, m, n - 1)
        obs, e1, z1 = ctx.obs, ctx.e1, ctx.z[1]
        x_hat = s["x_hat"]
        k = self.observer.observer_gain
        omega_n, omega_dot_n = self.dsc_filter.track(
            n, ctx.alpha[n - 1], s, lambda: self.virtual_control_rate(n - 1, m.t, y, s, m))
        ctx.omega[n], ctx.omega_dot[n] = omega_n, omega_dot_n
        # last step, (63)-(74)
        h_hat, basis_h = obs.h_hat, obs.basis_of(n)
        integral = self.delay_comp.integral(s)  # I
        lam = self.sat_aux.value(s)  # lambda
        z_n = x_hat[:, n - 1] - omega_n - lam + self.delay_comp.surface_term(h_hat, integral)  # (26)
        dw_input_gain = self._law(s, "w_input_gain", basis_h, z_n, self.adapt_gain_input)  # (73)
        c_h = obs.f_hat[n] + k[:, n - 1] * e1 + self.delay_comp.ch_term(dw_input_gain, basis_h, h_hat,
                                                                        integral)  # (64)
        if n >= 3:
            c_prev = ctx.z[n - 1]  # (71)
        else:
            c_prev = self.cross_term.term(z1, z_n)  # (91) / R9 (variant f4)
        x_hat_dot = self.observer.derivative(y, x_hat, obs, m.u_delayed)  # (16)
        residual, basis_s = self.delay_comp.residual_term(y, obs, s["w_input_gain"], x_hat_dot, h_hat,
                                                          integral, s)  # (66)
        M = (self.surface_gain[:, n - 1] + 3) * z_n + c_prev + residual + c_h - omega_dot_n  # (71), R10
        predictor_rate = self.delay_comp.predictor_rate(m.taudot, m.u_delayed)
        v, lam_residual, gain_derivs, gain_signals = self.last_step.control(M, h_hat, lam, predictor_rate, z_n, s)
        u = self.saturation(v)  # (2)
        derivs: State = {"x_hat": x_hat_dot, "zeta": ctx.zeta_dot[:, None], "w_input_gain": dw_input_gain}
        derivs.update(ctx.weight_derivs)
        derivs[f"w_obs_{n}"] = self._law(s, f"w_obs_{n}", obs.basis_of(n), z_n, self.adapt_gain[:, n - 1])  # (72)
        derivs.update(self.dsc_filter.derivatives(ctx.omega_dot))  # (27)
        derivs.update(self.delay_comp.derivatives(z_n, basis_s, u, m.u_delayed, m.taudot, s))  # Idot, (74)
        derivs.update(self.sat_aux.derivatives(lam_residual, h_hat, u, v))  # (63)
        derivs.update(gain_derivs)
        signals = {
            "v": v, "u": u, "z1": z1, "zn": z_n, "zeta": s["zeta"][:, 0], "nussbaum": ctx.nussbaum_gain,
            "lambda": lam, "h_hat": h_hat, "I": integral, "x_hat": x_hat, "e1": e1, "M": M, "c_prev": c_prev,
        }
        signals.update(gain_signals)
        return derivs, signals

    def initialize(self, t: Tensor, y: Tensor, s: State, m: Measurements) -> State:
        """Sequential filter initialisation of §7/R16: omega_i(0) = alpha_{i-1}(0), i = 2..n."""
        if "filtered_ctrl" not in s:
            return s
        s = dict(s)
        for i in range(2, self.order + 1):
            alpha_prev = self.steps(t, y, s, m, i - 1).alpha[i - 1]
            omega = s["filtered_ctrl"].clone()
            omega[:, i - 2] = alpha_prev
            s["filtered_ctrl"] = omega
        return s
