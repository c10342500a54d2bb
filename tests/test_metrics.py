"""Metrics of spec §9 (plus IAE/ISE/ITAE) against closed forms, on systems whose signals are known.

The test system (conftest.SignalSystem) integrates y' = -y, y(0) = 1 with RK4, so on the grid
y_k = R^k exactly up to rounding, R = 1 - dt + dt^2/2 - dt^3/6 + dt^4/24 (every 4-stage order-4 RK
method). Its signals are chosen functions of (t, y, k). Two kinds of checks:
* against the continuous closed form (1 - e^-T, ...): trapezoid error T dt^2 max|f''| / 12;
* against the discrete closed form on the grid (the metric's definition): rounding only, 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import SignalSystem, rk4_factor

from torch_adaptive.sim._simulate import simulate

DT = 0.01
T = 2.0
K = round(T / DT)


def same(y):
    return {"z1": y, "u": y, "v": y}


@pytest.fixture(scope="module")
def decay():
    """z_1 = u = v = y = e^-t (numerically R^k), T = 2, transient 0.5."""
    r = simulate(SignalSystem(lambda t, y, k: same(y), dt=DT), T, DT, transient=0.5, record_every=DT)
    yk = rk4_factor(-DT) ** np.arange(K + 1)
    return r.metrics, yk


def trapezoid(f):
    return DT * (f.sum() - 0.5 * (f[0] + f[-1]))


def test_solution_is_the_rk4_iterate(decay):
    """Sanity: the recorded y is R^k (so the discrete closed forms below are exact)."""
    r = simulate(SignalSystem(lambda t, y, k: same(y), dt=DT), T, DT, record_every=DT, record=("z1",))
    assert np.allclose(r.series["z1"][:, 0].numpy(), decay[1], rtol=1e-13, atol=0)


@pytest.mark.parametrize("key,closed,fpp", [
    ("iae_z1", 1 - math.exp(-T), 1.0),  # int e^-t; |f''| <= 1
    ("int_abs_u", 1 - math.exp(-T), 1.0),
    ("ise_z1", (1 - math.exp(-2 * T)) / 2, 4.0),  # int e^-2t; |f''| <= 4
    ("int_u2", (1 - math.exp(-2 * T)) / 2, 4.0),
    ("itae_z1", 1 - (1 + T) * math.exp(-T), 2.0),  # int t e^-t; |f''| = |t - 2| e^-t <= 2
])
def test_integrals_against_continuous_closed_forms(decay, key, closed, fpp):
    """Trapezoid on the grid: |error| <= T dt^2 max|f''| / 12 (plus RK4 error ~T dt^4 / 120, negligible)."""
    metrics, _ = decay
    assert abs(metrics[key].item() - closed) <= T * DT**2 * fpp / 12
    assert metrics[key].item() != closed  # trapezoid is not exact here: the bound above is what is tested


def test_integrals_against_discrete_closed_forms(decay):
    """The metrics are exactly the trapezoid sums of the grid samples (rounding: 1e-12)."""
    metrics, yk = decay
    tk = DT * np.arange(K + 1)
    R = rk4_factor(-DT)
    geometric = DT * ((1 - R ** (K + 1)) / (1 - R) - 0.5 * (1 + R**K))  # trapezoid of R^k in closed form
    assert metrics["iae_z1"].item() == pytest.approx(geometric, rel=1e-12)
    assert metrics["ise_z1"].item() == pytest.approx(trapezoid(yk**2), rel=1e-12)
    assert metrics["itae_z1"].item() == pytest.approx(trapezoid(tk * yk), rel=1e-12)


def test_pointwise_metrics(decay):
    """rms over [T_tr, T] = [0.5, 2] (k >= 50) and the late window [0.75 T, T] (k >= 150) as trapezoid integrals
    divided by the window length (spec §9 since 2026-12-15), max, final value, TV."""
    metrics, yk = decay
    assert metrics["rms_z1"].item() == pytest.approx(math.sqrt(trapezoid(yk[50:] ** 2) / 1.5), rel=1e-12)
    assert metrics["rms_z1_late"].item() == pytest.approx(math.sqrt(trapezoid(yk[150:] ** 2) / 0.5), rel=1e-12)
    assert metrics["max_z1"].item() == pytest.approx(yk[50], rel=1e-12)  # decreasing: first point after T_tr
    assert metrics["z1_final"].item() == pytest.approx(yk[-1], rel=1e-12)
    assert metrics["tv_u"].item() == pytest.approx(1 - yk[-1], rel=1e-12)  # monotone: TV = u_0 - u_K
    assert metrics["frac_sat"].item() == 0.0  # u == v everywhere
    assert metrics["peak_v"].item() == 1.0
    assert metrics["bounded"].item() == 1.0 and math.isnan(metrics["t_div"].item())
    # continuous check of the rms: mean of e^-2t over [0.5, 2] = (e^-1 - e^-4) / (2 * 1.5); the trapezoid rule
    # is second order (|error| <= (T - T_tr) dt^2 max|f''| / 12 = 1.5e-4 * 4 / 12 on the integral), the plain grid
    # mean it replaces was first order (its error here: 2.2e-3 relative)
    exact = math.sqrt((math.exp(-1) - math.exp(-4)) / 3)
    assert metrics["rms_z1"].item() == pytest.approx(exact, rel=1e-4)
    assert abs(math.sqrt(np.mean(yk[50:] ** 2)) - exact) / exact > 1e-3


def test_tv_of_an_oscillating_control():
    """u = sin(t) on [0, 2 pi]: TV = 4 (continuous); on the grid it is sum |sin t_{k+1} - sin t_k| exactly."""
    dt, t_end = math.pi / 200, 2 * math.pi
    r = simulate(SignalSystem(lambda t, y, k: {"z1": y, "u": torch.sin(t).expand(1), "v": torch.sin(t).expand(1)},
                              dt=dt), t_end, dt, record_every=None)
    grid = dt * np.arange(401)
    assert r.metrics["tv_u"].item() == pytest.approx(np.abs(np.diff(np.sin(grid))).sum(), rel=1e-12)
    assert r.metrics["tv_u"].item() == pytest.approx(4.0, abs=1e-12)  # grid contains the extrema pi/2, 3 pi/2


def test_fraction_saturated():
    """v = 2 y, u = min(v, 1): saturated (u != v) at the grid points where 2 R^k > 1."""
    def sig(t, y, k):
        v = 2 * y
        return {"z1": y, "v": v, "u": torch.clamp(v, max=1.0)}

    r = simulate(SignalSystem(sig, dt=DT), T, DT)
    yk = rk4_factor(-DT) ** np.arange(K + 1)
    expected = np.mean(2 * yk > 1)
    assert 0.2 < expected < 0.5  # ln 2 / T ~ 0.35: both kinds of points present
    assert r.metrics["frac_sat"].item() == pytest.approx(expected, abs=1e-15)
    assert r.metrics["peak_v"].item() == 2.0
    assert r.metrics["int_u2"].item() == pytest.approx(trapezoid(np.minimum(2 * yk, 1) ** 2), rel=1e-12)


TABLE = [1.0, 0.0, 0.0, -1.0, 0.0, -1.0, 2.0, 0.0, 0.0, 3.0, -0.5, 0.0]  # 3 sign changes, zeros skipped


@pytest.mark.parametrize("key,count_key", [("nussbaum", "n_sign_N"), ("nussbaum2", "n_sign_N2")])
def test_sign_changes_hand_counted_with_exact_zeros(key, count_key):
    """Signs + 0 0 - 0 - + 0 0 + - 0: comparing with the last nonzero sign gives 3 changes
    (+ -> - at k=3, - -> + at k=6, + -> - at k=10); a naive neighbour comparison would count 9."""
    def sig(t, y, k):
        out = {"z1": y, "u": y, "nussbaum": torch.ones_like(y)}  # n_sign_N2 is reported next to n_sign_N
        out[key] = torch.tensor([TABLE[k]], dtype=torch.float64)
        return out

    r = simulate(SignalSystem(sig, dt=DT), (len(TABLE) - 1) * DT, DT)
    assert r.metrics[count_key].item() == 3.0
    if count_key == "n_sign_N2":
        assert r.metrics["n_sign_N"].item() == 0.0  # N = 1 throughout
    else:  # no second Nussbaum state: not applicable, NaN (spec §8(c), §9), never 0
        assert math.isnan(r.metrics["n_sign_N2"].item()) and math.isnan(r.metrics["peak_zeta2"].item())


@pytest.mark.parametrize("dead_zone,expected", [(0.0, 3), (0.3, 3)])
def test_sign_changes_of_cosine(dead_zone, expected):
    """N = cos t on [0, 10] changes sign at pi/2, 3 pi/2, 5 pi/2: 3 (also when zeroed near its roots)."""
    def sig(t, y, k):
        c = torch.cos(t).expand(1)
        return {"z1": y, "u": y, "nussbaum": torch.where(c.abs() < dead_zone, torch.zeros_like(c), c),
                "zeta": 3 * torch.sin(t).expand(1)}

    r = simulate(SignalSystem(sig, dt=DT), 10.0, DT)
    assert r.metrics["n_sign_N"].item() == expected
    grid = DT * np.arange(1001)
    assert r.metrics["peak_zeta"].item() == pytest.approx(np.abs(3 * np.sin(grid)).max(), rel=1e-14)


def test_zeros_between_equal_signs_are_not_changes():
    """N = 1 except 0 where |sin t| < 0.3: many zeros, no sign change."""
    def sig(t, y, k):
        s = torch.sin(t).expand(1)
        return {"z1": y, "u": y, "nussbaum": torch.where(s.abs() < 0.3, torch.zeros_like(s), torch.ones_like(s))}

    r = simulate(SignalSystem(sig, dt=DT), 10.0, DT)
    assert r.metrics["n_sign_N"].item() == 0.0


def test_observer_error_and_lambda_peaks():
    """peak_obs_err = max obs_err; rms_obs_err_tr over t_k >= T_tr; peak_lam = max |lambda|."""
    def sig(t, y, k):
        return {"z1": y, "u": y, "obs_err": 2 * y, "lambda": -5 * y}

    r = simulate(SignalSystem(sig, dt=DT), T, DT, transient=1.0)
    yk = rk4_factor(-DT) ** np.arange(K + 1)
    assert r.metrics["peak_obs_err"].item() == 2.0
    assert r.metrics["rms_obs_err_tr"].item() == pytest.approx(math.sqrt(trapezoid((2 * yk[100:]) ** 2) / 1.0),
                                                                rel=1e-12)
    assert r.metrics["peak_lam"].item() == 5.0


def test_metrics_with_no_samples_are_nan():
    """A window without samples (T_tr beyond the last grid point): rms_z1, max_z1 and rms_obs_err_tr are NaN, never 0
    (spec §9). ``simulate`` now refuses such a transient (base._checks.check_transient), so the accumulator is fed
    directly, as the eager loops feed it."""
    from torch_adaptive.sim._metrics import OnlineMetrics

    metrics = OnlineMetrics(1, DT, 1.0, 1.5, torch.float64)
    steps = round(1.0 / DT)
    for k in range(steps + 1):
        y = torch.full((1,), 0.5 + k * DT, dtype=torch.float64)
        signals = {"z1": y, "u": y, "v": y, "obs_err": y}
        if k == 0:
            metrics.start(tuple(signals))
        metrics.update(k * DT, signals, torch.ones(1, dtype=torch.bool))
    r = metrics.result(torch.ones(1, dtype=torch.bool), torch.full((1,), float("nan"), dtype=torch.float64))
    for key in ("rms_z1", "max_z1", "rms_obs_err_tr"):
        assert math.isnan(r[key].item()), key
    assert math.isfinite(r["rms_z1_late"].item())  # its window (t >= 0.75) does have samples
    with pytest.raises(ValueError, match="transient"):
        simulate(SignalSystem(lambda t, y, k: {"z1": y, "u": y}, dt=DT), 1.0, DT, transient=1.5)


def test_metrics_of_absent_signals_are_absent():
    r = simulate(SignalSystem(lambda t, y, k: {"z1": y, "u": y}, dt=DT), 0.1, DT)
    assert "n_sign_N" not in r.metrics and "frac_sat" not in r.metrics and "peak_lam" not in r.metrics


def test_windows_are_measured_from_the_run_start():
    """A warm-started second run (the clock at the first run's end) takes its transient and late window from its
    own start (issue 9, item 9): its rms_z1 is the trapezoid rms of its own recorded z_1 over [t_0 + T_tr, t_0 + T]."""
    from torch_adaptive.design._examples import build_example

    loop = build_example("example2")
    simulate(loop, 0.2, 2e-3, path="fused", record_every=None)
    second = simulate(loop, 0.2, 2e-3, path="fused", transient=0.1, record_every=2e-3, record=("z1",))
    assert second.t[0].item() == pytest.approx(0.2)
    z1 = second.series["z1"][:, 0].numpy()
    late = z1[50:]  # t_k - t_0 >= 0.1
    expected = math.sqrt(2e-3 * (np.sum(late**2) - 0.5 * (late[0] ** 2 + late[-1] ** 2)) / 0.1)
    assert second.metrics["rms_z1"].item() == pytest.approx(expected, rel=1e-12)
    assert second.metrics["rms_z1"].item() != pytest.approx(math.sqrt(np.mean(z1**2)), rel=1e-3)


def test_metrics_are_per_plant():
    """A batch of two decay rates: each row equals its own closed form (no mixing across plants)."""
    rate = torch.tensor([-1.0, -3.0], dtype=torch.float64)
    r = simulate(SignalSystem(lambda t, y, k: same(y), rate=rate, batch=2, dt=DT), T, DT)
    for i, a in enumerate((-1.0, -3.0)):
        yk = rk4_factor(a * DT) ** np.arange(K + 1)
        assert r.metrics["iae_z1"][i].item() == pytest.approx(trapezoid(yk), rel=1e-12)
        assert r.metrics["z1_final"][i].item() == pytest.approx(yk[-1], rel=1e-12)
