"""The careful hand-written baseline: one plant at a time with scipy's adaptive Runge-Kutta solvers.

Both examples of spec §11 under the ``proposed`` design (spec §4-§6, n = 2, written out in §6), in plain
numpy for a single plant, integrated by ``scipy.integrate.RK45`` or ``DOP853`` step objects driven by a
loop of our own (what ``solve_ivp(dense_output=True)`` does inside, plus restarts at breakpoints). Used
by the work-precision benchmark and by ``torch-adaptive bench`` (needs scipy, a ``dev`` dependency).

What is solved is the continuous delay problem (spec §1): u(s) = u_pre for s < 0, u(s) = sat(v(s))
for s >= 0, and the plant and observer receive u(t - tau). Not the library's fixed-step scheme of §7
(which ramps the history from u_pre to u(0) on (-dt, 0) and evaluates the load step at the step start).

Delay history. u is an algebraic function of the state: u(s) = sat(v(s, state(s))) (v needs no u(t - tau)
since taudot = 0). So u(t - tau) is computed by evaluating the solver's dense output of the *state* at
s = t - tau and pushing it through the control law (the same vectorised law, one extra column). This
is exact up to the dense output's own error (4th order for RK45, 7th for DOP853, same as the state),
and it places the kinks of sat(.) where the interpolated state puts them. A cubic Hermite interpolant
of u (with du/dt from the chain rule) was not used: its error is O(h^4), below DOP853's 7th-order dense
output; it smooths every kink of sat inside a step (error O(h^2) there); and du/dt = dv/dstate . f needs
the derivative of v along the whole 316-state field. Cost: about one
extra law evaluation per right-hand side call, vectorised together with the current one (m = 2 columns).

max_step = tau. Every stage reads s = t_n + c h - tau; with h <= tau, s <= t_n, i.e. inside the
completed history, so no stage needs the unknown current step (a step longer than the delay would need
an implicit, iterated history as in dde23). This is a requirement of the explicit history, not an
accuracy cap; ``capped_steps`` in the result counts the steps it limited. Measured on Example 2 with
RK45 and an (inexact) extrapolated history instead: without the cap the error control would take 140 /
195 / 374 steps at rtol 1e-4 / 1e-6 / 1e-8 instead of 236 / 265 / 404, so the cap costs at most 1.7x at
loose and ~8 % at tight tolerances, less than the extra pass an iterated history needs. The only reads
past t_n are the trial evaluation of scipy's initial-step heuristic (``select_initial_step``, evaluated
at t_0 + h_0 before max_step is applied); they read the newest history value and only influence the
first step size (``future_reads`` counts them).
Old dense outputs (ending before t - tau) are dropped, so memory is O(tau / h) steps.

Breakpoints (restart the integrator there, with t_bound at the next one). The solution is not smooth at
* t_s = 20 min (Example 2's load step): the right-hand side jumps (d_1: 0 -> 5). The segment before ends
  at t_s with d_1 = 0 and the integrator restarts at t_s with d_1 = d1_step; no stage sees the other side.
* k tau, k = 1.. ``delay_breaks``: u jumps at s = 0 from u_pre to u(0) (Example 1: u(0) = -10 != 0), so
  the delayed input jumps at tau (state derivative discontinuous), the state has a jump in its k-th
  derivative at k tau. On [0, tau] the delayed input is u_pre; later segments read the right limit u(0).
* t_s + k tau, k = 1.. ``delay_breaks`` - 1: the load step's kink in u propagated by the delay.
Default ``delay_breaks`` = 2 (the jump at tau and the kink at 2 tau; tau is always a breakpoint, it ends
the segment on which u(t - tau) = u_pre). Measured on Example 2 (RK45 and DOP853, rtol 1e-5..1e-9,
delay_breaks 1..8 against DOP853 at rtol 1e-12): the number of restarts changes nfev by < 10 % and the
error by less than the run-to-run scatter of the error control, so smoothing discontinuities of order
>= 3 are left to the error control. The kinks of sat(.) (and the sign(Hhat) switch of v) are not
breakpoints: their times are not known in advance (Example 1 is bang-bang with hundreds of them); the
error control resolves them.

Tolerances: rtol as given; atol default rtol * 1e-2 (many states start at 0 or stay near W^0 = 0.08, so
this is relative control for every state that matters; scipy's default atol = 1e-6 would cap every run
below rtol 1e-6).

Metrics: on the grid t_j = j eval_dt (default: the example's dt) from the dense output, by the formulas of
spec §9 (trapezoid rules; frac_sat the share of grid points with u != v). wall_s is the integration
loop, including the dense sampling of the state onto that grid (what ``solve_ivp(t_eval=...)`` pays);
post_s is the control law on the grid and the metrics. A run that blows up (non-finite state,
max |state| > 1e6, or a solver failure) returns bounded = 0 and NaN metrics.
"""

