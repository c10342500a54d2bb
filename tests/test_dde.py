"""The simulator's delay queue against exact solutions of linear delay equations (spec §7).

y'(t) = a y(t) + b y(t - tau), y(s) = h for s <= 0, simulated as a LinearDDE (the queue stores y at
the grid points, stages read it by linear interpolation). Second methods: the method-of-steps
piecewise polynomial (a = 0) and scipy's DOP853 applied interval by interval (a != 0).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import linear_dde, method_of_steps
from scipy.integrate import solve_ivp

from torch_adaptive.sim._simulate import simulate


def run(dde, t_end, dt, path="fused"):
    r = simulate(dde, t_end, dt, record_every=dt, path=path)
    return r.t.numpy(), r.series["y"].numpy()  # (T,), (T, B)


def test_method_of_steps_formula_is_the_textbook_one():
    """The generic helper equals sum_{j=0}^{floor(t)+1} (-1)^j (t-(j-1))^j / j! (b = -1, tau = 1)."""
    from math import factorial, floor

    t = np.linspace(0, 5, 101)
    textbook = [sum((-1) ** j * (ti - (j - 1)) ** j / factorial(j) for j in range(floor(ti) + 2)) for ti in t]
    assert np.allclose(method_of_steps(t, -1.0, 1.0), textbook, rtol=0, atol=1e-13)
    # and it solves the equation: y'(t) = -y(t - 1) by central differences away from the kinks
    tt = np.array([0.5, 1.5, 2.25, 3.7, 4.9])
    h = 1e-6
    dy = (method_of_steps(tt + h, -1.0, 1.0) - method_of_steps(tt - h, -1.0, 1.0)) / (2 * h)
    assert np.allclose(dy, -method_of_steps(tt - 1.0, -1.0, 1.0), atol=1e-8)


@pytest.fixture(scope="module")
def classic_errors():
    """Max error of y' = -y(t - 1), y = 1 on t <= 0, over [0, 5], per path and step."""
    out, sols = {}, {}
    for path in ("fused", "torchdiffeq"):
        for dt in (0.02, 0.01, 0.005):
            t, y = run(linear_dde(a=0.0, b=-1.0, delay=1.0, history=1.0), 5.0, dt, path)
            out[path, dt] = np.abs(y[:, 0] - method_of_steps(t, -1.0, 1.0)).max()
            sols[path, dt] = y[:, 0]
    return out, sols


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_classic_dde_converges_at_order_two(classic_errors, path):
    """Observed order in [1.8, 2.2]: RK4 is 4th order, but the delayed value is linearly interpolated
    (error dt^2/8 |y''|), so the global error is O(dt^2) (measured 1.04e-5 at dt = 0.01)."""
    errors, _ = classic_errors
    dts = np.array([0.02, 0.01, 0.005])
    errs = np.array([errors[path, dt] for dt in dts])
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(order - 2.0) <= 0.2, (order, errs)  # second order: linear interpolation of the history
    # magnitude: interpolation budget T |b|^3 dt^2 / 8 max|y| = 5 * 1e-4 / 8 = 6.3e-5 at dt = 0.01
    assert errs[1] < 6.3e-5
    assert errs[1] > 1e-7  # not exact: a test that cannot fail would be worthless here


def test_paths_agree(classic_errors):
    """path="fused" and path="torchdiffeq" implement the same tableau and queue: agree to 1e-12."""
    _, sols = classic_errors
    for dt in (0.02, 0.01, 0.005):
        assert np.abs(sols["fused", dt] - sols["torchdiffeq", dt]).max() <= 1e-12


TAUS = (0.5, 1.0, 1.3)
BS = (-1.0, -0.5, -2.0)


@pytest.fixture(scope="module")
def batch_of_delays():
    """Three plants with their own delay and gain in one batch, at two steps."""
    b, tau = torch.tensor(BS, dtype=torch.float64), torch.tensor(TAUS, dtype=torch.float64)
    return {dt: run(linear_dde(a=0.0, b=b, delay=tau, history=1.0, batch=3), 5.0, dt) for dt in (0.01, 0.005)}


