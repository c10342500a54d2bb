"""Independent numpy reference implementation of ``shared/spec/CONTROLLER.md`` (n = 2 only).

Plain numpy (no torch, never ``torch_adaptive``), written from the spec alone, to cross-check the torch
library. It covers both examples of spec §11 (``example1``, ``example2``) and every variant of §8, as a
single plant (:func:`simulate_reference`) or as a batch of B plants (:func:`simulate_reference_batch`).

Numerics (spec §7, made explicit by the brief this file was written to):

* RBF (§2): per input dimension ``linspace(lo, hi, 4)``, full tensor product in row-major order
  (first input varies slowest), ``s_j = exp(-||Z - mu_j||^2 / w^2)``.
* Integration: fixed step ``dt``, the RK4 3/8 rule exactly as torchdiffeq's ``rk4_alt_step_func``;
  stage times ``t_k + dt/3``, ``t_k + 2 dt/3`` and ``t_{k+1} = (k + 1) dt`` (grid ``t_k = k dt``, never
  accumulated). The full controller is re-evaluated from the stage state at every stage.
* Known discontinuities (spec §7, normative since 2026-12-15): Example 2's load step d_1 (0 -> 5 mol/min
  at t_s = 20 min) is read, at every stage of the step [t_k, t_k + dt], at the step's start time t_k
  (``discontinuity="step_start"``, the default): no stage sees the jump before the step that starts at
  t_s. t_s must be a grid point (t_s/dt whole, checked for t_s in [0, T]; otherwise ValueError naming
  dt and t_s); it is snapped to ``k_s dt`` so that the switch is exactly ``k >= k_s``.
  ``discontinuity="stage"`` keeps the rule of the reference data made before that date (d_1 read at
  the stage time, so stage 4 of the step into t = 20 already sees d_1 = 5; no grid check). With the
  3/8 rule on Example 2 (proposed), measured here on common grid points: max |y(1e-2) - y(2e-3)| =
  4.4e-6 with step_start (2.0e-4 with stage), 2.6e-4 at dt = 0.08 (1.9e-3); the largest step_start
  differences now lie before t = 20 (t ~ 12-14). At dt = 2e-3 the two rules agree bitwise before
  t = 20 and differ by 5.0e-5 in y (= dt d_1 / (8 V_2)) and 3.4e-4 in lambda after it. Example 1's
  disturbances are smooth functions of t and are always read at the stage time.
* Delay: before the stages of step k the controller is evaluated at ``(t_k, y_k)`` (this is also
  stage 1) and the saturated ``u(t_k)`` is appended to the history. A stage at time ``s`` reads
  ``u(s - tau)``: ``u_pre`` if ``s - tau < 0``, else ``p = (s - tau)/dt``, ``k0 = floor(p)``,
  ``frac = p - k0``, linear interpolation between samples ``k0`` and ``k0 + 1`` (the newest stored
  sample replaces ``k0 + 1`` when that one is not stored yet). Override ``pre_history="interp"``
  instead treats the grid samples at negative times as ``u_pre`` and so interpolates between
  ``u_pre`` and ``u(0)`` for ``-dt < s - tau < 0`` (a ring buffer prefilled with ``u_pre``). The two
  readings differ only when ``u(0) != u_pre``: identical on Example 2 (u(0) = 0), different on
  Example 1 (u(0) = -10); the ``interp`` reading is the one that reproduces the Example 1 numbers of
  spec §12 (rms z_1 after 5 s 0.305, TV 434; CH_hatI 0.473), ``step`` gives 0.295 / 442 / 0.430.
  ``interp`` is the default (spec §7).
* Divergence: after each step, a non-finite state entry or ``max |state| > 1e6`` stops the run;
  ``diverged_at`` is the time of the offending new state, ``t_{k+1}``. The returned arrays then hold only
  the samples recorded before that step (states that were still finite). In a batch the plant is
  frozen at its last finite state instead (the others go on), its recorded samples from
  ``diverged_at`` on are NaN and its metrics stop at its last finite state.

Batch (:func:`simulate_reference_batch`): the same numerics on B plants at once, every per-plant
quantity a (B,) numpy array (states (B, 317) or (B, 25), RBF bases (B, r), per-plant delay reads from
a (L, B) ring buffer; no Python loop over plants, no reduction across plants). ``params`` maps names
to a scalar or a (B,) array; accepted are this module's names (:data:`_PARAMS`, :data:`_ALIASES`) and
the library's (torch_adaptive/examples.py, plants.py): ``g1, b2, a2, d1_amp, d2_amp`` (Example 1: x_2dot
= b2 u(t - tau)/(a2 + tanh(1 + x_1)) - ..., sign(G_2) = sign(b2)), ``V1, V2, Fi, F1, F2, kr1, kr2, d2,
d1_step, t_step`` (Example 2), ``tau, x0_1, x0_2, xhat0_1, xhat0_2, zeta0, W_f_0`` (= W_2(0)), ``W0,
W_s1_0, W_1_0, W_S_0, W_H_0, u_min, u_max, u_pre, lo, hi, width`` and the design names ``K, K_2, C_1,
C_2, pi_2, sigma, sigma_s1, gamma_s1, gamma_1, gamma_2, gamma_S, gamma_H, beta, vartheta, k_1, k_2``
(``nodes``/``nodes_S`` only at 4). One difference of defaults: here ``K_2`` left unset follows ``K``
(spec §8(c2): default K_2 = K), per plant; the library's K_2 default is the fixed number 4 / 45, so a
population that varies K should set K_2 explicitly when it is compared with the library. The result
holds the spec §9 metrics per plant, computed on every grid point (trapezoid rule; see
:class:`_BatchMetrics`).

Run ``python tests/reference/spec_reference.py`` for a short self-check (Example 2, T = 4 min, and a
batch of 3 plants against 3 single runs).
"""

from __future__ import annotations

import math
import time

import numpy as np

VARIANTS = (
    "proposed",
    "no_dsc",
    "multi_nussbaum",
    "nussbaum_last_step",
    "no_delay_comp",
    "no_sat_comp",
    "no_lambda",
    "N_z2sin",
    "N_expcos",
    "no_sigma",
    "cross_z1sq",
    "exact_hdot",
    "CH_hatI",
)
EXAMPLES = ("example1", "example2")

_ONE_THIRD = 1 / 3
_TWO_THIRDS = 2 / 3
_DIVERGENCE_BOUND = 1e6

# ------------------------------------------------------------------------------------------------
# Parameters (spec §11)
# ------------------------------------------------------------------------------------------------

_COMMON_INIT = {
    "W0": 0.08,  # W^0, every element of every network (R15)
    "W_s1_0": 0.1,
    "W_1_0": 0.13,
    "W_2_0": 0.13,
    "W_S_0": 0.0,
    "W_H_0": 0.5,
    "zeta_0": 0.0,
    "zeta2_0": 0.0,  # second Nussbaum state (nussbaum_last_step, multi_nussbaum)
    "lambda_0": 0.0,
    "u_pre": 0.0,
    # how u(s - tau) is read for -dt < s - tau < 0 (see the module docstring):
    # "step": u_pre for every argument < 0 (the rule of the brief this file was first written to);
    # "interp" (default, spec §7): the grid samples at negative times are u_pre and the read interpolates
    # linearly between the sample at -dt (u_pre) and u(0), as a ring buffer prefilled with u_pre does.
    "pre_history": "interp",
    "taudot": 0.0,
    # per-law leakage; None means "use sigma" (allows e.g. sigma = 0 in the W_s1 law alone, §12)
    "sigma_s1": None,
    "sigma_1": None,
    "sigma_2": None,
    "sigma_H": None,
    "sigma_S": None,
    "K_2": None,  # None means K_2 = K (§8(c), (c2))
}

_PARAMS = {
    # §11.1 Example 1 (89), chosen design values
    "example1": {
        "T": 20.0,
        "dt": 1e-3,
        "T_tr": 5.0,
        "lo": -10.0,
        "hi": 10.0,
        "width": 8.0,
        "k_1": 30.0,
        "k_2": 50.0,
        "K": 4.0,
        "C_1": 2.4,
        "C_2": 3.0,
        "pi_2": 0.02,
        "sigma": 0.14,
        "gamma_s1": 0.09,
        "gamma_1": 0.06,
        "gamma_2": 0.09,
        "gamma_S": 0.0135,
        "gamma_H": 0.0133,
        "beta": 0.55,
        "vartheta": 0.19,
        "tau": 0.35,
        "u_min": -10.0,
        "u_max": 10.0,
        "x0": (1.5, 1.0),
        "xhat0": (0.0, 0.0),
        # plant (89): x_1dot = g_1 x_2 - x_1/(1 + x_1^4) + d_1_amp sin(t/3),
        # x_2dot = b_2 u(t - tau)/(a_2 + tanh(1 + x_1)) - x_2 exp(-x_1^2) - d_2_amp cos(t/6)
        "g_1": 0.3,
        "b_2": 7.0,
        "a_2": 15.0,
        "d_1_amp": 0.2,
        "d_2_amp": 0.1,
        **_COMMON_INIT,
    },
    # §11.2 Example 2 (100)-(102), CSTRs, time in minutes
    "example2": {
        "T": 40.0,
        "dt": 2e-3,
        "T_tr": 10.0,
        "lo": -8.0,
        "hi": 8.0,
        "width": 6.0,
        "k_1": 12.0,
        "k_2": 19.5,
        "K": 45.0,
        "C_1": 7.0,
        "C_2": 5.0,
        "pi_2": 0.65,
        "sigma": 6.8,
        "gamma_s1": 0.15,
        "gamma_1": 0.1,
        "gamma_2": 0.1,
        "gamma_S": 0.1,
        "gamma_H": 0.015,
        "beta": 1.5,
        "vartheta": 1.0,
        "tau": 0.18,
        "u_min": 0.0,
        "u_max": 20.0,
        "x0": (3.10, 5.05),  # x_1 = C_A2 (output), x_2 = C_A1 (R23)
        "xhat0": (2.10, 2.65),
        # plant
        "y_r": 1.15,
        "V_1": 25.0,
        "V_2": 25.0,
        "F_i": 10.0,
        "F_1": 10.0,
        "F_2": 10.0,
        "k_r1": 0.428,
        "k_r2": 0.454,
        "d_2": 6.0,  # mol/min, into dC_A1/dt (R21)
        "d_1_step": 5.0,  # mol/min, into dC_A2/dt for t >= t_step
        "t_step": 20.0,
        **_COMMON_INIT,
    },
}