from __future__ import annotations

import bisect
import math
import time

import numpy as np

from ..base._grid import whole_steps
from ..design._examples import EXAMPLE1, EXAMPLE2, resolve_parameters

METHODS = ("RK45", "DOP853")
DEFAULT_DELAY_BREAKS = {"RK45": 2, "DOP853": 2}
DIVERGENCE_BOUND = 1e6
METRIC_NAMES = ("bounded", "rms_z1", "rms_z1_late", "tv_u", "int_u2", "int_abs_u", "z1_final", "peak_lam",
                "frac_sat", "max_z1", "peak_zeta", "n_sign_N", "peak_v")


def _example(example):
    if isinstance(example, str):
        table = {"example1": EXAMPLE1, "example2": EXAMPLE2}
        if example not in table:
            raise ValueError(f"example: expected 'example1' or 'example2', got {example!r}")
        return table[example]
    if getattr(example, "name", None) in ("example1", "example2"):
        return example
    raise ValueError(f"example: expected 'example1' or 'example2', got {example!r}")


class Model:
    """The closed loop of one plant under ``proposed`` (spec §6), numpy, state layout of the library.

    State order (``layout``): x (2), zeta, Xhat (2), W_1, W_2, W_H (q^2 each), omega_2, I, W_S (qS^4),
    lambda, W_s1 (q) -- the order of ``ClosedLoop.state_layout()`` (316 states with q = qS = 4).

    Args:
        example: ``"example1"`` or ``"example2"`` (or its ExampleSpec).
        params: overrides by spec name (defaults: the example's ``defaults()``).
    """

    def __init__(self, example, params: dict | None = None) -> None:
        spec = _example(example)
        self.name = spec.name
        self.spec = spec
        p = resolve_parameters(spec, params)
        if p.get("sigma_s1") is None:
            p["sigma_s1"] = p["sigma"]
        p = {k: (float(v) if v is not None and not isinstance(v, str) else v) for k, v in p.items()}
        self.p = p
        q, qs = int(p["nodes"]), int(p["nodes_S"])
        self.q, self.qs = q, qs
        self.layout = [("x", 2), ("zeta", 1), ("x_hat", 2), ("w_obs_1", q * q), ("w_obs_2", q * q),
                       ("w_input_gain", q * q), ("filtered_ctrl", 1), ("delay_integral", 1),
                       ("w_delay_comp", qs**4), ("sat_aux", 1), ("w_step1", q)]
        self.slices, start = {}, 0
        for name, size in self.layout:
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start
        sl = self.slices
        self.i_zeta, self.i_xh, self.i_om = sl["zeta"].start, sl["x_hat"].start, sl["filtered_ctrl"].start
        self.i_I, self.i_lam = sl["delay_integral"].start, sl["sat_aux"].start
        self.axis = np.linspace(p["lo"], p["hi"], q)[None, :, None]  # (1, q, 1)
        self.axis_s = np.linspace(p["lo"], p["hi"], qs)[None, :, None]
        self.i_yx = np.array([0, self.i_xh + 1])  # the inputs [y, Xhat_2]
        self.sl_w2h = slice(sl["w_obs_2"].start, sl["w_input_gain"].stop)
        self.sl_ws, self.sl_ws1 = sl["w_delay_comp"], sl["w_step1"]
        self.c = dict(p, C1p5=p["C_1"] + 5, C2p3=p["C_2"] + 3)
        self.w2 = p["width"] ** 2
        self.tau, self.u_pre = p["tau"], p["u_pre"]
        if not self.tau > 0:
            raise ValueError(f"tau: expected a delay > 0, got {self.tau}")
        self.load = 0.0  # d_1 of the current segment (Example 2)
        if self.name == "example2":
            self.t_step, self.d1_step = p["t_step"], p["d1_step"]
        else:
            self.t_step, self.d1_step = math.inf, 0.0

    # ------------------------------------------------------------------ pieces
    def reference(self, t):
        if self.name == "example1":
            return np.cos(t), -np.sin(t)
        return 1.15 + 0 * t, 0 * t

    def plant(self, t: float, x1: float, x2: float, u_del: float) -> tuple[float, float]:
        p = self.p
        if self.name == "example1":  # (89)
            dx1 = p["g1"] * x2 - x1 / (1 + x1**4) + p["d1_amp"] * math.sin(t / 3)
            dx2 = p["b2"] * u_del / (p["a2"] + math.tanh(1 + x1)) - x2 * math.exp(-x1 * x1) \
                - p["d2_amp"] * math.cos(t / 6)
            return dx1, dx2
        dx1 = p["F1"] / p["V2"] * x2 - p["F2"] / p["V2"] * x1 - p["kr2"] * x1 * x1 + self.load / p["V2"]  # (100)
        dx2 = p["Fi"] / p["V1"] * u_del - p["F1"] / p["V1"] * x2 - p["kr1"] * x2 * x2 + p["d2"] / p["V1"]
        return dx1, dx2

    def law(self, t, X: np.ndarray) -> dict:
        """The control law of §6 on columns: t (m,), X (N, m) -> signals, each (m,) (bases (r, m))."""
        c, m = self.c, X.shape[1]
        y, xh2 = X[0], X[self.i_xh + 1]
        E = np.exp(-(X[self.i_yx, None, :] - self.axis) ** 2 / self.w2)  # (2, q, m): eq. (8) per axis
        ey = E[0]
        S = (ey[:, None, :] * E[1][None, :, :]).reshape(-1, m)  # S([y, Xhat_2]), row-major
        W2H = X[self.sl_w2h].reshape(2, -1, m)  # W_2 and W_H, adjacent in the layout
        f2, h = (W2H * S).sum(1)
        e1 = y - X[self.i_xh]
        y_r, yd_r = self.reference(t)
        z1 = y - y_r
        beta1 = c["C1p5"] * z1 + (X[self.sl_ws1] * ey).sum(0) - yd_r  # (39), S_s1 = S([y])
        zeta = X[self.i_zeta]
        alpha1 = zeta**2 * np.cos(zeta) * beta1
        omega, integral, lam = X[self.i_om], X[self.i_I], X[self.i_lam]
        om_dot = (alpha1 - omega) / c["pi_2"]
        z2 = xh2 - omega - lam + h * integral
        wh_dot = c["gamma_H"] * z2 * S - c["sigma"] * (W2H[1] - c["W0"])  # (73)
        c_h = f2 + c["k_2"] * e1 + (wh_dot * S).sum(0) * integral  # (64)
        if self.qs == self.q:
            Es = E
        else:
            Es = np.exp(-(X[self.i_yx, None, :] - self.axis_s) ** 2 / self.w2)
        Ehi = np.exp(-(np.stack([h, integral])[:, None, :] - self.axis_s) ** 2 / self.w2)
        s_yx = (Es[0][:, None, :] * Es[1][None, :, :]).reshape(-1, m)
        s_hi = (Ehi[0][:, None, :] * Ehi[1][None, :, :]).reshape(-1, m)
        SS = (s_yx[:, None, :] * s_hi[None, :, :]).reshape(-1, m)  # S_S([y, Xhat_2, Hhat, I])
        M = c["C2p3"] * z2 + z1 + (X[self.sl_ws] * SS).sum(0) + c_h - om_dot
        den = h * h + c["vartheta"]
        v = -h / den * M - c["beta"] * lam * np.sign(h)  # (71), taudot = 0
        u = np.minimum(np.maximum(v, c["u_min"]), c["u_max"])
        return dict(e1=e1, S=S, Ss1=ey, SS=SS, f2=f2, h=h, z1=z1, beta1=beta1, om_dot=om_dot, z2=z2,
                    wh_dot=wh_dot, M=M, den=den, v=v, u=u, lam=lam, zeta=zeta, alpha1=alpha1)

    def derivative(self, t: float, state: np.ndarray, u_del: float, sig: dict | None = None,
                   col: int = 0) -> np.ndarray:
        """d state/dt at (t, state) given u(t - tau); ``sig``: the law already evaluated (column ``col``)."""
        p, sl = self.p, self.slices
        if sig is None:
            sig = self.law(np.array([t]), state[:, None])
            col = 0
        S, z1, z2 = sig["S"][:, col], sig["z1"][col], sig["z2"][col]
        h, u, v, M = sig["h"][col], sig["u"][col], sig["v"][col], sig["M"][col]
        e1, f2 = sig["e1"][col], sig["f2"][col]
        sigma, w0 = p["sigma"], p["W0"]
        d = np.empty(self.size)
        d[0], d[1] = self.plant(t, state[0], state[1], u_del)
        d[self.i_zeta] = z1 * sig["beta1"][col] / p["K"]  # (40)
        w1 = state[sl["w_obs_1"]]
        d[self.i_xh] = state[self.i_xh + 1] + w1 @ S + p["k_1"] * e1  # (16)
        d[self.i_xh + 1] = h * u_del + f2 + p["k_2"] * e1
        d[sl["w_obs_1"]] = p["gamma_1"] * z1 * S - sigma * (w1 - w0)  # (41)
        d[sl["w_obs_2"]] = p["gamma_2"] * z2 * S - sigma * (state[sl["w_obs_2"]] - w0)  # (72)
        d[sl["w_input_gain"]] = sig["wh_dot"][:, col]  # (73)
        d[self.i_om] = sig["om_dot"][col]  # (27)
        d[self.i_I] = u - u_del
        d[sl["w_delay_comp"]] = p["gamma_S"] * z2 * sig["SS"][:, col] - sigma * (state[sl["w_delay_comp"]] - w0)
        lam = state[self.i_lam]
        d[self.i_lam] = p["vartheta"] / sig["den"][col] * M - p["beta"] * abs(h) * lam + h * (u - v)  # (63)
        d[sl["w_step1"]] = p["gamma_s1"] * z1 * sig["Ss1"][:, col] - p["sigma_s1"] * (state[sl["w_step1"]] - w0)
        return d

    def initial_state(self) -> np.ndarray:
        """Initial conditions of §7: x(0), Xhat(0), weights, zeta(0), lambda = 0, I = tau u_pre, omega = alpha_1(0)."""
        p, sl = self.p, self.slices
        s = np.zeros(self.size)
        s[0:2] = p["x0_1"], p["x0_2"]
        s[self.i_zeta] = p["zeta0"]
        s[sl["x_hat"]] = p["xhat0_1"], p["xhat0_2"]
        s[sl["w_obs_1"]], s[sl["w_obs_2"]], s[sl["w_input_gain"]] = p["W_1_0"], p["W_f_0"], p["W_H_0"]
        s[sl["w_delay_comp"]], s[sl["w_step1"]] = p["W_S_0"], p["W_s1_0"]
        s[self.i_I] = self.tau * self.u_pre
        s[self.i_om] = self.law(np.zeros(1), s[:, None])["alpha1"][0]  # omega_2(0) = alpha_1(0)
        return s


