"""The baseline a researcher writes by hand: one plant at a time with ``scipy.integrate.solve_ivp``.

Example 2 under the ``proposed`` controller (spec §6, n = 2), written with numpy for a single plant and
integrated by scipy's adaptive RK45 (rtol 1e-6). The delayed input u(t - tau) is read from a growing
history of (t, u) pairs appended after every accepted step (np.interp), the usual hand-written way.
Used only by the benchmark (needs scipy, a ``dev`` dependency).
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from .examples import EXAMPLE2


def _grid(lo: float, hi: float, dims: int, q: int = 4) -> np.ndarray:
    axis = np.linspace(lo, hi, q)
    return np.array(list(itertools.product(axis, repeat=dims)))  # row-major, (q^dims, dims)


def example2_rhs_factory(params: dict | None = None):
    """Return (rhs(t, state, u_delayed) -> (dstate, u), state0) for Example 2 ``proposed`` (spec §6)."""
    p = dict(EXAMPLE2.defaults())
    p.update(params or {})
    w = p["width"]
    c2, c1, c4 = _grid(p["lo"], p["hi"], 2), _grid(p["lo"], p["hi"], 1), _grid(p["lo"], p["hi"], 4)

    def basis(z, centers):
        return np.exp(-((z[None, :] - centers) ** 2).sum(1) / w**2)  # (8)

    sl = {"x": slice(0, 2), "xh": slice(2, 4), "w1": slice(4, 20), "w2": slice(20, 36), "wh": slice(36, 52),
          "ws1": slice(52, 56), "wS": slice(56, 312), "zeta": 312, "lam": 313, "om": 314, "I": 315}
    state0 = np.zeros(316)
    state0[sl["x"]] = [p["x0_1"], p["x0_2"]]
    state0[sl["xh"]] = [p["xhat0_1"], p["xhat0_2"]]
    state0[sl["w1"]], state0[sl["w2"]], state0[sl["wh"]] = p["W_1_0"], p["W_f_0"], p["W_H_0"]
    state0[sl["ws1"]], state0[sl["wS"]] = p["W_s1_0"], p["W_S_0"]
    sigma, W0 = p["sigma"], p["W0"]

    def rhs(t, st, u_del):
        x1, x2 = st[0], st[1]
        xh = st[sl["xh"]]
        y = x1
        S = basis(np.array([y, xh[1]]), c2)
        Ss1 = basis(np.array([y]), c1)
        w1, w2, wh, ws1, wS = (st[sl[k]] for k in ("w1", "w2", "wh", "ws1", "wS"))
        zeta, lam, om, I = st[312], st[313], st[314], st[315]
        e1 = y - xh[0]
        f1b, f2, h = w1 @ S, w2 @ S, wh @ S
        z1 = y - 1.15
        beta1 = (p["C_1"] + 5) * z1 + ws1 @ Ss1
        alpha1 = zeta**2 * np.cos(zeta) * beta1
        om_dot = (alpha1 - om) / p["pi_2"]
        z2 = xh[1] - om - lam + h * I
        SS = basis(np.array([y, xh[1], h, I]), c4)
        wh_dot = p["gamma_H"] * z2 * S - sigma * (wh - W0)
        ch = f2 + p["k_2"] * e1 + (wh_dot @ S) * I
        M = (p["C_2"] + 3) * z2 + z1 + wS @ SS + ch - om_dot
        v = -h / (h * h + p["vartheta"]) * M - p["beta"] * lam * np.sign(h)
        u = min(max(v, p["u_min"]), p["u_max"])
        d = np.empty_like(st)
        d1 = p["d1_step"] if t >= p["t_step"] else 0.0
        d[0] = p["F1"] / p["V2"] * x2 - p["F2"] / p["V2"] * x1 - p["kr2"] * x1**2 + d1 / p["V2"]
        d[1] = p["Fi"] / p["V1"] * u_del - p["F1"] / p["V1"] * x2 - p["kr1"] * x2**2 + p["d2"] / p["V1"]
        d[2] = xh[1] + f1b + p["k_1"] * e1
        d[3] = h * u_del + f2 + p["k_2"] * e1
        d[sl["w1"]] = p["gamma_1"] * z1 * S - sigma * (w1 - W0)
        d[sl["w2"]] = p["gamma_2"] * z2 * S - sigma * (w2 - W0)
        d[sl["wh"]] = wh_dot
        d[sl["ws1"]] = p["gamma_s1"] * z1 * Ss1 - sigma * (ws1 - W0)
        d[sl["wS"]] = p["gamma_S"] * z2 * SS - sigma * (wS - W0)
        d[312] = z1 * beta1 / p["K"]
        d[313] = p["vartheta"] / (h * h + p["vartheta"]) * M - p["beta"] * abs(h) * lam + h * (u - v)
        d[314] = om_dot
        d[315] = u - u_del
        return d, u

    return rhs, state0, p


def solve_ivp_example2(t_end: float, rtol: float = 1e-6, params: dict | None = None) -> dict:
    """Integrate one Example 2 plant with scipy's RK45; return the wall time, steps and y(T)."""
    from scipy.integrate import RK45

    rhs, state0, p = example2_rhs_factory(params)
    tau = p["tau"]
    hist_t, hist_u = [0.0], [rhs(0.0, state0, 0.0)[1]]

    def u_delayed(t):
        s = t - tau
        return 0.0 if s < 0 else float(np.interp(s, hist_t, hist_u))

    started = time.perf_counter()
    solver = RK45(lambda t, y: rhs(t, y, u_delayed(t))[0], 0.0, state0, t_end, rtol=rtol, atol=1e-8,
                  max_step=tau)
    steps = 0
    while solver.status == "running":
        solver.step()
        steps += 1
        u_now = rhs(solver.t, solver.y, u_delayed(solver.t))[1]
        hist_t.append(solver.t)
        hist_u.append(u_now)
    return {"wall_s": time.perf_counter() - started, "steps": steps, "y_end": float(solver.y[0]),
            "status": solver.status}