_ALIASES = {
    "W^0": "W0",
    "W_0": "W0",
    "w": "width",
    "K_1": "K",
    "zeta(0)": "zeta_0",
    "zeta0": "zeta_0",
    "zeta_1_0": "zeta_0",
    "zeta_2_0": "zeta2_0",
    "lambda0": "lambda_0",
    "W_s1(0)": "W_s1_0",
    "W_1(0)": "W_1_0",
    "W_2(0)": "W_2_0",
    "W_S(0)": "W_S_0",
    "W_H(0)": "W_H_0",
    "x(0)": "x0",
    "Xhat(0)": "xhat0",
    "xhat_0": "xhat0",
    "x_0": "x0",
    # the library's names (torch_adaptive/examples.py, plants.py) where they differ from the ones here
    "g1": "g_1",
    "b2": "b_2",
    "a2": "a_2",
    "d1_amp": "d_1_amp",
    "d2_amp": "d_2_amp",
    "V1": "V_1",
    "V2": "V_2",
    "Fi": "F_i",
    "F1": "F_1",
    "F2": "F_2",
    "kr1": "k_r1",
    "kr2": "k_r2",
    "d2": "d_2",
    "d1_step": "d_1_step",
    "W_f_0": "W_2_0",  # W_i(0) for i >= 2 (W_2 of the observer designs and of multi_nussbaum)
}
# components of x(0) and Xhat(0) by the library's names
_COMPONENTS = {"x0_1": ("x0", 0), "x0_2": ("x0", 1), "xhat0_1": ("xhat0", 0), "xhat0_2": ("xhat0", 1)}
# grid sizes the library can vary; this reference has 4 centres per dimension only
_FIXED = {"nodes": 4, "nodes_S": 4}


def reference_params(example: str, overrides: dict | None = None) -> dict:
    """Parameter set of spec §11 for ``example`` with ``overrides`` applied (spec names)."""
    if example not in _PARAMS:
        raise ValueError(f"unknown example {example!r}; expected one of {EXAMPLES}")
    P = dict(_PARAMS[example])
    for key, value in (overrides or {}).items():
        if key in _COMPONENTS:
            name, i = _COMPONENTS[key]
            comps = list(P[name])
            comps[i] = value
            P[name] = tuple(comps)
            continue
        if key in _FIXED:
            if not np.all(np.asarray(value) == _FIXED[key]):
                raise ValueError(f"{key} = {value!r}: this reference has {_FIXED[key]} centres per dimension only")
            continue
        name = _ALIASES.get(key, key)
        if name not in P:
            raise KeyError(f"unknown parameter {key!r} for {example}")
        P[name] = value
    for law in ("sigma_s1", "sigma_1", "sigma_2", "sigma_H", "sigma_S"):
        if P[law] is None:
            P[law] = P["sigma"]
    if P["K_2"] is None:
        P["K_2"] = P["K"]
    return P


# ------------------------------------------------------------------------------------------------
# Building blocks
# ------------------------------------------------------------------------------------------------


def _nussbaum(kind: str):
    """N(zeta) and N'(zeta) for the nominal zeta^2 cos zeta (R11) and the variants f1, f2."""
    if kind == "z2cos":
        return (lambda z: z * z * math.cos(z)), (lambda z: 2.0 * z * math.cos(z) - z * z * math.sin(z))
    if kind == "z2sin":
        return (lambda z: z * z * math.sin(z)), (lambda z: 2.0 * z * math.sin(z) + z * z * math.cos(z))
    if kind == "expcos":
        half_pi = 0.5 * math.pi

        def n(z):
            return math.exp(0.5 * z * z) * math.cos(half_pi * z)

        def dn(z):
            e = math.exp(0.5 * z * z)
            return z * e * math.cos(half_pi * z) - half_pi * e * math.sin(half_pi * z)

        return n, dn
    raise ValueError(kind)


def _sign(a: float) -> float:
    return 1.0 if a > 0 else (-1.0 if a < 0 else 0.0)