class _History:
    """Dense outputs of the accepted steps over the last tau: u(s) = sat(v(state(s))) for s >= 0."""

    def __init__(self) -> None:
        self.ends: list[float] = []
        self.dense: list = []
        self.lo = 0
        self.future_reads = 0

    def add(self, t_new: float, dense) -> None:
        self.ends.append(t_new)
        self.dense.append(dense)

    def prune(self, t_keep: float) -> None:
        """Drop dense outputs that end before t_keep."""
        lo = self.lo
        while lo < len(self.ends) - 1 and self.ends[lo] < t_keep:
            self.dense[lo] = None
            lo += 1
        self.lo = lo

    def state(self, s: float) -> np.ndarray:
        if s > self.ends[-1]:
            self.future_reads += 1  # only from select_initial_step's trial point
            return self.dense[-1](self.ends[-1])
        i = bisect.bisect_left(self.ends, s, self.lo)
        return self.dense[i](max(s, self.dense[i].t_old))


def solve_plant(example, params: dict | None = None, method: str = "RK45", rtol: float = 1e-6,
                atol: float | None = None, eval_dt: float | None = None, transient: float | None = None,
                t_end: float | None = None, delay_breaks: int | None = None,
                max_step: float | None = None) -> dict:
    """Integrate one plant of Example 1 or 2 under ``proposed`` with scipy's RK45 or DOP853.

    Args:
        example: ``"example1"`` or ``"example2"``.
        params: overrides by spec name (e.g. ``kr1``, ``x0_1``, ``tau``, ``g1``, ``K``).
        method: ``"RK45"`` or ``"DOP853"``.
        rtol, atol: tolerances (atol default: rtol * 1e-2).
        eval_dt: the metric grid step (default: the example's dt, 1e-3 s / 2e-3 min).
        transient: T_tr (default: 5 s / 10 min). t_end: T (default: 20 s / 40 min).
        delay_breaks: restarts at k tau (k = 1..delay_breaks) and t_s + k tau (k < delay_breaks).
        max_step: at most tau (the default; see the module docstring).

    Returns:
        dict: wall_s (integration), post_s (metrics), nfev, steps (accepted), capped_steps,
        segments, status ("finished", "diverged" or "failed: ..."), t_div, metrics (rms_z1, rms_z1_late,
        tv_u, int_u2, int_abs_u, z1_final, peak_lam, frac_sat, bounded, and max_z1, peak_zeta, n_sign_N,
        peak_v), t (n_t,) and y (N, n_t) on the grid (state in ``layout`` order), u and v on the grid, layout.
    """
    from scipy.integrate import DOP853, RK45

    solver_cls = {"RK45": RK45, "DOP853": DOP853}.get(method)
    if solver_cls is None:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    model = Model(example, params)
    spec = model.spec
    t_end = spec.t_end if t_end is None else float(t_end)
    eval_dt = spec.dt if eval_dt is None else float(eval_dt)
    transient = spec.transient if transient is None else float(transient)
    atol = rtol * 1e-2 if atol is None else atol
    tau = model.tau
    max_step = tau if max_step is None else float(max_step)
    if not 0 < max_step <= tau * (1 + 1e-12):
        raise ValueError(f"max_step: expected 0 < max_step <= tau = {tau} (explicit history), got {max_step}")
    delay_breaks = DEFAULT_DELAY_BREAKS[method] if delay_breaks is None else int(delay_breaks)
    n_grid = whole_steps(t_end, eval_dt)
    if n_grid is None:
        raise ValueError(f"eval_dt: t_end = {t_end} is not a whole number of eval_dt = {eval_dt}")
    t_grid = np.arange(n_grid + 1) * eval_dt

    breaks = {k * tau for k in range(1, max(delay_breaks, 1) + 1)}
    if 0 < model.t_step < t_end:
        breaks.add(model.t_step)
        breaks.update(model.t_step + k * tau for k in range(1, delay_breaks))
    breaks = sorted(b for b in breaks if 0 < b < t_end * (1 - 1e-12))
    bounds = []  # segment ends; breakpoints closer than 1e-9 tau merge (k tau next to t_s)
    for b in breaks + [t_end]:
        if not bounds or b - bounds[-1] > 1e-9 * tau:
            bounds.append(b)

    hist = _History()
    state = model.initial_state()
    Y = np.full((model.size, n_grid + 1), np.nan)
    Y[:, 0] = state
    j_next = 1
    first = [True]
    u_pre = model.u_pre
    tt = np.empty(2)

    def rhs(t, y):
        if first[0]:  # on [0, tau]: u(t - tau) = u_pre
            sig = model.law(np.array([t]), y[:, None])
            return model.derivative(t, y, u_pre, sig, 0)
        yd = hist.state(t - tau)
        tt[0], tt[1] = t, t - tau
        sig = model.law(tt, np.stack([y, yd], axis=1))
        return model.derivative(t, y, sig["u"][1], sig, 0)

    result = dict(method=method, rtol=rtol, atol=atol, example=model.name, layout=model.layout, max_step=max_step,
                  breakpoints=bounds[:-1])
    nfev = steps = capped = 0
    status, t_div = "finished", math.nan
    t0 = 0.0
    started = time.perf_counter()
    with np.errstate(all="ignore"):
        try:
            for k, t_bound in enumerate(bounds):
                first[0] = k == 0
                model.load = model.d1_step if t0 >= model.t_step - 1e-9 * tau else 0.0  # d_1 of this segment
                solver = solver_cls(rhs, t0, state, t_bound, max_step=max_step, rtol=rtol, atol=atol)
                while solver.status == "running":
                    message = solver.step()
                    if solver.status == "failed":
                        status = f"failed: {message}"
                        break
                    steps += 1
                    h = solver.t - solver.t_old
                    if h >= max_step * (1 - 1e-12):
                        capped += 1
                    y_new = solver.y
                    if not np.isfinite(y_new).all() or np.abs(y_new).max() > DIVERGENCE_BOUND:
                        status, t_div = "diverged", solver.t
                        break
                    dense = solver.dense_output()
                    hist.add(solver.t, dense)
                    j_end = j_next
                    while j_end <= n_grid and t_grid[j_end] <= solver.t * (1 + 1e-14):
                        j_end += 1
                    if j_end > j_next:
                        Y[:, j_next:j_end] = dense(t_grid[j_next:j_end])
                        j_next = j_end
                    hist.prune(solver.t - tau - max_step)
                nfev += solver.nfev  # includes DOP853's 3 extra stages a step for its dense output
                if status != "finished":
                    break
                state, t0 = solver.y.copy(), t_bound
        except (ValueError, FloatingPointError, OverflowError, ZeroDivisionError, np.linalg.LinAlgError) as err:
            status = f"failed: {type(err).__name__}: {err}"
    wall = time.perf_counter() - started
    result.update(wall_s=wall, nfev=nfev, steps=steps, capped_steps=capped, segments=len(bounds),
                  status=status, t_div=t_div, future_reads=hist.future_reads, t=t_grid)

    started = time.perf_counter()
    if status == "finished" and j_next == n_grid + 1 and np.isfinite(Y).all():
        u, v, metrics = _grid_metrics(model, t_grid, Y, t_end, transient)
        result.update(y=Y, u=u, v=v, metrics=metrics)
    else:
        if status == "finished":
            status = "diverged"
            result["status"] = status
        result.update(y=Y, u=None, v=None,
                      metrics={k: (0.0 if k == "bounded" else math.nan) for k in METRIC_NAMES})
    result["post_s"] = time.perf_counter() - started
    return result


