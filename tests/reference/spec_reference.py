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
the library's (design/_examples.py, systems/_plants.py): ``g1, b2, a2, d1_amp, d2_amp`` (Example 1: x_2dot
= b2 u(t - tau)/(a2 + tanh(1 + x_1)) - ..., sign(G_2) = sign(b2)), ``V1, V2, Fi, F1, F2, kr1, kr2, d2,
d1_step, t_step`` (Example 2), ``tau, x0_1, x0_2, xhat0_1, xhat0_2, zeta0, W_f_0`` (= W_2(0)), ``W0,
W_s1_0, W_1_0, W_S_0, W_H_0, u_min, u_max, u_pre, lo, hi, width`` and the design names ``K, K_2, C_1,
C_2, pi_2, sigma, sigma_s1, gamma_s1, gamma_1, gamma_2, gamma_S, gamma_H, beta, vartheta, k_1, k_2``
(``nodes``/``nodes_S`` only at 4). One difference of defaults: here ``K_2`` left unset follows ``K``
(spec §8(c2): default K_2 = K), per plant; the library's K_2 default is the fixed number 4 / 45, so a
population that varies K should set K_2 explicitly when it is compared with the library. The result
holds the spec §9 metrics per plant, computed on every grid point (trapezoid rule; see
:class:`_BatchMetrics`).

Order-4 scheme (spec §7 "An order-4 scheme", normative since 2026-12-18): ``history="cubic_v"`` in both
simulators; ``history="linear_u"`` is everything above, bit for bit, and stays the default
(:data:`DEFAULT_HISTORY`) until the library has the new scheme. With cubic_v:

* History (item 1): the ring buffer holds v (stage-1 value at each grid point; v_k is a node for stages 2-4
  of step k and later, never for stage 1 of step k); u(t - tau) = sat(vtilde(t - tau)), vtilde the cubic
  Lagrange interpolant through t_{j-1}..t_{j+2} (the four newest nodes where t_{j+2} is not stored;
  :func:`_segment`). s < 0 reads u_pre; for s >= 0 only nodes t >= 0 (degree m - 1 with m < 4 nodes). Each
  (sub-)step lies on one side of t - tau = 0 (a plant's step is split there when tau/dt is not whole) and
  reads that side's rule on all its stages, so the jump at s = 0 is treated as known.
* Events (item 2, ``events=True``, default :data:`DEFAULT_EVENTS`): saturation crossings of v (roots of the
  cubic through the step's stage values, found on a trial step; ``crossing="history"`` takes the cubic
  through v_{k-3}..v_k instead where it has a root), delayed crossings (roots of vtilde(t - tau) = bound on
  the history cubics the read uses) and t - tau = 0 split the plant's step into sub-steps. The batch runs
  max_b m_b + 1 sub-steps for all plants (per-plant times, zero-length padding) in a step where any plant
  has an event and keeps the sub-stepped result only for those plants; the single path finds roots with
  np.polyfit / np.roots, the batch with a vectorised bracketing bisection (:func:`_cubic_roots`).
  ``events=False`` keeps only the known splits (t - tau = 0, and t_s + tau with ``break_at_load_step``).
* Metrics (item 3): rms_z1, rms_z1_late, int_u2, int_abs_u, rms_obs_err_tr are quadrature states through
  the RK stages, switched on by step index (T_tr/dt and 0.75 T/dt must be whole: ValueError naming dt);
  tv_u with the extremum correction and the grid maxima refined by the cubic through neighbouring samples
  (:class:`_Order4Metrics`). int_abs_u (kink where u crosses 0) and rms_obs_err_tr (max over i) are lower
  order where those kinks occur; Example 2 has neither (u >= 0).
* ``tableau``: ``"rk38"`` (default, the 3/8 rule) or ``"rk4"`` (classical).

Two additions the spec does not state, each an option, because the scheme as written is not order 4:

* ``sharp_crossings`` (default True): a sub-step next to a crossing of v evaluates u on one branch of sat
  (u_min, v or u_max, classified at the sub-step's midpoint by the same cubic that gave t*) on all its
  stages, and t* gets one Newton correction t* -= (v(t*) - bound)/v' from v at the sub-step boundary (the
  step is then redone). Without it, the stage of the sub-step that ends at t* sees v = bound + O(h^2)
  (internal stages are second order) and sat() clips that error on one side only, which breaks the RK
  error cancellation: an O(h^3) local error whose size depends on where t* falls in the step (measured:
  errors / dt^4 scattering 0.1..13 over dt = 0.04..0.01, growing like 1/dt). Even with the branch kept,
  the error of the crossing time costs ~|v'| delta^2/2 with |v'| ~ 50-100 at Example 2's crossings, and the
  stage-cubic root alone (delta ~ 1.5e-4 at dt = 0.02) made int_u2 5e-7; the Newton step removes that.
  The guard (:func:`_branch_astray`, the library's ``branch_astray``, the same rule): where the kept branch
  differs from sat(v) at a stage of a sub-step by more than BRANCH_TOLERANCE = 0.5 (u_max - u_min), the
  crossing is not resolved by the step (Example 1 plants where |v| reaches 1e5 inside a step while u sits at
  +-10: the stage cubic misplaces t* or misclassifies a sub-step, int_u2 off by up to 1e2 relative at
  dt = 0.05) and that plant's step is redone with plain sat and no Newton step. A resolved crossing misses
  the bound by O(h^2) at the stages, so as dt -> 0 the guard stops firing and the order is kept (Example 2's
  W2 over 8 plants unchanged: 2.0e-4, 1.2e-5, 7.3e-7 at dt = 0.08, 0.04, 0.02).
* ``break_at_load_step`` (default False, as the spec): Example 2's load step t_s is a known discontinuity of
  the v history too: v has a corner at t_s (the state derivative jumps), so stencils, the history cubic
  for crossings and the metrics' extremum refinement never mix samples on both sides of t_s, and a step is
  split at t_s + tau (where u(t - tau) kinks). Without it, every run over the load step is second order in
  y (errors after t = 20 quadruple per halving) and first order in tv_u (the refinement overshoots the
  corner of u at t_s).

Measured (relative errors |m - m*| / max(|m*|, 1e-6), y: max over the 0.08-min grid relative to max |y*|;
worst over plants 0-7 of the seed-0 population (tau 0.097-0.27); reference: the same full scheme at dt =
0.0025, whose own error is <= 5e-10; LS order over dt = 0.08..0.005 or 0.01). Example 2, T = 40, T_tr = 10:

    scheme (all 3/8 rule)                          dt=0.08   0.04     0.02     0.01     0.005    order
    full: cubic_v, events, sharp, break_at_load  W2 worst  2.0e-4   1.2e-5   7.4e-7   4.3e-8   2.3e-9   4.09
        y                                                   7.7e-5   4.0e-6   2.4e-7   1.4e-8   8.1e-10  4.12
        per metric (worst plant): rms_z1 3.92, rms_z1_late 4.09, int_u2 3.95, int_abs_u 3.98, tv_u 3.93,
        rms_obs_err_tr 4.21, max_z1 4.62, peak_zeta 3.94, peak_lam 3.85, z1_final 4.09 (peak_v, peak_obs_err:
        the initial values, exact); nominal plant alone W2 worst 1.2e-5 at dt = 0.08, 5.2e-7 at 0.04
    full, classical RK4                          W2 worst  1.7e-4   1.2e-5   7.8e-7   4.8e-8            3.93
    full without events                          W2 worst  3.8e-4   3.0e-5   5.7e-6   4.0e-6            2.22
    break only (sharp_crossings=False)           W2 worst  1.7e-4   9.6e-6   1.9e-6   1.8e-7   1.3e-8   3.30
    spec as written (no break, no sharp)         W2 worst  2.2e-3   1.1e-3   5.7e-4   2.9e-4   1.5e-4   0.99
        (tv_u first order; y 7.7e-5 .. 1.5e-7, order 2.2; the other metrics order ~2.1)
    linear_u                                     W2 worst  1.7e-3   3.2e-4   9.1e-5   2.7e-5            1.96

    ("W2 worst": max over rms_z1, rms_z1_late, tv_u, int_u2, y.)

Example 1, T = 2 s (T_tr = 0: rms_z1 over [0, 2], rms_z1_late over [1.5, 2]), nominal plant and population
plants 1-7 (tau 0.25-0.48, tau/dt mostly not whole), reference dt = 0.0015625: cubic_v with events: y
1.3e-4, 7.0e-6, 5.6e-7 at dt = 0.025, 0.0125, 0.00625 (order 4.8 over 0.05..0.00625), every metric order
4.0-5.0 (dt = 0.05 is at the edge of stability for some plants: int_u2 off by 1e2 there); without events
order 2-3; linear_u (against its own fine run) order 1.1-1.6 (y 8.0e-2 .. 4.7e-3): the ramp on (-dt, 0) is
first order, as the spec says.

Remaining lower-order term (not removed): v is C^1 at a crossing (v'' jumps), and the cubic stencils that
straddle t* interpolate with O(dt^2) error where the delayed read passes t* (at t* + tau); that is an
O(dt^3) term whose size depends on where t* falls. On most plants it is invisible; on a perturbed plant
(k_r1 x 0.8, k_r2 / 0.8, x_0 x 0.6, tau = 0.27, T = 3.2) I(t) and int_u2 are third order (error ratios 8 per
halving after t* + tau, int_u2 1.8e-7 at dt = 0.02), y stays order 4. Removing it needs one-sided stencils
at each crossing (a non-uniform node at t*, and the breakpoints t* + tau, t_s + tau propagated).

tau/dt in [1.25, 1.6] (spec §7's closing paragraph): on the nominal plant the full scheme gives W2 worst
1.0e-3 at dt = 0.125 (tau/dt = 1.44) with the 3/8 rule and 2.3e-4 with classical RK4, as the spec says; but
at dt = 0.125 the 3/8 rule gives ~1e-3 for every tau from 0.14 to 0.4 (tau/dt 1.12-3.2; classical 3.1e-4 ..
7.6e-5), and at dt = 0.08 tau/dt from 1.125 to 3.4 gives 1.1-4.7e-5 for both tableaux (4x worse only
at tau/dt <= 1.375). The large errors belong to dt ~ 0.125 (|lambda dt| = 1.26 on the observer mode), not to
tau/dt; the classical tableau is 3-13x better at dt = 0.125, 2x worse at dt = 0.16 (6.8e-4 vs 1.4e-3 on the
nominal plant) and equal at dt <= 0.1.

Cost (wall on a shared 2-core machine): one plant (Example 2, T = 40, dt = 0.02): linear_u 1.35 s; cubic_v
events off 2.82 s, on 3.62 s (8064 instead of 8001 rhs evaluations, +0.8 %; 6 events); the extra wall is the
Python cost of the quadrature states and metrics on one plant. Batch of 32 population plants (dt = 0.04):
linear_u 5.05 s, cubic_v events off 7.22 s (4041 batched evaluations), on 11.41 s (5102, +26 %; 8.1 events per
plant, 98 of 1000 steps split). In a batch, events cost whole sub-steps for all plants.

Run ``python tests/reference/spec_reference.py`` for a short self-check (Example 2, T = 4 min, and a
batch of 3 plants against 3 single runs, under both schemes).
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
    # the library's names (torch_adaptive/design/_examples.py, systems/_plants.py) where they differ from the ones here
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


def _branch(v: float, branch: int, lo: float, hi: float) -> float:
    """One branch of sat (spec §7 item 2, order-4 scheme): a sub-step between saturation crossings keeps
    its branch on every stage: -1 -> lo, +1 -> hi, 0 -> v (unsaturated), 2 -> sat(v)."""
    if branch == 2:
        return _sat(v, lo, hi)
    return lo if branch < 0 else (hi if branch > 0 else v)


def _branch_np(v, branch, lo, hi):
    """:func:`_branch` per plant ((B,) branch codes)."""
    return np.where(branch == 2, np.clip(v, lo, hi), np.where(branch < 0, lo, np.where(branch > 0, hi, v)))


BRANCH_TOLERANCE = 0.5  # the sharp-crossing guard: a kept branch may differ from sat(v) by half of u_max - u_min


def _branch_astray(branch, vs, lo, hi):
    """The guard of ``sharp_crossings`` (per plant: (B,) codes, vs (S, B); or floats): True where the kept branch
    (-1 / 0 / +1; 2 = plain sat) differs from sat(v) at some stage value v of the sub-step by more than
    BRANCH_TOLERANCE (u_max - u_min). A resolved crossing misses the bound by O(h^2) at the stages and keeps its
    branch; an unresolved one (|v| >> u_max - u_min within a step: the stage cubic misplaces t* or misclassifies
    a sub-step) differs by about the span, and that plant's step is redone with plain sat (no Newton step)."""
    vs = np.asarray(vs, dtype=float)
    kept = np.where(branch < 0, lo, np.where(branch > 0, hi, vs))
    gap = np.any(np.abs(kept - np.clip(vs, lo, hi)) > BRANCH_TOLERANCE * (np.asarray(hi) - np.asarray(lo)), axis=0)
    return gap & (np.asarray(branch) != 2)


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

    def rhs(t, s, u_del, want_signals=False, t_d=None, u_branch=None):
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
            u = _sat(v, umin, umax) if u_branch is None else _branch(v, u_branch, umin, umax)
            dlam = -beta * lam + Hh * (u - v)
        else:
            den = Hh * Hh + vt
            v = -Hh / den * M - tdu - beta * lam * _sign(Hh)
            u = _sat(v, umin, umax) if u_branch is None else _branch(v, u_branch, umin, umax)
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

    def rhs(t, s, u_del, want_signals=False, t_d=None, u_branch=None):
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
        u = _sat(v, umin, umax) if u_branch is None else _branch(v, u_branch, umin, umax)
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
    history: str | None = None,
    events: bool | None = None,
    tableau: str | None = None,
    transient: float | None = None,
    crossing: str | None = None,
    break_at_load_step: bool | None = None,
    sharp_crossings: bool | None = None,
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
        history: ``"linear_u"`` (default, :data:`DEFAULT_HISTORY`: the scheme before 2026-12-18, bit for bit)
            or ``"cubic_v"`` (spec §7 "An order-4 scheme"; see the module docstring).
        events: cubic_v only (default :data:`DEFAULT_EVENTS`): split steps at saturation crossings of v and
            of the delayed input (spec §7 item 2). The split at t - tau = 0 is part of cubic_v either way.
        tableau: cubic_v only: ``"rk38"`` (default) or ``"rk4"`` (classical).
        transient: cubic_v only: T_tr of the metrics (default 5 s / 10 min; T_tr/dt and 0.75 T/dt whole).
        crossing: cubic_v only: ``"history"`` (default) or ``"stages"``, where t* of a crossing of v comes from.
        break_at_load_step: cubic_v only (default :data:`DEFAULT_BREAK_AT_LOAD_STEP`): treat Example 2's load
            step t_s like s = 0 in the v history (one-sided stencils, a split at t_s + tau, one-sided extremum
            refinement of the metrics); not in the spec (see the module docstring for why it matters).
        sharp_crossings: cubic_v with events only (default :data:`DEFAULT_SHARP_CROSSINGS`): a sub-step next
            to a crossing of v evaluates u on one branch of sat (u_min, v or u_max) on all its stages instead of
            sat(stage v), and t* gets one Newton correction from v at the sub-step boundary (the step is then
            redone) unless the guard (:func:`_branch_astray`) finds the branch astray from sat(v) at a stage by
            more than half of u_max - u_min (then plain sat, no Newton step, for that plant's step); the spec
            says neither; False is the literal reading (see the module docstring).

    Returns:
        dict of arrays: ``t, y, y_ref, v, u, zeta, zeta2, nussbaum, nussbaum2, lambda, z1, z2, hhat, I``
        of shape ``(T_rec,)``, ``x`` and ``xhat`` of shape ``(T_rec, 2)``, and ``diverged_at`` (0-d,
        NaN when bounded). ``x`` is the plant state in original coordinates; ``xhat`` is the observer
        state (estimate of X), or the measured X for ``multi_nussbaum``. With ``history="cubic_v"`` also
        ``metrics`` (spec §9, floats keyed as :data:`BATCH_METRIC_KEYS`), ``events`` (the event times
        at which steps were split) and ``rhs_evals`` (right-hand-side evaluations).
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
    history, events, tableau, crossing, brk, keep = _scheme_options(history, events, tableau, crossing,
                                                                    break_at_load_step, sharp_crossings)
    if history == "cubic_v":  # spec §7 "An order-4 scheme"
        T_tr = float(P["T_tr"] if transient is None else transient)
        return _simulate_single_order4(example, variant, P, T, dt, T_tr, record_every, discontinuity, events,
                                       tableau, crossing, brk, keep)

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
        sin, cos = (np.sin, np.cos) if np.ndim(t) else (math.sin, math.cos)  # per-plant times (cubic_v)
        dx1 = g1 * x2 - x1 / (1.0 + x1**4) + d1a * sin(t / 3.0)
        dx2 = b2 * u_del / (a2 + np.tanh(1.0 + x1)) - x2 * np.exp(-x1 * x1) - d2a * cos(t / 6.0)
        return dx1, dx2

    def ref(t):
        if np.ndim(t):
            return np.cos(t), -np.sin(t), -np.cos(t)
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

    def rhs(t, s, u_del, want_signals=False, t_d=None, u_branch=None):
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
            u = np.clip(v, umin, umax) if u_branch is None else _branch_np(v, u_branch, umin, umax)
            dlam = -beta * lam + Hh * (u - v)
        else:
            den = Hh * Hh + vt
            v = -Hh / den * M - tdu - beta * lam * np.sign(Hh)
            u = np.clip(v, umin, umax) if u_branch is None else _branch_np(v, u_branch, umin, umax)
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

    def rhs(t, s, u_del, want_signals=False, t_d=None, u_branch=None):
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
        u = np.clip(v, umin, umax) if u_branch is None else _branch_np(v, u_branch, umin, umax)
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
    history: str | None = None,
    events: bool | None = None,
    tableau: str | None = None,
    crossing: str | None = None,
    break_at_load_step: bool | None = None,
    sharp_crossings: bool | None = None,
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
        history, events, tableau, crossing, break_at_load_step, sharp_crossings: as in :func:`simulate_reference`
            (``history="cubic_v"``: the
            order-4 scheme of spec §7, vectorised over plants, events included).

    Returns:
        dict: ``t`` (n_rec,); signals ``y, y_ref, u, v, z1, z2, zeta, nussbaum`` (n_rec, B), plus
        ``lambda, hhat, I`` (observer designs) and ``zeta2, nussbaum2`` (``nussbaum_last_step``,
        ``multi_nussbaum``); ``x`` and ``xhat`` (n_rec, B, 2); ``diverged_at`` (B,) (NaN when bounded);
        ``metrics``: dict of (B,) arrays keyed as :data:`BATCH_METRIC_KEYS` (spec §9 on every grid point).
        A plant whose new state is non-finite or has max |entry| > 1e6 is frozen at its last finite
        state; its ``diverged_at`` is the time of the offending state, its recorded samples from that
        time on are NaN, and its metrics stop at its last finite state. With ``history="cubic_v"`` also
        ``n_events`` (B,) (event times at which each plant's steps were split), ``rhs_evals`` (batched
        right-hand-side evaluations, each over all B plants) and ``split_steps`` (steps run as sub-steps).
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
    history, events, tableau, crossing, brk, keep = _scheme_options(history, events, tableau, crossing,
                                                                    break_at_load_step, sharp_crossings)
    if history == "cubic_v":  # spec §7 "An order-4 scheme"
        return _simulate_batch_order4(example, variant, P, B, T, dt, T_tr, record_every, discontinuity, events,
                                      tableau, crossing, brk, keep)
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
# The order-4 scheme (spec §7 "An order-4 scheme", normative since 2026-12-18): history of v saturated
# after the read, events, metrics by quadrature states. ``history="linear_u"`` is the scheme above.
# ------------------------------------------------------------------------------------------------

HISTORY_SCHEMES = ("linear_u", "cubic_v")
DEFAULT_HISTORY = "linear_u"  # the library has only linear_u so far; flip to "cubic_v" together with it
DEFAULT_EVENTS = True  # cubic_v: split steps at saturation crossings (spec §7 item 2); linear_u has none
TABLEAUX = ("rk38", "rk4")  # spec §7: the 3/8 rule (torchdiffeq's rk4) or classical RK4
CROSSING_RULES = ("history", "stages")  # where t* of a crossing of v comes from (see the docstring)
DEFAULT_CROSSING = "stages"
DEFAULT_BREAK_AT_LOAD_STEP = False  # True: the load step is a known discontinuity of the v history too
DEFAULT_SHARP_CROSSINGS = True  # crossings of v: one branch of sat per sub-step, t* Newton-corrected
_EVENT_TOL = 1e-9  # relative to dt: events this close to a step end or to each other are merged
_C = {"rk38": (0.0, _ONE_THIRD, _TWO_THIRDS, 1.0), "rk4": (0.0, 0.5, 0.5, 1.0)}  # stage abscissae
_N_QUAD = 5  # quadrature states (spec §7 item 3): z1^2 on [T_tr, T], z1^2 on [0.75 T, T], u^2, |u|, obs^2


def _scheme_options(history, events, tableau, crossing, break_at_load_step, sharp_crossings=None):
    """Validate the scheme options; returns (history, events, tableau, crossing, break_at_load_step,
    sharp_crossings) with the defaults filled in."""
    history = DEFAULT_HISTORY if history is None else history
    if history not in HISTORY_SCHEMES:
        raise ValueError(f"history must be one of {HISTORY_SCHEMES}, got {history!r}")
    if history == "linear_u":
        if (events or (tableau not in (None, "rk38")) or crossing is not None or break_at_load_step
                or sharp_crossings is not None):
            raise ValueError("events, tableau, crossing, break_at_load_step and sharp_crossings belong to "
                             "history='cubic_v'; history='linear_u' is the earlier scheme (3/8 rule, no events) "
                             "kept bit for bit")
        return history, False, "rk38", None, False, False
    events = DEFAULT_EVENTS if events is None else bool(events)
    tableau = "rk38" if tableau is None else tableau
    crossing = DEFAULT_CROSSING if crossing is None else crossing
    if tableau not in TABLEAUX:
        raise ValueError(f"tableau must be one of {TABLEAUX}, got {tableau!r}")
    if crossing not in CROSSING_RULES:
        raise ValueError(f"crossing must be one of {CROSSING_RULES}, got {crossing!r}")
    brk = DEFAULT_BREAK_AT_LOAD_STEP if break_at_load_step is None else bool(break_at_load_step)
    keep = DEFAULT_SHARP_CROSSINGS if sharp_crossings is None else bool(sharp_crossings)
    return history, events, tableau, crossing, brk, keep


def _window_steps(T, dt, T_tr, n_steps):
    """Step indices at which the windowed quadrature states switch on (spec §7 item 3): T_tr/dt and
    0.75 T/dt must be whole (ValueError naming dt); a T_tr beyond T gives an empty window (NaN)."""

    def grid_index(x, what):
        n = round(x / dt)
        if abs(n * dt - x) > 1e-9 * max(1.0, abs(x)):
            raise ValueError(
                f"dt = {dt:g}: {what} = {x:g} is not a grid point ({what}/dt = {x / dt:g}); the quadrature-state "
                f"metrics of the order-4 scheme (spec §7 item 3) switch on by step index, so {what}/dt must be whole")
        return int(n)

    if T_tr < 0:
        raise ValueError(f"T_tr = {T_tr:g} must be >= 0")
    k_tr = grid_index(T_tr, "T_tr") if T_tr <= T * (1 + 1e-12) else n_steps + 1
    return k_tr, grid_index(0.75 * T, "0.75 T")


def _stage_input(tableau, s, h, ks):
    """State at which stage len(ks) + 1 is evaluated (spec §7: 3/8 rule or classical RK4)."""
    i = len(ks)
    if tableau == "rk38":  # the expressions of the linear_u loop
        if i == 1:
            return s + h * ks[0] * _ONE_THIRD
        if i == 2:
            return s + h * (ks[1] - ks[0] * _ONE_THIRD)
        return s + h * (ks[0] - ks[1] + ks[2])
    if i == 1:
        return s + (0.5 * h) * ks[0]
    if i == 2:
        return s + (0.5 * h) * ks[1]
    return s + h * ks[2]


def _combine(tableau, s, h, ks):
    """s + h sum_i b_i k_i (3/8 rule: b = (1, 3, 3, 1)/8; classical: (1, 2, 2, 1)/6)."""
    if tableau == "rk38":
        return s + (ks[0] + 3 * (ks[1] + ks[2]) + ks[3]) * h * 0.125
    return s + (ks[0] + 2 * (ks[1] + ks[2]) + ks[3]) * (h / 6.0)


def _lagrange_eq(f, w):
    """The interpolant through f[0..m-1] (m <= 4 values or arrays) at the unit-spaced positions 0..m-1,
    evaluated at w (spec §7 item 1: 4-point cubic Lagrange; degree m - 1 with m < 4 nodes)."""
    m = len(f)
    if m == 4:
        w1, w2, w3 = w - 1.0, w - 2.0, w - 3.0
        return (-(w1 * w2 * w3) * f[0] + 3.0 * (w * w2 * w3) * f[1] - 3.0 * (w * w1 * w3) * f[2]
                + (w * w1 * w2) * f[3]) / 6.0
    out = 0.0
    for i in range(m):
        wi = 1.0
        for j in range(m):
            if j != i:
                wi = wi * (w - j) / (i - j)
        out = out + wi * f[i]
    return out


def _newton_mono(f):
    """Monomial coefficients (c0, c1, c2, c3) in w (unit spacing from the first node) of the interpolant
    through the m <= 4 equispaced values f (arrays of one shape), from Newton's forward differences."""
    m = len(f)
    zero = f[0] * 0.0
    d1 = f[1] - f[0] if m > 1 else zero
    d2 = f[2] - 2.0 * f[1] + f[0] if m > 2 else zero
    d3 = f[3] - 3.0 * f[2] + 3.0 * f[1] - f[0] if m > 3 else zero
    return f[0], d1 - 0.5 * d2 + d3 / 3.0, 0.5 * (d2 - d3), d3 / 6.0


def _newton_mono_m(f, m):
    """:func:`_newton_mono` through the first m (per entry, 1..4) of the four values f: the degree m - 1
    interpolant (Newton's form truncated; the unused values must be finite)."""
    zero = f[0] * 0.0
    d1 = np.where(m > 1, f[1] - f[0], zero)
    d2 = np.where(m > 2, f[2] - 2.0 * f[1] + f[0], zero)
    d3 = np.where(m > 3, f[3] - 3.0 * f[2] + 3.0 * f[1] - f[0], zero)
    return f[0], d1 - 0.5 * d2 + d3 / 3.0, 0.5 * (d2 - d3), d3 / 6.0


def _poly(c, w):
    return ((c[3] * w + c[2]) * w + c[1]) * w + c[0]


def _segment(j, newest, k_break=None):
    """Stencil (first node st, node count m <= 4) for the interval [t_j, t_{j+1}] of a grid history whose
    newest node is ``newest`` (spec §7 item 1): the nodes t_{j-1}..t_{j+2}, shifted to the four newest where
    t_{j+2} is not stored, and never mixing nodes on both sides of a known discontinuity: s = 0 (nodes
    t >= 0 only) and, with ``k_break`` (the load step's grid index, see ``break_at_load_step``), t_s: nodes
    <= t_s for j < k_break, >= t_s for j >= k_break. Fewer than 4 nodes in a segment: all of them (degree
    m - 1). Works on ints and on (B,) integer arrays."""
    lo, hi = 0, newest
    if k_break is not None:
        right = j >= k_break
        lo = np.where(right, k_break, 0)
        hi = np.where(right, newest, np.minimum(newest, k_break))
    m = np.minimum(hi - lo + 1, 4)
    st = np.clip(j - 1, lo, np.maximum(hi - 3, lo))
    if np.ndim(st) == 0:
        return int(st), int(m)
    return st, m


def _critical_points(c, wa, wb):
    """The (up to two) stationary points of the cubic c inside (wa, wb), ascending, NaN where none."""
    a, b, cc = 3.0 * c[3], 2.0 * c[2], c[1]
    with np.errstate(all="ignore"):
        disc = b * b - 4.0 * a * cc
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        q = -0.5 * (b + np.copysign(sq, b))
        r1 = np.where(a != 0, q / a, np.where(b != 0, -cc / b, np.nan))
        r2 = np.where((a != 0) & (q != 0), cc / q, np.nan)
        r = np.stack([np.where((r1 > wa) & (r1 < wb), r1, np.nan), np.where((r2 > wa) & (r2 < wb), r2, np.nan)])
    return np.sort(r, axis=0)  # NaN last


def _cubic_extreme(c, wa, wb, d):
    """P(w*) where w* maximises d P over [wa, wb] (d = +-1 per entry): endpoints and stationary points."""
    r = _critical_points(c, wa, wb)
    cand = np.stack([_poly(c, wa + 0.0 * c[0]), _poly(c, wb + 0.0 * c[0]), _poly(c, r[0]), _poly(c, r[1])])
    return d * np.nanmax(d * cand, axis=0)


def _cubic_roots(c, wa, wb, level, iters=64):
    """Roots of P(w) = level inside (wa, wb): (3, N) array, NaN where none. Bracketed on the monotone
    pieces between stationary points, then bisection (vectorised; only sign changes count)."""
    wa = wa + 0.0 * c[0]
    wb = wb + 0.0 * c[0]
    out = np.full((3,) + np.shape(wa), np.nan)
    with np.errstate(all="ignore"):  # cheap exclusion: |P(w) - c0| <= |c1| W + |c2| W^2 + |c3| W^3
        W = np.maximum(np.abs(wa), np.abs(wb))
        reach = np.abs(c[0] - level) <= ((np.abs(c[3]) * W + np.abs(c[2])) * W + np.abs(c[1])) * W
    if not np.any(reach & (wb > wa)):
        return out
    r = _critical_points(c, wa, wb)
    pts = [wa, np.where(np.isnan(r[0]), wb, r[0]), np.where(np.isnan(r[1]), wb, r[1]), wb]
    with np.errstate(all="ignore"):
        for i in range(3):
            lo, hi = pts[i], pts[i + 1]
            glo, ghi = _poly(c, lo) - level, _poly(c, hi) - level
            sel = (glo * ghi < 0) & (hi > lo)
            if not sel.any():
                continue
            idx = np.nonzero(sel)
            cs = tuple(np.broadcast_to(ci, sel.shape)[idx] for ci in c)
            lv = np.broadcast_to(level, sel.shape)[idx]
            a, b, ga = lo[idx], hi[idx], glo[idx]
            for _ in range(iters):
                mid = 0.5 * (a + b)
                gm = _poly(cs, mid) - lv
                left = gm * ga > 0
                a = np.where(left, mid, a)
                ga = np.where(left, gm, ga)
                b = np.where(left, b, mid)
            out[i][idx] = 0.5 * (a + b)
    return out


def _np_roots(x, f, level, lo, hi):
    """Single-plant root finder (np.polyfit / np.roots, independent of :func:`_cubic_roots`): real roots in
    (lo, hi) of the interpolant through (x, f) minus level. Skipped when the level is out of reach: the
    interpolant deviates from the mid-range of f by at most 3x the range (Lebesgue constant, w <= x_max + 1)."""
    f = np.asarray(f, dtype=float)
    if not np.all(np.isfinite(f)):
        return []
    mid, rng = 0.5 * (f.max() + f.min()), f.max() - f.min()
    if abs(level - mid) > 4.0 * rng + 1e-300:
        return []
    p = np.polyfit(np.asarray(x, dtype=float), f, len(f) - 1)
    p[-1] -= level
    if not np.any(p[:-1]):
        return []
    out = []
    for r in np.roots(p):
        if abs(r.imag) <= 1e-9 * max(1.0, abs(r.real)) and lo < r.real < hi:
            out.append(float(r.real))
    return out


class _Order4Metrics:
    """Spec §9 metrics under the order-4 scheme (spec §7 item 3), (B,) arrays.

    * rms_z1, rms_z1_late, int_u2, int_abs_u, rms_obs_err_tr: quadrature states integrated through the RK
      stages (``add_quadrature`` gets each step's increment h sum_i b_i f_i of the stage integrands), the
      windows switched on by step index; divided by the length actually integrated ((last - k_0) dt).
    * tv_u: sum |u_k - u_{k-1}| with the extremum correction: at each strict discrete extremum k of u_k, u* =
      the extremum of sat(vtilde) on [t_{k-1}, t_{k+1}] replaces u_k in the two terms (plateaus are no extremum).
    * max_z1, peak_zeta, peak_zeta2, peak_v, peak_lam, peak_obs_err: grid maxima of |x|, refined at each
      strict discrete maximum of |x_k| by the extremum of the cubic through the neighbouring samples.
    The cubics are the history stencils of vtilde (:func:`_segment`, spec §7 item 1): on [t_{k-1}, t_k] the
    samples k-2..k+1, on [t_k, t_{k+1}] the samples k-1..k+2, shifted inwards at the first and last valid
    sample (and at the load step with ``k_break``; a piece whose segment has < 4 samples is not refined).
    Samples are kept in a 7-sample lag buffer; a centre k is refined when sample k + 2 arrives (or the plant
    stops).
    """

    _W = 7  # lag buffer width

    def __init__(self, B, dt, k_tr, k_late, observer, second_gain, has_lambda_signal, u_min, u_max,
                 k_break=None):
        self.dt, self.k_tr, self.k_late, self.k_break = dt, k_tr, k_late, k_break
        self.observer, self.second, self.lam = observer, second_gain, has_lambda_signal
        self.u_min, self.u_max = u_min, u_max
        self.q = np.zeros((B, _N_QUAD))
        self.n, self.n_sat, self.n_sign, self.n_sign2, self.tv = (np.zeros(B) for _ in range(5))
        self.last_sign, self.last_sign2 = np.zeros(B), np.zeros(B)
        self.z1_final = np.full(B, math.nan)
        self.peaks = ["z1", "zeta", "v"] + ["zeta2"] * second_gain + ["lam"] * has_lambda_signal + ["obs"] * observer
        self.buf = {name: np.full((B, self._W), math.nan) for name in (*self.peaks, "u")}
        self.peak = {name: np.full(B, -np.inf) for name in ("z1", "zeta", "zeta2", "v", "lam", "obs")}
        self.prev_valid = np.ones(B, dtype=bool)

    def add_quadrature(self, dq, ok):
        self.q += np.where(ok[:, None], dq, 0.0)

    def update(self, k, sig, obs_err, valid, final=False):
        values = {"z1": sig["z1"], "u": sig["u"], "v": sig["v"], "zeta": sig["zeta"]}
        if self.second:
            values["zeta2"] = sig["zeta2"]
        if self.lam:
            values["lam"] = sig["lambda"]
        if self.observer:
            values["obs"] = obs_err
        off = self.prev_valid & ~valid
        if off.any():  # stopped after sample k - 1 (diverged): its last centre, stencils shifted inwards
            self._refine(k - 2, k - 1, off)
        for name, b in self.buf.items():
            self.buf[name] = np.concatenate([b[:, 1:], np.asarray(values[name], dtype=float).reshape(-1, 1)], axis=1)
        zero = np.zeros_like(self.n)

        def add(acc, value):
            acc += np.where(valid, value, zero)

        z1, u, v = values["z1"], values["u"], values["v"]
        add(self.n, 1.0)
        add(self.n_sat, (u != v).astype(float))
        self.z1_final = np.where(valid, z1, self.z1_final)
        if k >= 1:
            add(self.tv, np.abs(u - self.buf["u"][:, -2]))
        sign = np.sign(sig["nussbaum"])
        add(self.n_sign, ((sign != 0) & (self.last_sign != 0) & (sign != self.last_sign)).astype(float))
        self.last_sign = np.where(valid & (sign != 0), sign, self.last_sign)
        if self.second:
            sign2 = np.sign(sig["nussbaum2"])
            add(self.n_sign2, ((sign2 != 0) & (self.last_sign2 != 0) & (sign2 != self.last_sign2)).astype(float))
            self.last_sign2 = np.where(valid & (sign2 != 0), sign2, self.last_sign2)
        for name in self.peaks:
            if name == "z1" and k < self.k_tr:
                continue
            self.peak[name] = np.where(valid, np.maximum(self.peak[name], np.abs(values[name])), self.peak[name])
        self._refine(k - 2, k, valid)
        if final:
            self._refine(k - 1, k, valid)
        self.prev_valid = valid.copy()

    def close(self, last):
        """A single run that stopped at sample ``last`` (diverged): refine its last centre."""
        self._refine(last - 1, last, self.prev_valid)

    def _refine(self, j, last, mask):
        """Extremum corrections at centre j, the buffer's newest sample being ``last`` (spec §7 item 3)."""
        if j < 1 or j > last - 1 or last < 3 or not mask.any():
            return
        W = self._W
        col = lambda i: W - 1 - (last - i)  # noqa: E731  buffer column of sample i
        B = mask.shape[0]
        pieces = []  # (stencil columns (B, 4), usable (B,), piece start relative to the stencil (B,), piece)

        def extreme(b, d, best, skip_before=None):
            if not pieces:  # built on first use (most centres are no extremum)
                for p0 in (j - 1, j):
                    st, m = _segment(p0, last, self.k_break)
                    st, m = np.broadcast_to(st, (B,)), np.broadcast_to(m, (B,))
                    pieces.append((col(st)[:, None] + np.arange(4), m == 4, (p0 - st).astype(float), p0))
            for cols, ok, w0, p0 in pieces:
                if skip_before is not None and p0 < skip_before:  # the window [T_tr, T] only
                    continue
                f = np.take_along_axis(b, np.clip(cols, 0, W - 1), axis=1)
                c = _newton_mono([f[:, i] for i in range(4)])
                best = np.where(ok, np.fmax(best, d * _cubic_extreme(c, w0, w0 + 1.0, d)), best)
            return best

        with np.errstate(all="ignore"):
            for name in self.peaks:
                b = self.buf[name]
                xm, x0, xp = b[:, col(j - 1)], b[:, col(j)], b[:, col(j + 1)]
                if name == "z1" and j < self.k_tr:
                    continue
                cond = mask & (np.abs(x0) > np.abs(xm)) & (np.abs(x0) > np.abs(xp))
                if not cond.any():
                    continue
                d = np.where(x0 < 0, -1.0, 1.0)
                best = extreme(b, d, np.abs(x0), self.k_tr if name == "z1" else None)
                self.peak[name] = np.where(cond, np.maximum(self.peak[name], best), self.peak[name])
            ub, vb = self.buf["u"], self.buf["v"]
            um, u0, up = ub[:, col(j - 1)], ub[:, col(j)], ub[:, col(j + 1)]
            d1, d2 = u0 - um, up - u0
            cond = mask & (d1 * d2 < 0)  # strict discrete extremum (a plateau at a limit is none)
            if cond.any():
                d = np.where(d1 > 0, 1.0, -1.0)
                best = extreme(vb, d, d * vb[:, col(j)])
                ustar = np.clip(d * best, self.u_min, self.u_max)  # sat of the extremum of vtilde
                corr = np.abs(ustar - um) + np.abs(up - ustar) - np.abs(d1) - np.abs(d2)
                self.tv += np.where(cond, corr, 0.0)

    def result(self, diverged_at):
        dt, q = self.dt, self.q
        nan = np.full_like(self.n, math.nan)
        last = self.n - 1

        def rms(col, k0):
            length = (last - k0) * dt
            with np.errstate(all="ignore"):
                return np.where(length > 0, np.sqrt(q[:, col] / np.where(length > 0, length, 1.0)), nan)

        def peak(key, present=True):
            return np.where(self.n > 0, self.peak[key], nan) if present else nan

        return {
            "bounded": np.isnan(diverged_at).astype(float),
            "t_div": np.array(diverged_at, dtype=float),
            "rms_z1": rms(0, self.k_tr),
            "max_z1": np.where(last >= self.k_tr, self.peak["z1"], nan),
            "rms_z1_late": rms(1, self.k_late),
            "z1_final": self.z1_final.copy(),
            "int_abs_u": q[:, 3].copy(),
            "int_u2": q[:, 2].copy(),
            "tv_u": self.tv.copy(),
            "n_sign_N": self.n_sign.copy(),
            "peak_zeta": peak("zeta"),
            "n_sign_N2": self.n_sign2.copy() if self.second else nan,
            "peak_zeta2": peak("zeta2", self.second),
            "frac_sat": np.where(self.n > 0, self.n_sat / np.maximum(self.n, 1.0), nan),
            "peak_obs_err": peak("obs", self.observer),
            "rms_obs_err_tr": rms(4, self.k_tr) if self.observer else nan,
            "peak_v": peak("v"),
            "peak_lam": peak("lam", self.lam),
        }


def _simulate_single_order4(example, variant, P, T, dt, T_tr, record_every, discontinuity, events, tableau,
                            crossing, break_at_load_step, sharp_crossings):
    """:func:`simulate_reference` under ``history="cubic_v"`` (spec §7 "An order-4 scheme"), one plant,
    plain Python floats; events found with np.polyfit / np.roots (the batch has its own vectorised finder)."""
    n_steps = int(round(T / dt))
    tau, u_pre = float(P["tau"]), float(P["u_pre"])
    umin, umax = float(P["u_min"]), float(P["u_max"])
    k_tr, k_late = _window_steps(T, dt, T_tr, n_steps)
    at_start = discontinuity == "step_start"
    k_break = None
    if example == "example2":
        t_s = _load_step_time(example, P["t_step"], dt, T, discontinuity)
        plant_rhs, ref, sign_g2 = _plant_example2(P, t_s)
        if break_at_load_step and at_start and 0.0 < t_s < T:  # t_s a grid point (step_start rule)
            k_break = int(round(t_s / dt))
    else:
        _load_step_time(example, None, dt, T, discontinuity)
        plant_rhs, ref, sign_g2 = _plant_example1(P)
    grid = _Grid(P["lo"], P["hi"], P["width"])
    multi = variant == "multi_nussbaum"
    if multi:
        rhs, alpha1_at = _make_multi_rhs(P, plant_rhs, ref, grid, sign_g2)
    else:
        rhs, alpha1_at = _make_observer_rhs(P, variant, plant_rhs, ref, grid)
    s = _initial_state(P, variant, alpha1_at)
    C = _C[tableau]
    tol = _EVENT_TOL * dt
    v_hist = np.zeros(n_steps + 1)  # v at the grid points (stage-1 value of each step), spec §7 item 1
    n_rhs = 0

    def vtilde(sp, newest):
        """Cubic Lagrange interpolant of the stored v at sp >= 0 through t_{j-1}..t_{j+2} (t_j <= sp <
        t_{j+1}), the four newest nodes where t_{j+2} is not stored, nodes t >= 0 only (spec §7 item 1)."""
        p = sp / dt
        st, m = _segment(math.floor(p), newest, k_break)  # m < 4 nodes: degree m - 1
        return _lagrange_eq(v_hist[st:st + m], p - st)

    def u_delayed(t, side, newest):
        # spec §7 item 1: u(t - tau) = sat(vtilde(t - tau)); s < 0 reads u_pre; the jump at s = 0 is known:
        # a (sub-)step lies on one side of t - tau = 0 (side), and that side's rule holds on all its stages
        if side < 0:
            return u_pre
        return _sat(vtilde(max(t - tau, 0.0), newest), umin, umax)

    def side_of(a):
        return 1 if a >= tau - tol else -1

    def obs_err_of(st):
        return max(abs(st[0] - st[2]), abs(st[1] / sign_g2 - st[3]))

    def integrand(t, st, u, on_tr, on_late):  # spec §7 item 3: the quadrature states' integrands at a stage
        z1 = st[0] - ref(t)[0]
        oe = obs_err_of(st) if not multi else 0.0
        return np.array([z1 * z1 if on_tr else 0.0, z1 * z1 if on_late else 0.0, u * u, abs(u),
                         oe * oe if on_tr else 0.0])

    def substep(a, h, b, s0, k1, u1, v1, side, t0, on, branch=None):
        """One RK step of length h from (a, s0) whose first stage (k1, u1, v1) is given; stages at a + c_i h,
        the last one at b; every delayed read on ``side``, the current u on ``branch`` of sat (None: sat);
        returns the new state, the quadrature increment and the stage values of v."""
        nonlocal n_rhs
        ks, us, vs, sts, ts = [k1], [u1], [v1], [s0], [a]
        for i in (1, 2, 3):
            ti = b if i == 3 else a + C[i] * h
            si = _stage_input(tableau, s0, h, ks)
            ki, ui, sg = rhs(ti, si, u_delayed(ti, side, k), True, t0 if at_start else ti, branch)
            n_rhs += 1
            ks.append(ki)
            us.append(ui)
            vs.append(sg["v"])
            sts.append(si)
            ts.append(ti)
        fs = [integrand(ts[i], sts[i], us[i], *on) for i in range(4)]
        return _combine(tableau, s0, h, ks), _combine(tableau, 0.0, h, fs), vs

    def delayed_crossings(t0, t1):
        """Roots of vtilde(t - tau) = u_min, u_max for t in (t0, t1), v_k stored (spec §7 item 2)."""
        lo, hi = max(t0 - tau, 0.0), t1 - tau
        out = []
        if hi <= lo + tol:
            return out
        for j in range(math.floor(lo / dt), math.floor(hi / dt) + 1):
            wa, wb = max(lo / dt - j, 0.0), min(hi / dt - j, 1.0)
            if wb - wa <= _EVENT_TOL:
                continue
            st, m = _segment(j, k, k_break)
            f = v_hist[st:st + m]
            x = np.arange(m) + (st - j)  # node positions relative to t_j, in dt
            for level in (umin, umax):
                out += [(j + r) * dt + tau for r in _np_roots(x, f, level, wa, wb)]
        return out

    def stage_cubic(vs):
        """The interpolant through the step's stage values of v, in w = theta * scale."""
        if tableau == "rk38":
            return np.arange(4.0), list(vs), 3.0  # stages at theta = 0, 1/3, 2/3, 1
        return np.arange(3.0), [vs[0], vs[2], vs[3]], 2.0  # theta = 0, 1/2 (stage 3), 1

    def current_crossings(t0, vs):
        """Roots of v(t) = u_min, u_max in (t0, t1) (spec §7 item 2) and the branch classifier of the step's
        sub-steps, both from one cubic: the one through the step's stage values (crossing="stages"), or with
        crossing="history" the one through the newest history nodes (v_{k-3}..v_k, extended over the step)
        where that has a root. Returns (roots, branch_at(t))."""
        cubics = []
        m = min(k + 1, 4) if k_break is None or k < k_break else min(k - k_break + 1, 4)
        if crossing == "history" and m >= 2:
            cubics.append((np.arange(float(m)), v_hist[k - m + 1:k + 1], m - 1.0, 1.0))  # w = (t - t0)/dt + m - 1
        xs, fs, scale = stage_cubic(vs)
        cubics.append((xs, fs, 0.0, scale))  # w = (t - t0)/dt * scale
        for xs, fs, w0, scale in cubics:
            span = (w0, w0 + scale)
            roots = [(t0 + (r - w0) / scale * dt, level) for level in (umin, umax)
                     for r in _np_roots(xs, fs, level, *span)]
            if roots or scale != 1.0 or w0 == 0.0:
                break
        poly = np.polyfit(xs, fs, len(fs) - 1)
        dpoly = np.polyder(poly)

        def branch_at(tm):  # branch of sat at time tm inside the step, by the same cubic
            vm = np.polyval(poly, w0 + (tm - t0) / dt * scale)
            return -1 if vm < umin else (1 if vm > umax else 0)

        def slope_at(tm):  # dv/dt of the same cubic
            return float(np.polyval(dpoly, w0 + (tm - t0) / dt * scale)) * scale / dt

        return roots, branch_at, slope_at

    def merge(times):
        out = []
        for e in sorted(e for e in times if t0_ + tol < e < t0_ + dt - tol):
            if not out or e - out[-1] > tol:
                out.append(e)
        return out

    def run_substeps(merged, t0, s, k1, u1, v1, on, branch_at):
        """The step [t0, t0 + dt] as sub-steps at the sorted event times ``merged`` (spec §7 item 2); returns
        the new state, the quadrature increment and v at the start of each sub-step after the first."""
        nonlocal n_rhs
        bounds = [t0, *merged, (k + 1) * dt]
        s_new, dq, v_at = s, np.zeros(_N_QUAD), {}
        ka, ua, va = k1, u1, v1
        astray = False
        for a, b in zip(bounds[:-1], bounds[1:]):
            side = side_of(a)  # no sub-step straddles t - tau = 0
            # a sub-step between crossings of v keeps its branch of sat on every stage: a stage value at the
            # crossing (v = bound + O(h^2)) must not be clipped on one side only (sharp_crossings)
            branch = branch_at(0.5 * (a + b)) if branch_at is not None else None
            if a != t0:
                ka, ua, sga = rhs(a, s_new, u_delayed(a, side, k), True, t0 if at_start else a, branch)
                n_rhs += 1
                va = v_at[a] = sga["v"]
            s_new, dqi, vs = substep(a, b - a, b, s_new, ka, ua, va, side, t0, on, branch)
            dq = dq + dqi
            if branch is not None:  # the guard: does the kept branch agree with sat(v) at the stages?
                astray = astray or bool(_branch_astray(branch, np.reshape(vs, (-1, 1)), umin, umax)[0])
        return s_new, dq, v_at, astray

    n_rec = n_steps // record_every + 1
    rec = {key: np.zeros(n_rec) for key in _SIGNAL_KEYS}
    rec["t"] = np.zeros(n_rec)
    rec["y"] = np.zeros(n_rec)
    rec["y_ref"] = np.zeros(n_rec)
    rec["x"] = np.zeros((n_rec, 2))
    rec["xhat"] = np.zeros((n_rec, 2))
    n_done = 0
    diverged_at = math.nan
    metrics = _Order4Metrics(1, dt, k_tr, k_late, observer=not multi,
                             second_gain=multi or variant == "nussbaum_last_step", has_lambda_signal=not multi,
                             u_min=umin, u_max=umax, k_break=k_break)
    one = np.ones(1, dtype=bool)
    event_times = []

    with np.errstate(all="ignore"):
        for k in range(n_steps + 1):
            t0 = k * dt
            side0 = side_of(t0)
            k1, u1, sig = rhs(t0, s, u_delayed(t0, side0, k - 1), True)  # v_k is no node for its own stage 1
            n_rhs += 1
            metrics.update(k, {key: np.array([sig[key]]) for key in ("z1", "u", "v", "zeta", "zeta2", "lambda",
                                                                   "nussbaum", "nussbaum2")},
                           None if multi else np.array([obs_err_of(s)]), one, final=k == n_steps)
            if k % record_every == 0:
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
            v_hist[k] = sig["v"]  # node for stages 2-4 of step k and later (spec §7 item 1)
            t1 = (k + 1) * dt
            on = (k >= k_tr, k >= k_late)  # quadrature windows switched on by step index (spec §7 item 3)
            ev = [tau] if t0 + tol < tau < t1 - tol else []  # split at t - tau = 0 (spec §7 item 1)
            if k_break is not None:  # the delayed read changes segment at t - tau = t_s: a kink of u(t - tau)
                ev.append(k_break * dt + tau)
            trial = None
            cur = []
            if events:  # spec §7 item 2
                ev += delayed_crossings(t0, t1)
                trial = substep(t0, dt, t1, s, k1, u1, sig["v"], side0, t0, on)
                cur, branch_at, slope_at = current_crossings(t0, trial[2])
                cur = [(e, lv) for e, lv in cur if t0 + tol < e < t1 - tol]
                ev += [e for e, _ in cur]
            t0_ = t0
            merged = merge(ev)
            if not merged:
                s_new, dq, _ = trial if trial is not None else substep(t0, dt, t1, s, k1, u1, sig["v"], side0, t0, on)
            else:  # sub-steps at the plant's own event times (spec §7 item 2)
                sharp = branch_at if cur and sharp_crossings else None
                s_new, dq, v_at, astray = run_substeps(merged, t0, s, k1, u1, sig["v"], on, sharp)
                if sharp is not None and astray:  # the guard (_branch_astray): plain sat, no Newton step
                    sharp = None
                    s_new, dq, v_at, _ = run_substeps(merged, t0, s, k1, u1, sig["v"], on, None)
                if sharp is not None:  # one Newton step on each crossing of v: t* -= (v(t*) - bound) / v'
                    moved = []
                    for e in merged:
                        lv = next((lv for c, lv in cur if abs(c - e) <= tol), None)
                        d = slope_at(e) if lv is not None and e in v_at else 0.0
                        e2 = e - (v_at[e] - lv) / d if d != 0.0 else e
                        moved.append(e2 if math.isfinite(e2) and t0 + tol < e2 < t1 - tol else e)
                    moved = merge(moved)
                    if moved != merged:
                        merged = moved
                        s_new, dq, _, _ = run_substeps(merged, t0, s, k1, u1, sig["v"], on, sharp)
                event_times += merged
            if not np.all(np.isfinite(s_new)) or np.max(np.abs(s_new)) > _DIVERGENCE_BOUND:
                diverged_at = t1
                metrics.close(k)
                break
            metrics.add_quadrature(dq.reshape(1, -1), one)
            s = s_new

    out = {key: val[:n_done] for key, val in rec.items()}
    out["diverged_at"] = np.array(diverged_at)
    out["metrics"] = {key: float(val[0]) for key, val in metrics.result(np.array([diverged_at])).items()}
    out["events"] = np.array(event_times)
    out["rhs_evals"] = n_rhs
    return out


def _simulate_batch_order4(example, variant, P, B, T, dt, T_tr, record_every, discontinuity, events, tableau,
                           crossing, break_at_load_step, sharp_crossings):
    """:func:`simulate_reference_batch` under ``history="cubic_v"`` (spec §7 "An order-4 scheme"): every
    per-plant quantity a (B,) array; a step with events anywhere runs max_b m_b + 1 sub-steps for all plants
    (per-plant times, zero-length padding), then keeps the sub-stepped result only for plants with events."""
    n_steps = int(round(T / dt))
    tau, u_pre, umin, umax = P["tau"], P["u_pre"], P["u_min"], P["u_max"]
    k_tr, k_late = _window_steps(T, dt, T_tr, n_steps)
    at_start = discontinuity == "step_start"
    k_break = None
    if example == "example2":
        t_s = _load_step_time(example, P["t_step"], dt, T, discontinuity)
        plant_rhs, ref, sign_g2 = _batch_plant_example2(P, t_s)
        if break_at_load_step and at_start:  # per plant; no break where t_s is outside (0, T)
            t_s = np.broadcast_to(t_s, (B,))
            k_break = np.where((t_s > 0) & (t_s < T), np.round(t_s / dt), 2 * n_steps + 8).astype(np.int64)
    else:
        _load_step_time(example, None, dt, T, discontinuity)
        plant_rhs, ref, sign_g2 = _batch_plant_example1(P)
    grid = _BatchGrid(P["lo"], P["hi"], P["width"])
    multi = variant == "multi_nussbaum"
    if multi:
        rhs, alpha1_at = _make_multi_rhs_batch(P, plant_rhs, ref, grid, sign_g2, B)
    else:
        rhs, alpha1_at = _make_observer_rhs_batch(P, variant, plant_rhs, ref, grid, B)
    s = _initial_state_batch(P, variant, alpha1_at, B)
    C = _C[tableau]
    tol = _EVENT_TOL * dt
    L = int(math.ceil(float(tau.max()) / dt)) + 8  # ring of v samples: a read needs nodes back to j - 1
    ring = np.zeros((L, B))
    cols = np.arange(B)
    n_rhs = 0

    def nodes(st, m):  # the stencil's values (4 rows; those past m are finite and unused)
        return _newton_mono_m([ring[(st + i) % L, cols] for i in range(4)], m)

    def vtilde(sp, newest):  # spec §7 item 1, as in the single path; sp (B,) >= 0
        p = sp / dt
        st, m = _segment(np.floor(p).astype(np.int64), newest, k_break)
        st, m = np.broadcast_to(st, (B,)), np.broadcast_to(m, (B,))
        return _poly(nodes(st, m), p - st)

    def u_delayed(t, side, newest):  # s < 0: u_pre; a (sub-)step's reads keep its side of s = 0
        if newest < 0:
            return u_pre + 0.0 * tau
        val = np.clip(vtilde(np.maximum(t - tau, 0.0), newest), umin, umax)
        return np.where(side > 0, val, u_pre)

    def side_of(a):
        return np.where(a >= tau - tol, 1.0, -1.0)

    def obs_err_of(st):
        return np.maximum(np.abs(st[:, 0] - st[:, 2]), np.abs(st[:, 1] / sign_g2 - st[:, 3]))

    def integrand(t, st, u, on_tr, on_late):  # spec §7 item 3
        z1 = st[:, 0] - ref(t)[0]
        f = np.zeros((B, _N_QUAD))
        if on_tr:
            f[:, 0] = z1 * z1
        if on_late:
            f[:, 1] = z1 * z1
        f[:, 2] = u * u
        f[:, 3] = np.abs(u)
        if on_tr and not multi:
            f[:, 4] = obs_err_of(st) ** 2
        return f

    def substep(a, h, b, s0, k1, u1, v1, side, t0, on, branch=None):
        """One RK step from (a, s0), length h (scalar or (B,)), last stage at b; see the single path."""
        nonlocal n_rhs
        hs = h[:, None] if np.ndim(h) else h
        ks, us, vs, sts, ts = [k1], [u1], [v1], [s0], [a]
        for i in (1, 2, 3):
            ti = b if i == 3 else a + C[i] * h
            si = _stage_input(tableau, s0, hs, ks)
            ki, ui, sg = rhs(ti, si, u_delayed(ti, side, k), True, t0 if at_start else ti, branch)
            n_rhs += 1
            ks.append(ki)
            us.append(ui)
            vs.append(sg["v"])
            sts.append(si)
            ts.append(ti)
        fs = [integrand(ts[i], sts[i], us[i], *on) for i in range(4)]
        return _combine(tableau, s0, hs, ks), _combine(tableau, 0.0, hs, fs), vs

    levels = (umin + 0.0 * tau, umax + 0.0 * tau)

    def delayed_crossings(t0, t1):  # spec §7 item 2: vtilde(t - tau) = bound, v_k stored; (B,) arrays
        lo, hi = np.maximum(t0 - tau, 0.0), t1 - tau
        ok = hi > lo + tol
        pl, ph = lo / dt, hi / dt
        j1 = np.floor(pl).astype(np.int64)
        out = []
        for off in (0, 1):  # tau >= dt: the delayed interval meets at most two history intervals
            j = j1 + off
            wa, wb = np.maximum(pl - j, 0.0), np.minimum(ph - j, 1.0)
            okj = ok & (wb - wa > _EVENT_TOL)
            if not okj.any():
                continue
            st, m = _segment(j, k, k_break)
            st, m = np.broadcast_to(st, (B,)), np.broadcast_to(m, (B,))
            c = nodes(st, m)
            x0 = st - j  # first node's position relative to t_j
            wa, wb = np.where(okj, wa - x0, 0.0), np.where(okj, wb - x0, 0.0)
            for level in levels:
                r = _cubic_roots(c, wa, wb, level)
                out.append((j + r + x0) * dt + tau)
        return out

    def stage_cubic(vs):
        if tableau == "rk38":
            return _newton_mono(vs), 3.0
        return _newton_mono([vs[0], vs[2], vs[3]]), 2.0

    def current_crossings(t0, vs):
        """As in the single path: roots (a list of (3, B) arrays) and the classifier's cubic per plant
        (coefficients, w = w0 + (t - t0)/dt * scale)."""
        c_st, wmax = stage_cubic(vs)
        roots = [t0 + _cubic_roots(c_st, 0.0, wmax, level) / wmax * dt for level in levels]
        w0, scale = np.zeros(B), np.full(B, wmax)
        if crossing == "history":
            m = np.full(B, min(k + 1, 4))
            if k_break is not None:  # the history cubic does not reach back across t_s
                m = np.where(k >= k_break, np.minimum(k - k_break + 1, 4), m)
            c_hist = nodes(k - m + 1, m)
            rh = [t0 + (_cubic_roots(c_hist, m - 1.0, m.astype(float), level) - (m - 1)) * dt for level in levels]
            use = (m >= 2) & np.any([np.any((r > t0 + tol) & (r < t0 + dt - tol), axis=0) for r in rh], axis=0)
            roots = [np.where(use, a, b) for a, b in zip(rh, roots)]
            c_st = tuple(np.where(use, a, b) for a, b in zip(c_hist, c_st))
            w0, scale = np.where(use, m - 1.0, w0), np.where(use, 1.0, scale)
        return roots, (c_st, w0, scale)

    def merge_events(ev, tag):
        """Sort each plant's event times (NaN last) and merge those within tol (a merged crossing keeps its
        tag), as the single path does."""
        order = np.argsort(ev, axis=1)
        ev, tag = np.take_along_axis(ev, order, axis=1), np.take_along_axis(tag, order, axis=1)
        dup = np.diff(ev, axis=1) <= tol
        if dup.any():
            prev = tag[:, :-1]
            tag[:, :-1] = np.where(dup & (prev == 0), tag[:, 1:], prev)
            ev[:, 1:][dup] = np.nan
            tag[:, 1:][dup] = 0.0
            order = np.argsort(ev, axis=1)
            ev, tag = np.take_along_axis(ev, order, axis=1), np.take_along_axis(tag, order, axis=1)
        return ev, tag

    def run_substeps(ev, M, t0, s, k1, u1, v1, on, has_cur, sharp):
        """The step as M + 1 sub-steps per plant at its event times ev (B, M), NaN padding -> zero-length
        sub-steps at t1 (spec §7 item 2); returns the state, the quadrature increment and v at each event."""
        nonlocal n_rhs
        t1 = (k + 1) * dt
        bounds = np.concatenate([np.full((B, 1), t0), np.where(np.isnan(ev), t1, ev), np.full((B, 1), t1)], axis=1)
        s_sub, dq_sub = s, np.zeros((B, _N_QUAD))
        v_at = np.full((B, M), np.nan)
        ka, ua, va = k1, u1, v1
        astray = np.zeros(B, dtype=bool)
        for i in range(M + 1):
            a, b = bounds[:, i], bounds[:, i + 1]
            h = b - a
            side = side_of(a)  # no sub-step straddles t - tau = 0
            branch = None  # between crossings of v: the sub-step's branch of sat on every stage (sharp_crossings)
            if sharp is not None:
                c, w0, sc = sharp
                vm = _poly(c, w0 + (0.5 * (a + b) - t0) / dt * sc)
                branch = np.where(has_cur, np.where(vm < umin, -1, np.where(vm > umax, 1, 0)), 2)
            if i > 0:
                ka, ua, sga = rhs(a, s_sub, u_delayed(a, side, k), True, t0 if at_start else a, branch)
                n_rhs += 1
                va = v_at[:, i - 1] = sga["v"]
            s_i, dq_i, vs = substep(a, h, b, s_sub, ka, ua, va, side, t0, on, branch)
            live = h > 0
            s_sub = np.where(live[:, None], s_i, s_sub)
            dq_sub = dq_sub + np.where(live[:, None], dq_i, 0.0)
            if branch is not None:  # the guard: does the kept branch agree with sat(v) at the stages?
                astray |= _branch_astray(branch, np.stack(vs), umin, umax) & live
        return s_sub, dq_sub, v_at, astray

    ks_rec = np.arange(0, n_steps + 1, record_every)
    n_rec = ks_rec.size
    keys = ["y", "y_ref", "u", "v", "z1", "z2", "zeta", "nussbaum"]
    if not multi:
        keys += ["lambda", "hhat", "I"]
    second = variant in ("multi_nussbaum", "nussbaum_last_step")
    if second:
        keys += ["zeta2", "nussbaum2"]
    rec = {key: np.full((n_rec, B), math.nan) for key in keys}
    rec["x"] = np.full((n_rec, B, 2), math.nan)
    rec["xhat"] = np.full((n_rec, B, 2), math.nan)
    metrics = _Order4Metrics(B, dt, k_tr, k_late, observer=not multi, second_gain=second,
                             has_lambda_signal=not multi, u_min=umin, u_max=umax, k_break=k_break)
    active = np.ones(B, dtype=bool)
    diverged_at = np.full(B, math.nan)
    n_events = np.zeros(B)
    n_split_steps = 0
    i_rec = 0

    with np.errstate(all="ignore"):
        for k in range(n_steps + 1):
            t0 = k * dt
            side0 = side_of(t0)
            k1, u1, sig = rhs(t0, s, u_delayed(t0, side0, k - 1), True)  # v_k no node for its own stage 1
            n_rhs += 1
            xh1, xh2 = sig["xhat"]
            obs_err = None if multi else obs_err_of(s)
            metrics.update(k, sig, obs_err, active, final=k == n_steps)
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
            ring[k % L] = sig["v"]  # v_k: node for stages 2-4 of step k and later (spec §7 item 1)
            t1 = (k + 1) * dt
            on = (k >= k_tr, k >= k_late)  # spec §7 item 3: windows by step index
            cands = [np.where((tau > t0 + tol) & (tau < t1 - tol), tau, np.nan)[None]]  # t - tau = 0 (item 1)
            if k_break is not None:  # the delayed read changes segment at t - tau = t_s: a kink of u(t - tau)
                cands.append((k_break * dt + tau)[None])
            tags = [np.zeros_like(c) for c in cands]  # 1 / 2: a crossing of v at u_min / u_max
            trial = None
            has_cur = np.zeros(B, dtype=bool)
            if events:  # spec §7 item 2
                dl = delayed_crossings(t0, t1)
                cands += dl
                tags += [np.zeros_like(c) for c in dl]
                trial = substep(t0, dt, t1, s, k1, u1, sig["v"], side0, t0, on)
                cur, (c_branch, w0_branch, sc_branch) = current_crossings(t0, trial[2])
                cands += cur
                tags += [np.full_like(c, i + 1.0) for i, c in enumerate(cur)]
                for r in cur:
                    has_cur |= np.any((r > t0 + tol) & (r < t1 - tol), axis=0)
            ev = np.concatenate([np.atleast_2d(c).reshape(-1, B) for c in cands], axis=0).T  # (B, n_cand)
            tag = np.concatenate([np.atleast_2d(c).reshape(-1, B) for c in tags], axis=0).T
            ev = np.where((ev > t0 + tol) & (ev < t1 - tol) & active[:, None], ev, np.nan)
            ev, tag = merge_events(ev, tag)
            count = np.sum(~np.isnan(ev), axis=1)
            M = int(count.max())
            if M == 0:
                s_new, dq, _ = trial if trial is not None else substep(t0, dt, t1, s, k1, u1, sig["v"], side0, t0, on)
            else:  # max_b m_b + 1 sub-steps, zero-length padding (spec §7 item 2)
                n_split_steps += 1
                n_events += count
                sharp = (c_branch, w0_branch, sc_branch) if sharp_crossings and has_cur.any() else None
                s_sub, dq_sub, v_at, astray = run_substeps(ev[:, :M], M, t0, s, k1, u1, sig["v"], on, has_cur,
                                                           sharp)
                if sharp is not None:  # one Newton step on each crossing of v: t* -= (v(t*) - bound) / v'
                    keep = has_cur & ~astray  # the guard (_branch_astray): a branch astray -> plain sat, no Newton
                    e = ev[:, :M]
                    lev = np.where(tag[:, :M] == 1, umin[:, None], umax[:, None])
                    c = sharp[0]
                    w = w0_branch[:, None] + (e - t0) / dt * sc_branch[:, None]
                    dP = c[1][:, None] + (2.0 * c[2][:, None] + 3.0 * c[3][:, None] * w) * w  # dP/dw
                    slope = dP * sc_branch[:, None] / dt
                    e2 = e - (v_at - lev) / slope
                    ok2 = ((tag[:, :M] > 0) & (slope != 0) & np.isfinite(e2) & (e2 > t0 + tol) & (e2 < t1 - tol)
                           & keep[:, None])
                    e2 = np.where(ok2, e2, e)
                    if np.any(ok2 & (e2 != e)) or astray.any():
                        ev, tag = merge_events(np.where(np.isnan(e), np.nan, e2), tag[:, :M])
                        count = np.sum(~np.isnan(ev), axis=1)
                        M = int(count.max())
                        s_sub, dq_sub, _, _ = run_substeps(ev[:, :M], M, t0, s, k1, u1, sig["v"], on, keep, sharp)
                if trial is not None:
                    split = (count > 0)[:, None]
                    s_new, dq = np.where(split, s_sub, trial[0]), np.where(split, dq_sub, trial[1])
                else:
                    s_new, dq = s_sub, dq_sub
            bad = ~(np.max(np.abs(s_new), axis=1) <= _DIVERGENCE_BOUND)
            ok = active & ~bad
            metrics.add_quadrature(dq, ok)
            if not bad.any() and active.all():
                s = s_new
                continue
            diverged_at = np.where(active & bad, t1, diverged_at)
            active = ok
            s = np.where(active[:, None], s_new, s)
            if not active.any():
                metrics.close(k)  # no later sample will report them: refine their last centre now
                break

    out = {"t": ks_rec * dt}
    out.update(rec)
    out["diverged_at"] = diverged_at
    out["metrics"] = metrics.result(diverged_at)
    out["n_events"] = n_events
    out["rhs_evals"] = n_rhs
    out["split_steps"] = n_split_steps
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

    # the order-4 scheme (history="cubic_v", events): the batch against single runs, plant by plant
    kw = dict(T=1.2, history="cubic_v", transient=0.6, break_at_load_step=True)
    rb = simulate_reference_batch("example2", "proposed", params=per_plant, dt=0.02, **kw)
    worst = 0.0
    for b in range(3):
        r = simulate_reference("example2", "proposed", dt=0.02, overrides={k: v[b] for k, v in per_plant.items()}, **kw)
        assert len(r["events"]) == rb["n_events"][b]
        for key in ("y", "u", "v", "lambda", "I"):
            worst = max(worst, float(np.abs(rb[key][:, b] - r[key]).max() / max(np.abs(r[key]).max(), 1e-3)))
    print(f"cubic_v batch of 3 (T = 1.2 min, dt = 0.02) against 3 single runs: max relative difference {worst:.1e}; "
          f"events per plant {rb['n_events']}, rms_z1 {np.round(rb['metrics']['rms_z1'], 6)}")
    assert worst < 1e-12
    print("ok")
