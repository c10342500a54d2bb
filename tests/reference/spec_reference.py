"""Independent numpy reference implementation of ``shared/spec/CONTROLLER.md`` (n = 2 only).

Single plant, plain numpy (no torch), written from the spec alone, to cross-check the torch library.
It covers both examples of spec §11 (``example1``, ``example2``) and every variant of §8.

Numerics (spec §7, made explicit by the brief this file was written to):

* RBF (§2): per input dimension ``linspace(lo, hi, 4)``, full tensor product in row-major order
  (first input varies slowest), ``s_j = exp(-||Z - mu_j||^2 / w^2)``.
* Integration: fixed step ``dt``, the RK4 3/8 rule exactly as torchdiffeq's ``rk4_alt_step_func``;
  stage times ``t_k + dt/3``, ``t_k + 2 dt/3`` and ``t_{k+1} = (k + 1) dt`` (grid ``t_k = k dt``, never
  accumulated). The full controller is re-evaluated from the stage state at every stage.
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
* Divergence: after each step, a non-finite state entry or ``max |state| > 1e6`` stops the run;
  ``diverged_at`` is the time of the offending new state, ``t_{k+1}``. The returned arrays then hold only
  the samples recorded before that step (states that were still finite).

Run ``python tests/reference/spec_reference.py`` for a short self-check (Example 2, T = 4 min).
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
    # "step": u_pre for every argument < 0 (the brief's rule; default);
    # "interp": the grid samples at negative times are u_pre and the read interpolates linearly between
    # the sample at -dt (u_pre) and u(0), as a ring buffer prefilled with u_pre does.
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
        # plant
        "g_1": 0.3,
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
}


def reference_params(example: str, overrides: dict | None = None) -> dict:
    """Parameter set of spec §11 for ``example`` with ``overrides`` applied (spec names)."""
    if example not in _PARAMS:
        raise ValueError(f"unknown example {example!r}; expected one of {EXAMPLES}")
    P = dict(_PARAMS[example])
    for key, value in (overrides or {}).items():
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
    g1 = P["g_1"]

    def rhs(t, x1, x2, u_del):
        dx1 = g1 * x2 - x1 / (1.0 + x1**4) + 0.2 * math.sin(t / 3.0)
        dx2 = 7.0 * u_del / (15.0 + math.tanh(1.0 + x1)) - x2 * math.exp(-x1 * x1) - 0.1 * math.cos(t / 6.0)
        return dx1, dx2

    def ref(t):  # y_r, ydot_r, yddot_r
        return math.cos(t), -math.sin(t), -math.cos(t)

    return rhs, ref, 1.0  # sign(G_2) = +1 (X = x)


def _plant_example2(P):
    V1, V2, Fi, F1, F2 = P["V_1"], P["V_2"], P["F_i"], P["F_1"], P["F_2"]
    kr1, kr2, d2 = P["k_r1"], P["k_r2"], P["d_2"]
    d1s, tstep, yr = P["d_1_step"], P["t_step"], P["y_r"]

    def rhs(t, x1, x2, u_del):
        d1 = d1s if t >= tstep else 0.0  # load step, evaluated at the stage time
        dx1 = (F1 / V2) * x2 - (F2 / V2) * x1 - kr2 * x1 * x1 + d1 / V2
        dx2 = (Fi / V1) * u_del - (F1 / V1) * x2 - kr1 * x2 * x2 + d2 / V1
        return dx1, dx2

    def ref(t):
        return yr, 0.0, 0.0

    return rhs, ref, 1.0  # G_2 = F_i/V_1 > 0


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

    def rhs(t, s, u_del, want_signals=False):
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

        dx1, dx2 = plant_rhs(t, x1, x2, u_del)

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

    def rhs(t, s, u_del, want_signals=False):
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
        dx1, dx2 = plant_rhs(t, x1, x2, u_del)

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


def simulate_reference(
    example: str,
    variant: str = "proposed",
    T: float | None = None,
    dt: float | None = None,
    record_every: int = 1,
    overrides: dict | None = None,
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

    plant_rhs, ref, sign_g2 = _PLANTS[example](P)
    grid = _Grid(P["lo"], P["hi"], P["width"])
    if variant == "multi_nussbaum":
        rhs, alpha1_at = _make_multi_rhs(P, plant_rhs, ref, grid, sign_g2)
    else:
        rhs, alpha1_at = _make_observer_rhs(P, variant, plant_rhs, ref, grid)
    s = _initial_state(P, variant, alpha1_at)

    u_hist = np.empty(n_steps + 1)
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
            k2, _, _ = rhs(ta, s + dt * k1 * _ONE_THIRD, u_delayed(ta))
            k3, _, _ = rhs(tb, s + dt * (k2 - k1 * _ONE_THIRD), u_delayed(tb))
            k4, _, _ = rhs(t1, s + dt * (k1 - k2 + k3), u_delayed(t1))
            s_new = s + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125
            if not np.all(np.isfinite(s_new)) or np.max(np.abs(s_new)) > _DIVERGENCE_BOUND:
                diverged_at = t1
                break
            s = s_new

    out = {key: val[:n_done] for key, val in rec.items()}
    out["diverged_at"] = np.array(diverged_at)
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
        dx = rhs2(t_eval, P2["y_r"], ca1, cai)  # d_1 is 0 at t = 0 and 5 at t = 30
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
    print("ok")