def _trapezoid(values: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(t)))


def _grid_metrics(model: Model, t: np.ndarray, Y: np.ndarray, t_end: float, transient: float,
                  chunk: int = 4096):
    """u, v and the metrics of spec §9 on the grid (trapezoid rules; updated 2026-12-15)."""
    n = t.shape[0]
    u, v, z1, lam, zeta = (np.empty(n) for _ in range(5))
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        sig = model.law(t[a:b], Y[:, a:b])
        u[a:b], v[a:b], z1[a:b], lam[a:b], zeta[a:b] = sig["u"], sig["v"], sig["z1"], sig["lam"], sig["zeta"]
    eps = 1e-9 * max(1.0, t_end)

    def rms(lo: float) -> float:
        mask = t >= lo - eps
        if mask.sum() < 2 or t_end - lo <= 0:
            return math.nan
        return math.sqrt(_trapezoid(z1[mask] ** 2, t[mask]) / (t_end - lo))

    gain = zeta**2 * np.cos(zeta)
    signs = np.sign(gain)
    signs = signs[signs != 0]
    tr = t >= transient - eps
    metrics = dict(
        bounded=1.0, rms_z1=rms(transient), rms_z1_late=rms(0.75 * t_end),
        tv_u=float(np.abs(np.diff(u)).sum()), int_u2=_trapezoid(u**2, t), int_abs_u=_trapezoid(np.abs(u), t),
        z1_final=float(z1[-1]), peak_lam=float(np.abs(lam).max()), frac_sat=float(np.mean(u != v)),
        max_z1=float(np.abs(z1[tr]).max()) if tr.any() else math.nan, peak_zeta=float(np.abs(zeta).max()),
        n_sign_N=float(np.count_nonzero(signs[1:] != signs[:-1])), peak_v=float(np.abs(v).max()),
    )
    return u, v, metrics


def solve_ivp_example2(t_end: float, rtol: float = 1e-6, params: dict | None = None) -> dict:
    """One Example 2 plant with scipy's RK45 (the benchmark's baseline): wall time, steps, y(T), status.

    Implemented on :func:`solve_plant` (metric grid: the example's dt, so t_end a multiple of 2e-3); the
    grid arrays are dropped (a benchmark keeps several results), ``y_end`` = y(T) = C_A2(T).
    """
    out = solve_plant("example2", params=params, method="RK45", rtol=rtol, t_end=t_end)
    out["y_end"] = float(out["y"][0, -1])
    for key in ("t", "y", "u", "v"):
        out.pop(key)
    return out
