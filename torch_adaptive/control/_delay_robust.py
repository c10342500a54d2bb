r"""A delay-robust outer loop for the observer-based DSC controller (docs/delay_robust_design.md).

The paper's scheme compensates the input delay tau only in its last (observer) loop: the integral term
Hhat I of z_n drives the *predicted* observer state to the filtered virtual control, so the true X_2
follows alpha_1 with lag tau, and the outer loop, whose gain g' N(zeta) (C_1 + 5) is not bounded, goes
unstable once that gain exceeds ~1/tau (spec §12). :class:`DelayRobustController` keeps the observer,
the DSC filters, the last step (71), lambda (63) and the integral compensator exactly as they are and
changes step 1 only, in four parts, each with a setting that gives back the paper's step 1 (39)-(40):

* **preview** (rho_r): the reference and its rate at t + rho_r tau in beta_1 and in the surface, so the
  feedforward -ydot_r reaches the output when it is needed (the actuator acts tau later);
* **output prediction** (rho): zhat_1 = y + rho tau yhatdot - y_r(t + rho_r tau), with yhatdot = Xhatdot_1
  the observer's estimate of ydot (16): a first-order lead of rho tau on the measured output;
* **outer gain** (c_0, kappa): beta_1 = (C_1 + c_0) zhat_1 + W_s1^T S_s1 - ydot_r(t + rho_r tau), and the
  Nussbaum gain clipped, Nbar(zeta) = clip(N(zeta), -nbar, nbar), nbar = kappa / (tau (C_1 + c_0)), so the
  outer proportional gain |Nbar| (C_1 + c_0) never exceeds kappa / tau (g' unknown: kappa carries it);
* **conditional Nussbaum tuning** (freeze): zetadot = chi z_hat1 beta_1 / K with chi = 0 while the actuator
  is saturated (u != v) and the tracking error is already decreasing (zhat_1 * (yhatdot - ydot_r) < 0):
  the error that the saturated actuator is already removing as fast as it can is not integrated.

Setting rho = rho_r = 0, c_0 = 5, kappa = inf (in practice, very large) and freeze = "none" gives the
paper's step 1 exactly (bit for bit, tests/test_delay_robust.py).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..base._state import State
from ._controller import Measurements, ObserverDSCController, StepsContext

FREEZE_RULES = ("none", "saturated", "saturated_decreasing")

# the parameters the new parts read (spec-style names) and their defaults in the registered designs
DELAY_ROBUST_PARAMETERS = ("rho", "rho_r", "c_0", "kappa")


def clipped_gain(gain: Tensor, bound: Tensor) -> Tensor:
    r"""Nbar = clip(N, -nbar, nbar), elementwise; equal to N (bit for bit) wherever |N| <= nbar."""
    return torch.minimum(torch.maximum(gain, -bound), bound)


def freeze_mask(rule: str, z1_hat: Tensor, error_rate: Tensor, u: Tensor, v: Tensor) -> Tensor:
    r"""chi of the conditional tuning law (1: integrate, 0: hold zeta), (B,).

    ``"none"``: chi = 1. ``"saturated"``: chi = 0 while u != v. ``"saturated_decreasing"``: chi = 0 while
    u != v and zhat_1 * (d/dt of the error) < 0 (the saturated actuator is already reducing |z_1|).
    """
    one = torch.ones_like(z1_hat)
    if rule == "none":
        return one
    saturated = u != v
    if rule == "saturated":
        return torch.where(saturated, torch.zeros_like(one), one)
    if rule == "saturated_decreasing":
        hold = saturated & (z1_hat * error_rate < 0)
        return torch.where(hold, torch.zeros_like(one), one)
    raise ValueError(f"freeze: expected one of {FREEZE_RULES}, got {rule!r}")


class DelayRobustController(ObserverDSCController):
    """The ``proposed`` controller with the delay-robust step 1 (module docstring).

    Extra args (all (B,) tensors except ``freeze``):
        delay: tau (known, as in the paper). prediction: rho (output lead rho tau). preview: rho_r.
        gain_offset: c_0 (5 in (39)). gain_bound: kappa (outer gain |Nbar| (C_1 + c_0) <= kappa / tau).
        freeze: one of :data:`FREEZE_RULES`.
    """

    def __init__(self, *args, delay: Tensor, prediction: Tensor, preview: Tensor, gain_offset: Tensor,
                 gain_bound: Tensor, freeze: str = "none", **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if freeze not in FREEZE_RULES:
            raise ValueError(f"freeze: expected one of {FREEZE_RULES}, got {freeze!r}")
        if self.order != 2:
            raise ValueError("delay_robust: defined for n = 2 (both examples) only")
        self.freeze = freeze
        self.register_buffer("delay", delay.clone())  # tau, (B,)
        self.register_buffer("prediction", prediction.clone())  # rho, (B,)
        self.register_buffer("preview", preview.clone())  # rho_r, (B,)
        self.register_buffer("gain_offset", gain_offset.clone())  # c_0, (B,)
        self.register_buffer("gain_bound", gain_bound.clone())  # kappa, (B,)

    # ------------------------------------------------------------------ step 1
    def outer_signals(self, t: Tensor, y: Tensor, s: State, m: Measurements, obs) -> dict[str, Tensor]:
        """zhat_1, the previewed reference rate and the error rate estimate (module docstring). Pure."""
        x_hat_dot = self.observer.derivative(y, s["x_hat"], obs, m.u_delayed)  # (16)
        y_dot_hat = x_hat_dot[:, 0]  # observer estimate of ydot
        lead = self.prediction * self.delay  # rho tau
        y_ref_p, y_ref_dot_p = m.reference(t + self.preview * self.delay)  # y_r, ydot_r at t + rho_r tau
        z1_hat = y + lead * y_dot_hat - y_ref_p  # predicted surface
        return {"z1_hat": z1_hat, "y_ref_dot": y_ref_dot_p + 0 * y, "error_rate": y_dot_hat - y_ref_dot_p,
                "y_dot_hat": y_dot_hat}

    def steps(self, t: Tensor, y: Tensor, s: State, m: Measurements, upto: int) -> StepsContext:
        """Step 1 with preview, prediction, outer gain offset and clipped Nussbaum gain. Pure."""
        obs = self.observer.approximations(y, s)
        x_hat = s["x_hat"]
        e1 = y - x_hat[:, 0]  # e_1 (R6)
        C, gamma = self.surface_gain, self.adapt_gain
        outer = self.outer_signals(t, y, s, m, obs)
        z1 = outer["z1_hat"]
        basis_s1 = self.step1_net.regressor.basis(y[:, None])  # S_s1(y), (B, q)
        gain1 = C[:, 0] + self.gain_offset  # C_1 + c_0
        beta1 = gain1 * z1 + self.step1_net(s["w_step1"], basis_s1) - outer["y_ref_dot"]  # (39) modified
        zeta = s["zeta"][:, 0]
        gain = clipped_gain(self.nussbaum(zeta), self.gain_bound / (self.delay * gain1))  # Nbar(zeta)
        ctx = StepsContext(obs, e1, {1: z1}, {1: gain * beta1}, nussbaum_gain=gain)  # alpha_1
        ctx.zeta_dot = z1 * beta1 / self.nussbaum_rate  # (40), before the freeze of evaluate()
        ctx.weight_derivs["w_obs_1"] = self._law(s, "w_obs_1", obs.basis_of(1), z1, gamma[:, 0])  # (41)
        ctx.weight_derivs["w_step1"] = self._law(s, "w_step1", basis_s1, z1, self.adapt_gain_step1,
                                               self.leak_step1)  # (42)
        ctx.outer = outer  # type: ignore[attr-defined]
        if upto >= 2:
            raise ValueError("delay_robust: n = 2 only")
        return ctx

    # ------------------------------------------------------------------ the whole law
    def evaluate(self, m: Measurements, s: State) -> tuple[State, dict[str, Tensor]]:
        """The paper's law with step 1 above; zetadot frozen by the conditional rule. Pure."""
        derivs, signals = super().evaluate(m, s)
        y_ref, _ = m.reference(m.t)
        z1_hat = signals["z1"]  # the surface step 1 used
        obs = self.observer.approximations(m.y, s) if self.freeze != "none" else None
        if self.freeze != "none":
            outer = self.outer_signals(m.t, m.y, s, m, obs)
            chi = freeze_mask(self.freeze, z1_hat, outer["error_rate"], signals["u"], signals["v"])
            derivs["zeta"] = derivs["zeta"] * chi[:, None]
            signals["chi"] = chi
        signals["z1_hat"] = z1_hat
        signals["z1"] = m.y - y_ref  # the tracking error (metrics, spec §9)
        return derivs, signals