def _sat(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


class _Grid:
    """Gaussian RBF regressors on the 4-per-dimension tensor grid of spec §2 (all networks share it)."""

    def __init__(self, lo: float, hi: float, width: float):
        self.c = np.linspace(lo, hi, 4)
        self.w2 = width * width

    def s1(self, y):  # S([y]) (4)
        d = y - self.c
        return np.exp(-(d * d) / self.w2)

    def s2(self, z0, z1):  # S([z0, z1]) (16), row-major: z0 slowest
        d0 = z0 - self.c
        d1 = z1 - self.c
        D = (d0 * d0)[:, None] + (d1 * d1)[None, :]
        return np.exp(-D.ravel() / self.w2)

    def s2_with_grad(self, z0, z1):
        """S([z0, z1]) and its partial derivatives dS/dz0, dS/dz1 (each 16)."""
        d0 = z0 - self.c
        d1 = z1 - self.c
        D = (d0 * d0)[:, None] + (d1 * d1)[None, :]
        S = np.exp(-D / self.w2)
        dS0 = (-2.0 / self.w2) * d0[:, None] * S
        dS1 = (-2.0 / self.w2) * d1[None, :] * S
        return S.ravel(), dS0.ravel(), dS1.ravel()

    def s4(self, z0, z1, z2, z3):  # S([z0, z1, z2, z3]) (256), row-major
        c = self.c
        a0 = (z0 - c) ** 2
        a1 = (z1 - c) ** 2
        a2 = (z2 - c) ** 2
        a3 = (z3 - c) ** 2
        D = (
            a0[:, None, None, None]
            + a1[None, :, None, None]
            + a2[None, None, :, None]
            + a3[None, None, None, :]
        )
        return np.exp(-D.ravel() / self.w2)


# ------------------------------------------------------------------------------------------------
# Plants (spec §11), original coordinates
# ------------------------------------------------------------------------------------------------


def _plant_example1(P):
    g1, b2, a2, d1a, d2a = P["g_1"], P["b_2"], P["a_2"], P["d_1_amp"], P["d_2_amp"]

    def rhs(t, x1, x2, u_del, t_d):  # smooth disturbances: always at the stage time t (t_d unused)
        dx1 = g1 * x2 - x1 / (1.0 + x1**4) + d1a * math.sin(t / 3.0)
        dx2 = b2 * u_del / (a2 + math.tanh(1.0 + x1)) - x2 * math.exp(-x1 * x1) - d2a * math.cos(t / 6.0)
        return dx1, dx2

    def ref(t):  # y_r, ydot_r, yddot_r
        return math.cos(t), -math.sin(t), -math.cos(t)

    return rhs, ref, _sign(b2)  # sign(G_2) = sign(b_2) (X_2 = x_2 / sign(G_2))


def _plant_example2(P, t_step=None):
    """``t_step``: the switching time actually compared with ``t_d`` (default ``P["t_step"]``; the
    simulator passes the grid-snapped ``k_s dt`` under the ``step_start`` rule)."""
    V1, V2, Fi, F1, F2 = P["V_1"], P["V_2"], P["F_i"], P["F_1"], P["F_2"]
    kr1, kr2, d2 = P["k_r1"], P["k_r2"], P["d_2"]
    d1s, yr = P["d_1_step"], P["y_r"]
    tstep = P["t_step"] if t_step is None else t_step

    def rhs(t, x1, x2, u_del, t_d):
        # load step d_1, read at t_d: the stage time ("stage", before 2026-12-15) or the step's start
        # time t_k ("step_start", spec §7 since 2026-12-15)
        d1 = d1s if t_d >= tstep else 0.0
        dx1 = (F1 / V2) * x2 - (F2 / V2) * x1 - kr2 * x1 * x1 + d1 / V2
        dx2 = (Fi / V1) * u_del - (F1 / V1) * x2 - kr1 * x2 * x2 + d2 / V1
        return dx1, dx2

    def ref(t):
        return yr, 0.0, 0.0

    return rhs, ref, _sign(Fi / V1)  # G_2 = F_i/V_1


_PLANTS = {"example1": _plant_example1, "example2": _plant_example2}

# ------------------------------------------------------------------------------------------------
# State layouts
# ------------------------------------------------------------------------------------------------

# observer-based designs (every variant but multi_nussbaum): 317 entries
_X = slice(0, 2)
_XH = slice(2, 4)
_W1 = slice(4, 20)
_W2 = slice(20, 36)
_WH = slice(36, 52)
_WS1 = slice(52, 56)
_WS = slice(56, 312)
_ZETA, _LAM, _OM2, _I, _ZETA2 = 312, 313, 314, 315, 316
_N_OBS = 317

# multi_nussbaum (§8(c)): x(2), W_s1(4), W_2(16), zeta_1, zeta_2, omega_2 -> 25 entries
_MX = slice(0, 2)
_MWS1 = slice(2, 6)
_MW2 = slice(6, 22)
_MZ1, _MZ2, _MOM2 = 22, 23, 24
_N_MULTI = 25

_SIGNAL_KEYS = ("v", "u", "zeta", "zeta2", "nussbaum", "nussbaum2", "lambda", "z1", "z2", "hhat", "I")


def _make_observer_rhs(P, variant, plant_rhs, ref, grid):
    """RHS of the observer-based closed loop (§4-§6 and the one-change variants of §8)."""
    k1, k2 = P["k_1"], P["k_2"]
    K, K2 = P["K"], P["K_2"]
    C1, C2, pi2 = P["C_1"], P["C_2"], P["pi_2"]
    g1, g2, gS, gH, gs1 = P["gamma_1"], P["gamma_2"], P["gamma_S"], P["gamma_H"], P["gamma_s1"]
    sg1, sg2, sgS, sgH, sgs1 = P["sigma_1"], P["sigma_2"], P["sigma_S"], P["sigma_H"], P["sigma_s1"]
    if variant == "no_sigma":  # f3: sigma = 0 in every law
        sg1 = sg2 = sgS = sgH = sgs1 = 0.0
    beta, vt, W0 = P["beta"], P["vartheta"], P["W0"]
    umin, umax, taudot = P["u_min"], P["u_max"], P["taudot"]
    N, dN = _nussbaum({"N_z2sin": "z2sin", "N_expcos": "expcos"}.get(variant, "z2cos"))

    dsc = variant != "no_dsc"
    delay_comp = variant != "no_delay_comp"
    exact_hdot = variant == "exact_hdot"
    has_lambda = variant != "no_lambda"
    sat_comp = variant not in ("no_sat_comp",)
    last_nussbaum = variant == "nussbaum_last_step"
    cross = variant == "cross_z1sq"
    ch_hat_i = variant == "CH_hatI"

    def rhs(t, s, u_del, want_signals=False, t_d=None):
        x1, x2 = s[0], s[1]
        xh1, xh2 = s[2], s[3]
        W1, W2, WH, Ws1, WS = s[_W1], s[_W2], s[_WH], s[_WS1], s[_WS]
        zeta, lam, om2, I, zeta2 = s[_ZETA], s[_LAM], s[_OM2], s[_I], s[_ZETA2]
        if not has_lambda:
            lam = 0.0
        y = x1
        yr, ydr, yddr = ref(t)

        e1 = y - xh1
        if exact_hdot:
            S, dS_dy, dS_dxh2 = grid.s2_with_grad(y, xh2)
        else:
            S = grid.s2(y, xh2)
        Ss1 = grid.s1(y)
        Fb1 = W1 @ S
        F2 = W2 @ S
        Hh = WH @ S

        # step 1 (39)-(42)
        z1 = y - yr
        beta1 = (C1 + 5.0) * z1 + Ws1 @ Ss1 - ydr
        Nz = N(zeta)
        alpha1 = Nz * beta1
        dzeta = z1 * beta1 / K
        dW1 = g1 * z1 * S - sg1 * (W1 - W0)
        dWs1 = gs1 * z1 * Ss1 - sgs1 * (Ws1 - W0)

        # observer (16)
        dxh1 = xh2 + Fb1 + k1 * e1
        dxh2 = Hh * u_del + F2 + k2 * e1

        # DSC filter (27) or, for no_dsc, the analytic derivative of alpha_1 (§8(b))
        if dsc:
            omega2 = om2
            domega2 = (alpha1 - om2) / pi2
            dom2_state = domega2
        else:
            omega2 = alpha1
            ydothat = dxh1
            dSs1_dy = (-2.0 / grid.w2) * (y - grid.c) * Ss1
            dbeta1 = (C1 + 5.0) * (ydothat - ydr) + dWs1 @ Ss1 + (Ws1 @ dSs1_dy) * ydothat - yddr
            domega2 = dN(zeta) * dzeta * beta1 + Nz * dbeta1
            dom2_state = 0.0

        # last step (63), (64), (71)-(74)
        if delay_comp:
            z2 = xh2 - omega2 - lam + Hh * I
        else:
            z2 = xh2 - omega2 - lam
        dWH = gH * z2 * S - sgH * (WH - W0)
        if not delay_comp:
            CH = F2 + k2 * e1
            ws_term = 0.0
            dWS = None
        else:
            CH = F2 + k2 * e1 + (Hh * I if ch_hat_i else (dWH @ S) * I)
            if exact_hdot:  # f5: W_H^T (dS/dZ_k) Zdot_k I, Zdot = [Xhatdot_1, Xhatdot_2]
                ws_term = ((WH @ dS_dy) * dxh1 + (WH @ dS_dxh2) * dxh2) * I
                dWS = None
            else:
                SS = grid.s4(y, xh2, Hh, I)
                ws_term = WS @ SS
                dWS = gS * z2 * SS - sgS * (WS - W0)
        cprev = z1 * z1 * z2 if cross else z1
        M = (C2 + 3.0) * z2 + cprev + ws_term + CH - domega2
        tdu = taudot * u_del if delay_comp else 0.0

        dzeta2 = 0.0
        if last_nussbaum:  # (c2)
            beta2 = M + beta * lam + Hh * tdu
            v = N(zeta2) * beta2
            dzeta2 = z2 * beta2 / K2
            u = _sat(v, umin, umax)
            dlam = -beta * lam + Hh * (u - v)
        else:
            den = Hh * Hh + vt
            v = -Hh / den * M - tdu - beta * lam * _sign(Hh)
            u = _sat(v, umin, umax)
            dlam = vt / den * M - beta * abs(Hh) * lam
            if sat_comp:
                dlam += Hh * (u - v)
        if not has_lambda:
            dlam = 0.0
        dW2 = g2 * z2 * S - sg2 * (W2 - W0)
        dI = u - (1.0 - taudot) * u_del

        dx1, dx2 = plant_rhs(t, x1, x2, u_del, t if t_d is None else t_d)

        ds = np.empty(_N_OBS)
        ds[0], ds[1], ds[2], ds[3] = dx1, dx2, dxh1, dxh2
        ds[_W1] = dW1
        ds[_W2] = dW2
        ds[_WH] = dWH
        ds[_WS1] = dWs1
        if dWS is None:
            ds[_WS] = 0.0
        else:
            ds[_WS] = dWS
        ds[_ZETA] = dzeta
        ds[_LAM] = dlam
        ds[_OM2] = dom2_state
        ds[_I] = dI
        ds[_ZETA2] = dzeta2
        if not want_signals:
            return ds, u, None
        sig = {
            "v": v,
            "u": u,
            "zeta": zeta,
            "zeta2": zeta2 if last_nussbaum else 0.0,
            "nussbaum": Nz,
            "nussbaum2": N(zeta2) if last_nussbaum else 0.0,
            "lambda": lam,
            "z1": z1,
            "z2": z2,
            "hhat": Hh,
            "I": I,
            "y_ref": yr,
            "xhat": (xh1, xh2),
        }
        return ds, u, sig

    def alpha1_at(t, s):
        y = s[0]
        yr, ydr, _ = ref(t)
        beta1 = (C1 + 5.0) * (y - yr) + s[_WS1] @ grid.s1(y) - ydr
        return N(s[_ZETA]) * beta1

    return rhs, alpha1_at


def _make_multi_rhs(P, plant_rhs, ref, grid, sign_g2):
    """RHS of the state-feedback multi-Nussbaum comparator, §8(c), n = 2."""
    K1, K2 = P["K"], P["K_2"]
    C1, C2, pi2 = P["C_1"], P["C_2"], P["pi_2"]
    g2, gs1 = P["gamma_2"], P["gamma_s1"]
    sg2, sgs1 = P["sigma_2"], P["sigma_s1"]
    W0, umin, umax = P["W0"], P["u_min"], P["u_max"]
    N, _ = _nussbaum("z2cos")

    def rhs(t, s, u_del, want_signals=False, t_d=None):
        x1, x2 = s[0], s[1]
        Ws1, W2 = s[_MWS1], s[_MW2]
        zeta1, zeta2, om2 = s[_MZ1], s[_MZ2], s[_MOM2]
        y = x1
        yr, ydr, _ = ref(t)

        Ss1 = grid.s1(y)
        z1 = y - yr
        beta1 = (C1 + 5.0) * z1 + Ws1 @ Ss1 - ydr
        N1 = N(zeta1)
        alpha1 = N1 * beta1
        dzeta1 = z1 * beta1 / K1
        domega2 = (alpha1 - om2) / pi2

        z2 = x2 - om2
        Sx = grid.s2(y, x2)
        beta2 = (C2 + 3.0) * z2 + W2 @ Sx - domega2
        N2 = N(zeta2)
        v = N2 * beta2
        u = _sat(v, umin, umax)
        dzeta2 = z2 * beta2 / K2

        dWs1 = gs1 * z1 * Ss1 - sgs1 * (Ws1 - W0)
        dW2 = g2 * z2 * Sx - sg2 * (W2 - W0)
        dx1, dx2 = plant_rhs(t, x1, x2, u_del, t if t_d is None else t_d)

        ds = np.empty(_N_MULTI)
        ds[0], ds[1] = dx1, dx2
        ds[_MWS1] = dWs1
        ds[_MW2] = dW2
        ds[_MZ1] = dzeta1
        ds[_MZ2] = dzeta2
        ds[_MOM2] = domega2
        if not want_signals:
            return ds, u, None
        sig = {
            "v": v,
            "u": u,
            "zeta": zeta1,
            "zeta2": zeta2,
            "nussbaum": N1,
            "nussbaum2": N2,
            "lambda": 0.0,
            "z1": z1,
            "z2": z2,
            "hhat": 0.0,
            "I": 0.0,
            "y_ref": yr,
            "xhat": (x1, x2 / sign_g2),  # measured X (§8(c) outputs)
        }
        return ds, u, sig

    def alpha1_at(t, s):
        y = s[0]
        yr, ydr, _ = ref(t)
        beta1 = (C1 + 5.0) * (y - yr) + s[_MWS1] @ grid.s1(y) - ydr
        return N(s[_MZ1]) * beta1

    return rhs, alpha1_at


def _initial_state(P, variant, alpha1_at):
    if variant == "multi_nussbaum":
        s = np.zeros(_N_MULTI)
        s[_MX] = P["x0"]
        s[_MWS1] = P["W_s1_0"]
        s[_MW2] = P["W_2_0"]
        s[_MZ1] = P["zeta_0"]
        s[_MZ2] = P["zeta2_0"]
        s[_MOM2] = alpha1_at(0.0, s)  # omega_2(0) = alpha_1(0)
        return s
    s = np.zeros(_N_OBS)
    s[_X] = P["x0"]
    s[_XH] = P["xhat0"]
    s[_W1] = P["W_1_0"]
    s[_W2] = P["W_2_0"]
    s[_WH] = P["W_H_0"]
    s[_WS1] = P["W_s1_0"]
    s[_WS] = P["W_S_0"]
    s[_ZETA] = P["zeta_0"]
    s[_LAM] = 0.0 if variant == "no_lambda" else P["lambda_0"]
    s[_I] = P["tau"] * P["u_pre"]  # I(0) = tau(0) u_pre
    s[_ZETA2] = P["zeta2_0"] if variant == "nussbaum_last_step" else 0.0
    s[_OM2] = alpha1_at(0.0, s) if variant != "no_dsc" else 0.0  # no_dsc: no filter state (unused)
    return s


# ------------------------------------------------------------------------------------------------
# Simulator
# ------------------------------------------------------------------------------------------------

DISCONTINUITY_RULES = ("step_start", "stage")


def _load_step_time(example: str, t_step, dt: float, T: float, discontinuity: str):
    """The time the load step's switch is compared with (scalar or (B,) like ``t_step``).

    ``"stage"``: ``t_step`` itself, compared with every stage time (the rule before 2026-12-15).
    ``"step_start"`` (spec §7 since 2026-12-15): compared with the step's start time t_k; t_s must be
    a grid point (checked for t_s in [0, T]; a step outside the horizon is never crossed) and is
    snapped to ``k_s dt``, so that ``t_k >= k_s dt`` is exactly ``k >= k_s``.
    """
    if discontinuity not in DISCONTINUITY_RULES:
        raise ValueError(f"discontinuity must be one of {DISCONTINUITY_RULES}, got {discontinuity!r}")
    if example != "example2" or discontinuity == "stage":
        return t_step
    ts = np.asarray(t_step, dtype=float)
    p = ts / dt
    k_s = np.round(p)
    off = np.abs(k_s * dt - ts) > 1e-9 * np.maximum(1.0, np.abs(ts))
    inside = (ts >= 0.0) & (ts <= T + 1e-9 * max(1.0, T))
    if np.any(off & inside):
        bad = float(ts[off & inside].flat[0]) if ts.ndim else float(ts)
        raise ValueError(
            f"the load step t_s = {bad} is not a grid point of dt = {dt} (t_s/dt = {bad / dt}); "
            f"the step_start rule (spec §7) needs t_s/dt whole"
        )
    k_s = np.where(off, np.ceil(p), k_s)  # outside [0, T]: the first grid index at or after t_s
    snapped = k_s * dt
    return float(snapped) if snapped.ndim == 0 else snapped



def simulate_reference(
    example: str,
    variant: str = "proposed",
    T: float | None = None,
    dt: float | None = None,
    record_every: int = 1,
    overrides: dict | None = None,
    discontinuity: str = "step_start",
) -> dict[str, np.ndarray]:
    """Simulate one closed loop of spec §11 with the variant of §8; RK4 3/8 rule, fixed step.

    Args:
        example: ``"example1"`` or ``"example2"``.
        variant: one of :data:`VARIANTS`.
        T: horizon (default: 20 s / 40 min).
        dt: step (default: 1e-3 / 2e-3).
        record_every: record the stage-1 signals at grid points ``k dt`` with ``k % record_every == 0``.
        overrides: spec parameter names -> values (e.g. ``{"K": 5, "sigma_s1": 0}``), see
            :func:`reference_params`.
        discontinuity: how Example 2's load step d_1 is read inside a step: ``"step_start"`` (spec §7
            since 2026-12-15: at the step's start time t_k for every stage; t_s must be a grid point)
            or ``"stage"`` (at each stage time: stage 4 of the step into t_s already sees the step).

    Returns:
        dict of arrays: ``t, y, y_ref, v, u, zeta, zeta2, nussbaum, nussbaum2, lambda, z1, z2, hhat, I``
        of shape ``(T_rec,)``, ``x`` and ``xhat`` of shape ``(T_rec, 2)``, and ``diverged_at`` (0-d,
        NaN when bounded). ``x`` is the plant state in original coordinates; ``xhat`` is the observer
        state (estimate of X), or the measured X for ``multi_nussbaum``.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    P = reference_params(example, overrides)
    T = float(P["T"] if T is None else T)
    dt = float(P["dt"] if dt is None else dt)
    record_every = int(record_every)
    if record_every < 1:
        raise ValueError("record_every must be >= 1")
    n_steps = int(round(T / dt))
    if abs(n_steps * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T = {T} is not a multiple of dt = {dt}")
    tau, u_pre = float(P["tau"]), float(P["u_pre"])
    if tau < dt:
        raise ValueError(f"the delay line needs tau >= dt (tau = {tau}, dt = {dt})")

    if example == "example2":
        plant_rhs, ref, sign_g2 = _plant_example2(P, _load_step_time(example, P["t_step"], dt, T, discontinuity))
    else:
        _load_step_time(example, None, dt, T, discontinuity)  # validates the rule's name
        plant_rhs, ref, sign_g2 = _plant_example1(P)
    at_start = discontinuity == "step_start"
    grid = _Grid(P["lo"], P["hi"], P["width"])
    if variant == "multi_nussbaum":
        rhs, alpha1_at = _make_multi_rhs(P, plant_rhs, ref, grid, sign_g2)
    else:
        rhs, alpha1_at = _make_observer_rhs(P, variant, plant_rhs, ref, grid)
    s = _initial_state(P, variant, alpha1_at)

    u_hist = np.zeros(n_steps + 1)
    n_stored = 0

    if P["pre_history"] not in ("step", "interp"):
        raise ValueError(f"pre_history must be 'step' or 'interp', got {P['pre_history']!r}")
    interp_pre = P["pre_history"] == "interp"

    def u_delayed(t_stage):
        a = t_stage - tau
        if a < 0 and not interp_pre:
            return u_pre
        p = a / dt
        k0 = math.floor(p)
        frac = p - k0
        if k0 < 0:  # "interp": samples at negative grid times are u_pre
            if k0 < -1:
                return u_pre
            return u_pre + frac * (u_hist[0] - u_pre)
        newest = n_stored - 1
        if k0 > newest:  # cannot happen with tau >= dt
            raise RuntimeError("delay read beyond the stored history")
        u0 = u_hist[k0]
        u1 = u_hist[k0 + 1] if k0 + 1 <= newest else u_hist[newest]
        return u0 + frac * (u1 - u0)

    n_rec = n_steps // record_every + 1
    rec = {key: np.zeros(n_rec) for key in _SIGNAL_KEYS}
    rec["t"] = np.zeros(n_rec)
    rec["y"] = np.zeros(n_rec)
    rec["y_ref"] = np.zeros(n_rec)
    rec["x"] = np.zeros((n_rec, 2))
    rec["xhat"] = np.zeros((n_rec, 2))
    n_done = 0
    diverged_at = math.nan

    with np.errstate(all="ignore"):
        for k in range(n_steps + 1):
            t0 = k * dt
            want = k % record_every == 0
            k1, u_k, sig = rhs(t0, s, u_delayed(t0), want)
            if want:
                i = n_done
                rec["t"][i] = t0
                rec["y"][i] = s[0]
                rec["x"][i] = s[0:2]
                rec["xhat"][i] = sig["xhat"]
                rec["y_ref"][i] = sig["y_ref"]
                for key in _SIGNAL_KEYS:
                    rec[key][i] = sig[key]
                n_done += 1
            if k == n_steps:
                break
            u_hist[n_stored] = u_k  # push u(t_k) before stages 2-4
            n_stored += 1
            t1 = (k + 1) * dt
            ta = t0 + dt * _ONE_THIRD
            tb = t0 + dt * _TWO_THIRDS
            k2, _, _ = rhs(ta, s + dt * k1 * _ONE_THIRD, u_delayed(ta), False, t0 if at_start else ta)
            k3, _, _ = rhs(tb, s + dt * (k2 - k1 * _ONE_THIRD), u_delayed(tb), False, t0 if at_start else tb)
            k4, _, _ = rhs(t1, s + dt * (k1 - k2 + k3), u_delayed(t1), False, t0 if at_start else t1)
            s_new = s + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
            if not np.all(np.isfinite(s_new)) or np.max(np.abs(s_new)) > _DIVERGENCE_BOUND:
                diverged_at = t1
                break
            s = s_new

    out = {key: val[:n_done] for key, val in rec.items()}
    out["diverged_at"] = np.array(diverged_at)
    return out


# ------------------------------------------------------------------------------------------------
# Batched simulator: B plants at once, every per-plant quantity a (B,) array (no loop over plants)
# ------------------------------------------------------------------------------------------------

_SCALAR_ONLY = ("T", "dt", "T_tr")  # one value for the whole batch (pre_history: a string)


def _bdot(W, S):
    """Per-plant dot product of two (B, r) arrays -> (B,)."""
    return np.einsum("bj,bj->b", W, S)


def _batch_params(example: str, params: dict | None, batch: int | None) -> tuple[dict, int]:
    """:func:`reference_params` with every per-plant entry as a float (B,) array; returns (P, B).

    x(0) and Xhat(0) become ``x0_1, x0_2, xhat0_1, xhat0_2``. B is ``batch`` or, when None, the length
    of the (B,) arrays among ``params`` (1 if every value is a scalar).
    """
    P = reference_params(example, params)
    for key in ("x0", "xhat0"):
        comps = tuple(P.pop(key))
        if len(comps) != 2:
            raise ValueError(f"{key}: expected two components (n = 2), got {len(comps)}")
        P[f"{key}_1"], P[f"{key}_2"] = comps
    arrays, sizes = {}, {}
    for key, val in P.items():
        if val is None or isinstance(val, str):
            continue
        a = np.asarray(val, dtype=float)
        if key in _SCALAR_ONLY:
            if a.ndim:
                raise ValueError(f"{key}: one scalar for the whole batch, got shape {a.shape}")
            P[key] = float(a)
            continue
        if a.ndim > 1:
            raise ValueError(f"{key}: expected a scalar or a (B,) array, got shape {a.shape}")
        if a.ndim == 1 and a.shape[0] != 1:
            sizes[key] = a.shape[0]
        arrays[key] = a
    lengths = set(sizes.values())
    if batch is None:
        if len(lengths) > 1:
            raise ValueError(f"per-plant parameters of different lengths: {sizes}")
        B = lengths.pop() if lengths else 1
    else:
        B = int(batch)
        if B < 1:
            raise ValueError(f"batch must be >= 1, got {batch!r}")
        wrong = {k: n for k, n in sizes.items() if n != B}
        if wrong:
            raise ValueError(f"per-plant parameters must have length batch = {B}: {wrong}")
    for key, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{key}: expected finite values, got {a}")
        P[key] = np.array(np.broadcast_to(a.reshape(-1) if a.ndim else a, (B,)), dtype=float)
    return P, B


class _BatchGrid:
    """Per-plant RBF regressors of spec §2: centres (B, 4), bases (B, 4), (B, 16), (B, 256)."""

    def __init__(self, lo, hi, width):
        self.c = np.linspace(lo, hi, 4, axis=-1)  # (B, 4), row b = linspace(lo_b, hi_b, 4)
        self.w2 = width * width  # (B,)
        self._w2_2 = self.w2[:, None]
        self._w2_3 = self.w2[:, None, None]

    def s1(self, y):  # S([y]), (B, 4)
        d = y[:, None] - self.c
        return np.exp(-(d * d) / self._w2_2)

    def s2(self, z0, z1):  # S([z0, z1]), (B, 16), row-major: z0 slowest
        d0 = z0[:, None] - self.c
        d1 = z1[:, None] - self.c
        D = (d0 * d0)[:, :, None] + (d1 * d1)[:, None, :]
        return np.exp(-D.reshape(D.shape[0], 16) / self._w2_2)

    def s2_with_grad(self, z0, z1):
        d0 = z0[:, None] - self.c
        d1 = z1[:, None] - self.c
        D = (d0 * d0)[:, :, None] + (d1 * d1)[:, None, :]
        S = np.exp(-D / self._w2_3)
        g = (-2.0 / self.w2)[:, None, None]
        dS0 = g * d0[:, :, None] * S
        dS1 = g * d1[:, None, :] * S
        B = S.shape[0]
        return S.reshape(B, 16), dS0.reshape(B, 16), dS1.reshape(B, 16)

    def s4(self, z0, z1, z2, z3):  # S([z0, z1, z2, z3]), (B, 256), row-major
        c = self.c
        a0 = (z0[:, None] - c) ** 2
        a1 = (z1[:, None] - c) ** 2
        a2 = (z2[:, None] - c) ** 2
        a3 = (z3[:, None] - c) ** 2
        D = (
            a0[:, :, None, None, None]
            + a1[:, None, :, None, None]
            + a2[:, None, None, :, None]
            + a3[:, None, None, None, :]
        ).reshape(z0.shape[0], 256)
        np.negative(D, out=D)  # in place: exp(-D / w^2), the same operations as _Grid.s4
        np.divide(D, self._w2_2, out=D)
        return np.exp(D, out=D)


def _nussbaum_np(kind: str):
    """Elementwise N and N' (numpy) for the kinds of :func:`_nussbaum`."""
    if kind == "z2cos":
        return (lambda z: z * z * np.cos(z)), (lambda z: 2.0 * z * np.cos(z) - z * z * np.sin(z))
    if kind == "z2sin":
        return (lambda z: z * z * np.sin(z)), (lambda z: 2.0 * z * np.sin(z) + z * z * np.cos(z))
    if kind == "expcos":
        half_pi = 0.5 * math.pi

        def n(z):
            return np.exp(0.5 * z * z) * np.cos(half_pi * z)

        def dn(z):
            e = np.exp(0.5 * z * z)
            return z * e * np.cos(half_pi * z) - half_pi * e * np.sin(half_pi * z)

        return n, dn
    raise ValueError(kind)


def _batch_plant_example1(P):
    g1, b2, a2, d1a, d2a = P["g_1"], P["b_2"], P["a_2"], P["d_1_amp"], P["d_2_amp"]

    def rhs(t, x1, x2, u_del, t_d):  # smooth disturbances at the stage time t
        dx1 = g1 * x2 - x1 / (1.0 + x1**4) + d1a * math.sin(t / 3.0)
        dx2 = b2 * u_del / (a2 + np.tanh(1.0 + x1)) - x2 * np.exp(-x1 * x1) - d2a * math.cos(t / 6.0)
        return dx1, dx2

    def ref(t):
        return math.cos(t), -math.sin(t), -math.cos(t)

    return rhs, ref, np.sign(b2)


def _batch_plant_example2(P, t_step):
    V1, V2, Fi, F1, F2 = P["V_1"], P["V_2"], P["F_i"], P["F_1"], P["F_2"]
    kr1, kr2, d2 = P["k_r1"], P["k_r2"], P["d_2"]
    d1s, yr = P["d_1_step"], P["y_r"]
    zero = np.zeros_like(d1s)

    def rhs(t, x1, x2, u_del, t_d):  # load step read at t_d (stage time or step start, per plant t_step)
        d1 = np.where(t_d >= t_step, d1s, zero)
        dx1 = (F1 / V2) * x2 - (F2 / V2) * x1 - kr2 * x1 * x1 + d1 / V2
        dx2 = (Fi / V1) * u_del - (F1 / V1) * x2 - kr1 * x2 * x2 + d2 / V1
        return dx1, dx2

    def ref(t):
        return yr, 0.0, 0.0

    return rhs, ref, np.sign(Fi / V1)


def _make_observer_rhs_batch(P, variant, plant_rhs, ref, grid, B):
    """The observer-based closed loop of :func:`_make_observer_rhs`, on (B, 317) states."""
    k1, k2 = P["k_1"], P["k_2"]
    K, K2 = P["K"], P["K_2"]
    C1, C2, pi2 = P["C_1"], P["C_2"], P["pi_2"]
    g1, g2, gS, gH, gs1 = P["gamma_1"], P["gamma_2"], P["gamma_S"], P["gamma_H"], P["gamma_s1"]
    sg1, sg2, sgS, sgH, sgs1 = P["sigma_1"], P["sigma_2"], P["sigma_S"], P["sigma_H"], P["sigma_s1"]
    if variant == "no_sigma":
        sg1 = sg2 = sgS = sgH = sgs1 = np.zeros(B)
    sg1c, sg2c, sgSc, sgHc, sgs1c = (a[:, None] for a in (sg1, sg2, sgS, sgH, sgs1))
    beta, vt, W0 = P["beta"], P["vartheta"], P["W0"]
    W0c = W0[:, None]
    umin, umax, taudot = P["u_min"], P["u_max"], P["taudot"]
    N, dN = _nussbaum_np({"N_z2sin": "z2sin", "N_expcos": "expcos"}.get(variant, "z2cos"))

    dsc = variant != "no_dsc"
    delay_comp = variant != "no_delay_comp"
    exact_hdot = variant == "exact_hdot"
    has_lambda = variant != "no_lambda"
    sat_comp = variant != "no_sat_comp"
    last_nussbaum = variant == "nussbaum_last_step"
    cross = variant == "cross_z1sq"
    ch_hat_i = variant == "CH_hatI"
    zeros = np.zeros(B)

    def rhs(t, s, u_del, want_signals=False, t_d=None):
        x1, x2, xh1, xh2 = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        W1, W2, WH, Ws1, WS = s[:, _W1], s[:, _W2], s[:, _WH], s[:, _WS1], s[:, _WS]
        zeta, lam, om2, I, zeta2 = s[:, _ZETA], s[:, _LAM], s[:, _OM2], s[:, _I], s[:, _ZETA2]
        if not has_lambda:
            lam = zeros
        y = x1
        yr, ydr, yddr = ref(t)

        e1 = y - xh1
        if exact_hdot:
            S, dS_dy, dS_dxh2 = grid.s2_with_grad(y, xh2)
        else:
            S = grid.s2(y, xh2)
        Ss1 = grid.s1(y)
        Fb1 = _bdot(W1, S)
        F2 = _bdot(W2, S)
        Hh = _bdot(WH, S)

        z1 = y - yr
        beta1 = (C1 + 5.0) * z1 + _bdot(Ws1, Ss1) - ydr
        Nz = N(zeta)
        alpha1 = Nz * beta1
        dzeta = z1 * beta1 / K
        dW1 = (g1 * z1)[:, None] * S - sg1c * (W1 - W0c)
        dWs1 = (gs1 * z1)[:, None] * Ss1 - sgs1c * (Ws1 - W0c)

        dxh1 = xh2 + Fb1 + k1 * e1
        dxh2 = Hh * u_del + F2 + k2 * e1

        if dsc:
            omega2 = om2
            domega2 = (alpha1 - om2) / pi2
            dom2_state = domega2
        else:
            omega2 = alpha1
            ydothat = dxh1
            dSs1_dy = (-2.0 / grid.w2)[:, None] * (y[:, None] - grid.c) * Ss1
            dbeta1 = (C1 + 5.0) * (ydothat - ydr) + _bdot(dWs1, Ss1) + _bdot(Ws1, dSs1_dy) * ydothat - yddr
            domega2 = dN(zeta) * dzeta * beta1 + Nz * dbeta1
            dom2_state = 0.0

        if delay_comp:
            z2 = xh2 - omega2 - lam + Hh * I
        else:
            z2 = xh2 - omega2 - lam
        dWH = (gH * z2)[:, None] * S - sgHc * (WH - W0c)
        dWS = None
        if not delay_comp:
            CH = F2 + k2 * e1
            ws_term = 0.0
        else:
            CH = F2 + k2 * e1 + (Hh * I if ch_hat_i else _bdot(dWH, S) * I)
            if exact_hdot:
                ws_term = (_bdot(WH, dS_dy) * dxh1 + _bdot(WH, dS_dxh2) * dxh2) * I
            else:
                SS = grid.s4(y, xh2, Hh, I)
                ws_term = _bdot(WS, SS)
                dWS = SS  # (gS z2) S_S - sigma_S (W_S - W^0), computed in place below
        cprev = z1 * z1 * z2 if cross else z1
        M = (C2 + 3.0) * z2 + cprev + ws_term + CH - domega2
        tdu = taudot * u_del if delay_comp else 0.0

        dzeta2 = 0.0
        if last_nussbaum:
            beta2 = M + beta * lam + Hh * tdu
            v = N(zeta2) * beta2
            dzeta2 = z2 * beta2 / K2
            u = np.clip(v, umin, umax)
            dlam = -beta * lam + Hh * (u - v)
        else:
            den = Hh * Hh + vt
            v = -Hh / den * M - tdu - beta * lam * np.sign(Hh)
            u = np.clip(v, umin, umax)
            dlam = vt / den * M - beta * np.abs(Hh) * lam
            if sat_comp:
                dlam = dlam + Hh * (u - v)
        if not has_lambda:
            dlam = 0.0
        dW2 = (g2 * z2)[:, None] * S - sg2c * (W2 - W0c)
        dI = u - (1.0 - taudot) * u_del

        dx1, dx2 = plant_rhs(t, x1, x2, u_del, t if t_d is None else t_d)

        ds = np.empty((B, _N_OBS))
        ds[:, 0], ds[:, 1], ds[:, 2], ds[:, 3] = dx1, dx2, dxh1, dxh2
        ds[:, _W1] = dW1
        ds[:, _W2] = dW2
        ds[:, _WH] = dWH
        ds[:, _WS1] = dWs1
        if dWS is None:
            ds[:, _WS] = 0.0
        else:  # the 256-wide block in place (it dominates the cost): same operations as the single path
            leak = ds[:, _WS]
            np.subtract(WS, W0c, out=leak)
            np.multiply(sgSc, leak, out=leak)
            np.multiply((gS * z2)[:, None], dWS, out=dWS)
            np.subtract(dWS, leak, out=leak)
        ds[:, _ZETA] = dzeta
        ds[:, _LAM] = dlam
        ds[:, _OM2] = dom2_state
        ds[:, _I] = dI
        ds[:, _ZETA2] = dzeta2
        if not want_signals:
            return ds, u, None
        sig = {"v": v, "u": u, "zeta": zeta, "nussbaum": Nz, "lambda": lam + zeros, "z1": z1, "z2": z2,
               "hhat": Hh, "I": I, "y_ref": yr + zeros, "xhat": (xh1, xh2)}
        if last_nussbaum:
            sig["zeta2"] = zeta2
            sig["nussbaum2"] = N(zeta2)
        return ds, u, sig

    def alpha1_at(t, s):
        y = s[:, 0]
        yr, ydr, _ = ref(t)
        beta1 = (C1 + 5.0) * (y - yr) + _bdot(s[:, _WS1], grid.s1(y)) - ydr
        return N(s[:, _ZETA]) * beta1

    return rhs, alpha1_at


def _make_multi_rhs_batch(P, plant_rhs, ref, grid, sign_g2, B):
    """The multi-Nussbaum comparator of :func:`_make_multi_rhs`, on (B, 25) states."""
    K1, K2 = P["K"], P["K_2"]
    C1, C2, pi2 = P["C_1"], P["C_2"], P["pi_2"]
    g2, gs1 = P["gamma_2"], P["gamma_s1"]
    sg2c, sgs1c = P["sigma_2"][:, None], P["sigma_s1"][:, None]
    W0c, umin, umax = P["W0"][:, None], P["u_min"], P["u_max"]
    N, _ = _nussbaum_np("z2cos")
    zeros = np.zeros(B)

    def rhs(t, s, u_del, want_signals=False, t_d=None):
        x1, x2 = s[:, 0], s[:, 1]
        Ws1, W2 = s[:, _MWS1], s[:, _MW2]
        zeta1, zeta2, om2 = s[:, _MZ1], s[:, _MZ2], s[:, _MOM2]
        y = x1
        yr, ydr, _ = ref(t)

        Ss1 = grid.s1(y)
        z1 = y - yr
        beta1 = (C1 + 5.0) * z1 + _bdot(Ws1, Ss1) - ydr
        N1 = N(zeta1)
        alpha1 = N1 * beta1
        dzeta1 = z1 * beta1 / K1
        domega2 = (alpha1 - om2) / pi2

        z2 = x2 - om2
        Sx = grid.s2(y, x2)
        beta2 = (C2 + 3.0) * z2 + _bdot(W2, Sx) - domega2
        N2 = N(zeta2)
        v = N2 * beta2
        u = np.clip(v, umin, umax)
        dzeta2 = z2 * beta2 / K2

        dWs1 = (gs1 * z1)[:, None] * Ss1 - sgs1c * (Ws1 - W0c)
        dW2 = (g2 * z2)[:, None] * Sx - sg2c * (W2 - W0c)
        dx1, dx2 = plant_rhs(t, x1, x2, u_del, t if t_d is None else t_d)

        ds = np.empty((B, _N_MULTI))
        ds[:, 0], ds[:, 1] = dx1, dx2
        ds[:, _MWS1] = dWs1
        ds[:, _MW2] = dW2
        ds[:, _MZ1] = dzeta1
        ds[:, _MZ2] = dzeta2
        ds[:, _MOM2] = domega2
        if not want_signals:
            return ds, u, None
        sig = {"v": v, "u": u, "zeta": zeta1, "zeta2": zeta2, "nussbaum": N1, "nussbaum2": N2, "z1": z1,
               "z2": z2, "y_ref": yr + zeros, "xhat": (x1, x2 / sign_g2)}
        return ds, u, sig

    def alpha1_at(t, s):
        y = s[:, 0]
        yr, ydr, _ = ref(t)
        beta1 = (C1 + 5.0) * (y - yr) + _bdot(s[:, _MWS1], grid.s1(y)) - ydr
        return N(s[:, _MZ1]) * beta1

    return rhs, alpha1_at


def _initial_state_batch(P, variant, alpha1_at, B):
    if variant == "multi_nussbaum":
        s = np.zeros((B, _N_MULTI))
        s[:, 0], s[:, 1] = P["x0_1"], P["x0_2"]
        s[:, _MWS1] = P["W_s1_0"][:, None]
        s[:, _MW2] = P["W_2_0"][:, None]
        s[:, _MZ1] = P["zeta_0"]
        s[:, _MZ2] = P["zeta2_0"]
        s[:, _MOM2] = alpha1_at(0.0, s)
        return s
    s = np.zeros((B, _N_OBS))
    s[:, 0], s[:, 1] = P["x0_1"], P["x0_2"]
    s[:, 2], s[:, 3] = P["xhat0_1"], P["xhat0_2"]
    s[:, _W1] = P["W_1_0"][:, None]
    s[:, _W2] = P["W_2_0"][:, None]
    s[:, _WH] = P["W_H_0"][:, None]
    s[:, _WS1] = P["W_s1_0"][:, None]
    s[:, _WS] = P["W_S_0"][:, None]
    s[:, _ZETA] = P["zeta_0"]
    s[:, _LAM] = 0.0 if variant == "no_lambda" else P["lambda_0"]
    s[:, _I] = P["tau"] * P["u_pre"]
    s[:, _ZETA2] = P["zeta2_0"] if variant == "nussbaum_last_step" else 0.0
    s[:, _OM2] = alpha1_at(0.0, s) if variant != "no_dsc" else 0.0
    return s


BATCH_METRIC_KEYS = (
    "bounded", "t_div", "rms_z1", "max_z1", "rms_z1_late", "z1_final", "int_abs_u", "int_u2", "tv_u",
    "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "frac_sat", "peak_obs_err", "rms_obs_err_tr",
    "peak_v", "peak_lam",
)


class _BatchMetrics:
    """Spec §9 metrics, (B,) running sums over every grid point t_k = k dt (stage-1 signals).

    A plant contributes only grid points at which it is still valid (not diverged); once diverged it
    never is again, so a trapezoid segment [t_{k-1}, t_k] counts when the plant is valid at t_k. The
    windowed means (rms_z1 over [T_tr, T], rms_z1_late over [0.75 T, T], rms_obs_err_tr) start at the
    first grid point k_a dt >= the window start and are divided by the length actually integrated,
    (k_last - k_a) dt (= T - T_tr for a plant that reaches T when T_tr is a grid point); NaN when that
    length is 0.
    """

    def __init__(self, B, dt, T, T_tr, observer, second_gain, has_lambda_signal):
        self.dt = dt
        self.k_tr = int(math.ceil(T_tr / dt - 1e-9))
        self.k_late = int(math.ceil(0.75 * T / dt - 1e-9))
        self.observer, self.second, self.lam = observer, second_gain, has_lambda_signal
        z = lambda: np.zeros(B)  # noqa: E731
        self.acc = {key: z() for key in ("int_tr", "seg_tr", "n_tr", "int_late", "seg_late", "int_abs_u",
                                         "int_u2", "tv_u", "n_sat", "n", "n_sign", "n_sign2", "int_obs")}
        neg = lambda: np.full(B, -np.inf)  # noqa: E731
        self.peak = {key: neg() for key in ("max_z1", "zeta", "zeta2", "v", "lam", "obs")}
        self.z1_final = np.full(B, math.nan)
        self.last_sign = z()
        self.last_sign2 = z()
        self.prev = None

    def update(self, k, sig, obs_err, valid):
        A, Pk, dt = self.acc, self.peak, self.dt
        z1, u, v = sig["z1"], sig["u"], sig["v"]
        zero = np.zeros_like(z1)

        def add(key, value, mask=valid):
            A[key] += np.where(mask, value, zero)

        def peak(key, value, mask=valid):
            Pk[key] = np.where(mask, np.maximum(Pk[key], value), Pk[key])

        sq = z1 * z1
        oe2 = obs_err * obs_err if self.observer else None
        if k >= self.k_tr:
            add("n_tr", 1.0)
            peak("max_z1", np.abs(z1))
        if self.prev is not None:
            psq, pu, poe2 = self.prev
            if k > self.k_tr:
                add("int_tr", 0.5 * dt * (psq + sq))
                add("seg_tr", 1.0)
                if self.observer:
                    add("int_obs", 0.5 * dt * (poe2 + oe2))
            if k > self.k_late:
                add("int_late", 0.5 * dt * (psq + sq))
                add("seg_late", 1.0)
            add("int_abs_u", 0.5 * dt * (np.abs(pu) + np.abs(u)))
            add("int_u2", 0.5 * dt * (pu * pu + u * u))
            add("tv_u", np.abs(u - pu))
        self.z1_final = np.where(valid, z1, self.z1_final)
        add("n", 1.0)
        add("n_sat", (u != v).astype(float))
        peak("v", np.abs(v))
        peak("zeta", np.abs(sig["zeta"]))
        sign = np.sign(sig["nussbaum"])
        add("n_sign", ((sign != 0) & (self.last_sign != 0) & (sign != self.last_sign)).astype(float))
        self.last_sign = np.where(valid & (sign != 0), sign, self.last_sign)
        if self.second:
            peak("zeta2", np.abs(sig["zeta2"]))
            sign2 = np.sign(sig["nussbaum2"])
            add("n_sign2", ((sign2 != 0) & (self.last_sign2 != 0) & (sign2 != self.last_sign2)).astype(float))
            self.last_sign2 = np.where(valid & (sign2 != 0), sign2, self.last_sign2)
        if self.lam:
            peak("lam", np.abs(sig["lambda"]))
        if self.observer:
            peak("obs", obs_err)
        self.prev = (sq, u, oe2)

    def result(self, diverged_at):
        A, Pk, dt = self.acc, self.peak, self.dt
        nan = np.full_like(A["n"], math.nan)

        def mean(num, seg):
            return np.where(seg > 0, num / np.where(seg > 0, seg * dt, 1.0), nan)

        def peak(key, present=True):
            return np.where(A["n"] > 0, Pk[key], nan) if present else nan

        return {
            "bounded": np.isnan(diverged_at).astype(float),
            "t_div": diverged_at.copy(),
            "rms_z1": np.sqrt(mean(A["int_tr"], A["seg_tr"])),
            "max_z1": np.where(A["n_tr"] > 0, Pk["max_z1"], nan),
            "rms_z1_late": np.sqrt(mean(A["int_late"], A["seg_late"])),
            "z1_final": self.z1_final.copy(),
            "int_abs_u": A["int_abs_u"].copy(),
            "int_u2": A["int_u2"].copy(),
            "tv_u": A["tv_u"].copy(),
            "n_sign_N": A["n_sign"].copy(),
            "peak_zeta": peak("zeta"),
            "n_sign_N2": A["n_sign2"].copy() if self.second else nan,
            "peak_zeta2": peak("zeta2", self.second),
            "frac_sat": np.where(A["n"] > 0, A["n_sat"] / np.maximum(A["n"], 1.0), nan),
            "peak_obs_err": peak("obs", self.observer),
            "rms_obs_err_tr": np.sqrt(mean(A["int_obs"], A["seg_tr"])) if self.observer else nan,
            "peak_v": peak("v"),
            "peak_lam": peak("lam", self.lam),
        }


def simulate_reference_batch(
    example: str,
    variant: str = "proposed",
    T: float | None = None,
    dt: float | None = None,
    params: dict | None = None,
    batch: int | None = None,
    record_every: int = 1,
    discontinuity: str = "step_start",
    transient: float | None = None,
) -> dict:
    """Simulate B closed loops of spec §11 at once (numpy arrays of shape (B,) for every per-plant
    quantity, no loop over plants); same numerics as :func:`simulate_reference`.

    Args:
        example: ``"example1"`` or ``"example2"``.
        variant: one of :data:`VARIANTS`.
        T: horizon (default: 20 s / 40 min). dt: step (default: 1e-3 / 2e-3).
        params: parameter name -> scalar or (B,) array (one value a plant). Names of this module
            (:func:`reference_params`) or the library's (``g1, b2, a2, d1_amp, d2_amp``;
            ``V1, V2, Fi, F1, F2, kr1, kr2, d2, d1_step, t_step``; ``x0_1, x0_2, xhat0_1, xhat0_2``;
            ``zeta0, W_f_0``; design names as in the spec). ``T, dt, T_tr`` and ``pre_history`` are
            one value for the whole batch.
        batch: B (default: the length of the (B,) arrays in ``params``, else 1).
        record_every: record the stage-1 signals at ``k dt`` with ``k % record_every == 0``.
        discontinuity: ``"step_start"`` (default, spec §7) or ``"stage"``, as in :func:`simulate_reference`;
            per-plant ``t_step`` values must each be grid points under ``step_start``.
        transient: T_tr of the metrics (default: 5 s / 10 min).

    Returns:
        dict: ``t`` (n_rec,); signals ``y, y_ref, u, v, z1, z2, zeta, nussbaum`` (n_rec, B), plus
        ``lambda, hhat, I`` (observer designs) and ``zeta2, nussbaum2`` (``nussbaum_last_step``,
        ``multi_nussbaum``); ``x`` and ``xhat`` (n_rec, B, 2); ``diverged_at`` (B,) (NaN when bounded);
        ``metrics``: dict of (B,) arrays keyed as :data:`BATCH_METRIC_KEYS` (spec §9 on every grid point).
        A plant whose new state is non-finite or has max |entry| > 1e6 is frozen at its last finite
        state; its ``diverged_at`` is the time of the offending state, its recorded samples from that
        time on are NaN, and its metrics stop at its last finite state.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    P, B = _batch_params(example, params, batch)
    T = float(P["T"] if T is None else T)
    dt = float(P["dt"] if dt is None else dt)
    T_tr = float(P["T_tr"] if transient is None else transient)
    record_every = int(record_every)
    if record_every < 1:
        raise ValueError("record_every must be >= 1")
    n_steps = int(round(T / dt))
    if abs(n_steps * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T = {T} is not a multiple of dt = {dt}")
    tau, u_pre = P["tau"], P["u_pre"]
    if np.any(tau < dt):
        raise ValueError(f"the delay line needs tau >= dt (min tau = {tau.min()}, dt = {dt})")
    if P["pre_history"] not in ("step", "interp"):
        raise ValueError(f"pre_history must be 'step' or 'interp', got {P['pre_history']!r}")
    interp_pre = P["pre_history"] == "interp"

    if example == "example2":
        plant_rhs, ref, sign_g2 = _batch_plant_example2(P, _load_step_time(example, P["t_step"], dt, T,
                                                                            discontinuity))
    else:
        _load_step_time(example, None, dt, T, discontinuity)
        plant_rhs, ref, sign_g2 = _batch_plant_example1(P)
    at_start = discontinuity == "step_start"
    grid = _BatchGrid(P["lo"], P["hi"], P["width"])
    multi = variant == "multi_nussbaum"
    if multi:
        rhs, alpha1_at = _make_multi_rhs_batch(P, plant_rhs, ref, grid, sign_g2, B)
    else:
        rhs, alpha1_at = _make_observer_rhs_batch(P, variant, plant_rhs, ref, grid, B)
    s = _initial_state_batch(P, variant, alpha1_at, B)

    # delay line: ring buffer of the grid samples u(t_k), per plant; a read at t_stage - tau_b needs
    # samples back to k - ceil(tau_b/dt) - 1
    L = int(math.ceil(float(tau.max()) / dt)) + 3
    ring = np.zeros((L, B))
    cols = np.arange(B)
    n_stored = 0

    def u_delayed(t_stage):
        a = t_stage - tau
        p = a / dt
        k0f = np.floor(p)
        frac = p - k0f
        k0 = k0f.astype(np.int64)
        newest = n_stored - 1
        if np.any(k0 > newest):  # cannot happen with tau >= dt
            raise RuntimeError("delay read beyond the stored history")
        i0 = np.maximum(k0, 0)
        i1 = np.minimum(np.maximum(k0 + 1, 0), max(newest, 0))
        u0 = ring[i0 % L, cols]
        u1 = ring[i1 % L, cols]
        val = u0 + frac * (u1 - u0)
        pre = np.where(k0 < -1, u_pre, u_pre + frac * (ring[0] - u_pre))  # "interp" for -dt < a < 0
        val = np.where(k0 < 0, pre, val)
        if not interp_pre:
            val = np.where(a < 0, u_pre, val)
        return val

    ks = np.arange(0, n_steps + 1, record_every)
    n_rec = ks.size
    keys = ["y", "y_ref", "u", "v", "z1", "z2", "zeta", "nussbaum"]
    if not multi:
        keys += ["lambda", "hhat", "I"]
    second = variant in ("multi_nussbaum", "nussbaum_last_step")
    if second:
        keys += ["zeta2", "nussbaum2"]
    rec = {key: np.full((n_rec, B), math.nan) for key in keys}
    rec["x"] = np.full((n_rec, B, 2), math.nan)
    rec["xhat"] = np.full((n_rec, B, 2), math.nan)
    metrics = _BatchMetrics(B, dt, T, T_tr, observer=not multi, second_gain=second, has_lambda_signal=not multi)
    active = np.ones(B, dtype=bool)
    diverged_at = np.full(B, math.nan)
    i_rec = 0

    with np.errstate(all="ignore"):
        for k in range(n_steps + 1):
            t0 = k * dt
            k1, u_k, sig = rhs(t0, s, u_delayed(t0), True)
            xh1, xh2 = sig["xhat"]
            obs_err = None
            if not multi:
                obs_err = np.maximum(np.abs(s[:, 0] - xh1), np.abs(s[:, 1] / sign_g2 - xh2))
            metrics.update(k, sig, obs_err, active)
            if k % record_every == 0:
                m = active
                rec["y"][i_rec] = np.where(m, s[:, 0], math.nan)
                for key in keys[1:]:
                    rec[key][i_rec] = np.where(m, sig[key], math.nan)
                rec["x"][i_rec] = np.where(m[:, None], s[:, 0:2], math.nan)
                rec["xhat"][i_rec] = np.where(m[:, None], np.stack([xh1, xh2], axis=1), math.nan)
                i_rec += 1
            if k == n_steps:
                break
            ring[k % L] = u_k  # push u(t_k) before stages 2-4
            n_stored += 1
            t1 = (k + 1) * dt
            ta = t0 + dt * _ONE_THIRD
            tb = t0 + dt * _TWO_THIRDS
            k2, _, _ = rhs(ta, s + dt * k1 * _ONE_THIRD, u_delayed(ta), False, t0 if at_start else ta)
            k3, _, _ = rhs(tb, s + dt * (k2 - k1 * _ONE_THIRD), u_delayed(tb), False, t0 if at_start else tb)
            k4, _, _ = rhs(t1, s + dt * (k1 - k2 + k3), u_delayed(t1), False, t0 if at_start else t1)
            s_new = s + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
            # non-finite entry or max |entry| > 1e6 (a NaN fails the <= test, as does inf)
            bad = ~(np.max(np.abs(s_new), axis=1) <= _DIVERGENCE_BOUND)
            if not bad.any() and active.all():
                s = s_new
                continue
            diverged_at = np.where(active & bad, t1, diverged_at)
            active = active & ~bad
            s = np.where(active[:, None], s_new, s)  # diverged plants stay at their last finite state
            if not active.any():
                break

    out = {"t": ks * dt}
    out.update(rec)
    out["diverged_at"] = diverged_at
    out["metrics"] = metrics.result(diverged_at)
    return out


# ------------------------------------------------------------------------------------------------
# Self-check
# ------------------------------------------------------------------------------------------------


def _example2_steady_state(d1: float, P: dict | None = None) -> tuple[float, float]:
    """Steady state (C_A1, C_Ai) of Example 2 at C_A2 = y_r, load d_1 (spec §11.2 model facts)."""
    P = P or reference_params("example2")
    y = P["y_r"]
    ca1 = (P["F_2"] / P["V_2"] * y + P["k_r2"] * y * y - d1 / P["V_2"]) / (P["F_1"] / P["V_2"])
    cai = (P["F_1"] / P["V_1"] * ca1 + P["k_r1"] * ca1 * ca1 - P["d_2"] / P["V_1"]) / (P["F_i"] / P["V_1"])
    return ca1, cai


if __name__ == "__main__":
    P2 = reference_params("example2")
    rhs2, _, _ = _plant_example2(P2)
    for d1, t_eval, exp_ca1, exp_cai in ((0.0, 0.0, 2.651, 9.57), (5.0, 30.0, 2.151, 6.50)):
        ca1, cai = _example2_steady_state(d1, P2)
        dx = rhs2(t_eval, P2["y_r"], ca1, cai, t_eval)  # d_1 is 0 at t = 0 and 5 at t = 30
        print(
            f"d_1 = {d1}: C_A1 = {ca1:.4f} (spec {exp_ca1}), C_Ai = {cai:.4f} (spec {exp_cai}), xdot = {dx}"
        )
        assert abs(ca1 - exp_ca1) < 1e-3 and abs(cai - exp_cai) < 1e-2
        assert max(abs(dx[0]), abs(dx[1])) < 1e-12
        assert P2["u_min"] <= cai <= P2["u_max"]

    t_start = time.perf_counter()
    r = simulate_reference("example2", "proposed", T=4.0)
    wall = time.perf_counter() - t_start
    print(
        f"example2 proposed, T = 4 min, dt = 2e-3: {wall:.2f} s wall, diverged_at = {float(r['diverged_at'])}"
    )
    for tq in (1.0, 2.0, 4.0):
        i = int(round(tq / 2e-3))
        assert abs(r["t"][i] - tq) < 1e-9
        print(
            f"  t = {tq:3.1f}: y = {r['y'][i]: .6f}  u = {r['u'][i]: .6f}  "
            f"zeta = {r['zeta'][i]: .6f}  lambda = {r['lambda'][i]: .6f}"
        )
    assert np.isnan(r["diverged_at"])

    # identity of spec §5 with the exact bracket (f5): zdot_2 = -(C_2 + 3) z_2 - z_1 up to O(dt^2)
    # (spec: max gap 1e-3, 2e-4 after t = 0.5, against max |zdot_2| = 22.8; central differences)
    r = simulate_reference("example2", "exact_hdot", T=4.0)
    zdot2 = (r["z2"][2:] - r["z2"][:-2]) / (2 * 2e-3)
    gap = np.abs(zdot2 + (P2["C_2"] + 3.0) * r["z2"][1:-1] + r["z1"][1:-1])
    late = r["t"][1:-1] > 0.5
    print(
        f"exact_hdot identity: max gap {gap.max():.2e} ({gap[late].max():.2e} after t = 0.5), "
        f"max |zdot_2| {np.abs(zdot2).max():.1f}"
    )
    assert gap.max() < 2e-3 and gap[late].max() < 5e-4

    # the batch against single runs: 3 plants, per-plant k_r1, tau and load-step time (inside T)
    per_plant = {"kr1": np.array([0.428, 0.35, 0.5]), "tau": np.array([0.18, 0.1, 0.3]),
                 "t_step": np.array([0.5, 0.8, 0.3])}
    t_start = time.perf_counter()
    rb = simulate_reference_batch("example2", "proposed", T=1.0, params=per_plant, transient=0.5)
    wall = time.perf_counter() - t_start
    worst = 0.0
    for b in range(3):
        r = simulate_reference("example2", "proposed", T=1.0, overrides={k: v[b] for k, v in per_plant.items()})
        for key in ("y", "u", "v", "zeta", "lambda", "z1", "z2", "I"):
            worst = max(worst, float(np.abs(rb[key][:, b] - r[key]).max() / max(np.abs(r[key]).max(), 1e-3)))
    print(f"batch of 3 (T = 1 min, {wall:.2f} s) against 3 single runs: max relative difference {worst:.1e}; "
          f"rms_z1 after 0.5 min {np.round(rb['metrics']['rms_z1'], 4)}")
    assert worst < 1e-13 and np.all(rb["metrics"]["bounded"] == 1.0)
    print("ok")