@pytest.mark.parametrize("i", range(3))
def test_batch_of_delays_equals_each_alone(batch_of_delays, i):
    """Plant i inside the batch == plant i simulated alone (queue rows never mix): 1e-14."""
    t, yb = batch_of_delays[0.01]
    _, ya = run(linear_dde(a=0.0, b=BS[i], delay=TAUS[i], history=1.0), 5.0, 0.01)
    assert np.abs(yb[:, i] - ya[:, 0]).max() <= 1e-14


@pytest.mark.parametrize("i", range(3))
def test_batch_of_delays_against_method_of_steps(batch_of_delays, i):
    """Each row against its own method-of-steps solution; error O(dt^2) (ratio 4 when dt halves).

    Bound: interpolation budget T |b|^3 dt^2 / 8 (y'' = b^2 y(t - 2 tau), |y| <= 1): 6.3e-5 (b = -1),
    7.8e-6 (b = -0.5), 5e-4 (b = -2) at dt = 0.01.
    """
    errs = []
    for dt in (0.01, 0.005):
        t, y = batch_of_delays[dt]
        errs.append(np.abs(y[:, i] - method_of_steps(t, BS[i], TAUS[i])).max())
    assert errs[0] < 5.0 * abs(BS[i]) ** 3 * 0.01**2 / 8
    assert 3.2 < errs[0] / errs[1] < 4.8, errs  # order 2


def method_of_steps_ivp(a: float, b: float, tau: float, history: float, t_end: float):
    """y' = a y + b y(t - tau) by DOP853 (rtol 1e-12) on [j tau, (j+1) tau], using the previous dense output."""
    segments = []

    def y_at(t):
        if t <= 0:
            return history
        for _, t1, sol in segments:
            if t <= t1 + 1e-15:
                return sol(t)[0]
        raise AssertionError("history query beyond the solved range")

    t0, y0 = 0.0, history
    while t0 < t_end - 1e-12:
        t1 = min(t0 + tau, t_end)
        sol = solve_ivp(lambda t, y: a * y + b * y_at(t - tau), (t0, t1), [y0], method="DOP853", rtol=1e-12,
                        atol=1e-13, dense_output=True)
        segments.append((t0, t1, sol.sol))
        t0, y0 = t1, sol.y[0, -1]
    return np.vectorize(y_at)


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_nonzero_a_and_history_against_scipy_method_of_steps(path):
    """a != 0 (one stable, one unstable instantaneous term), history 2: scipy piecewise reference.

    Errors 1.7e-5 / 2.5e-5 at dt = 0.01 (order 2 as above): tolerance 1e-4, and order >= 1.8.
    """
    a, tau = (-0.5, 0.3), (0.7, 1.0)
    refs = [method_of_steps_ivp(a[i], -1.0, tau[i], 2.0, 5.0) for i in range(2)]
    errs = {}
    for dt in (0.01, 0.005):
        dde = linear_dde(a=torch.tensor(a, dtype=torch.float64), b=-1.0, delay=torch.tensor(tau, dtype=torch.float64),
                        history=2.0, batch=2)
        t, y = run(dde, 5.0, dt, path)
        errs[dt] = np.array([np.abs(y[:, i] - refs[i](t)).max() for i in range(2)])
    assert (errs[0.01] < 1e-4).all()
    assert (np.log2(errs[0.01] / errs[0.005]) > 1.8).all()


def test_delay_equal_to_step_is_allowed_and_accurate():
    """tau = dt is the smallest delay the queue serves (spec §7): the stage at t + dt reads u(t_k)."""
    for path in ("fused", "torchdiffeq"):
        t, y = run(linear_dde(a=0.0, b=-1.0, delay=0.01, history=1.0), 1.0, 0.01, path)
        # y' = -y(t - 0.01) ~ y' = -y: exact method-of-steps solution, O(dt^2) interpolation error
        assert np.abs(y[:, 0] - method_of_steps(t, -1.0, 0.01)).max() < 1e-4
