"""The order-4 scheme of spec §7 ("An order-4 scheme", normative since 2026-12-18) in the independent numpy
reference (tests/reference/spec_reference.py, ``history="cubic_v"``), and the earlier scheme
(``history="linear_u"``, still the default) unchanged bit for bit.

Orders are least-squares slopes of log(error) against log(dt) over three steps, against a run at a 4x
finer step of the same scheme. The whole file costs about 30 s of CPU.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import spec_reference as R

ROOT = Path(__file__).resolve().parents[1]
# the last commit whose reference had only the linear_u scheme (the comparison for "bit for bit")
PINNED_COMMIT = "ff87ed9e607293147394b3bf300fb9fc365661ae"
W2_METRICS = ("rms_z1", "rms_z1_late", "int_u2", "tv_u")


def lsq_order(dts, errors) -> float:
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


def y_error(run, ref, grid):
    """max |y - y*| over the common grid points (spacing ``grid``) relative to max |y*|."""
    a = int(round(grid / (run["t"][1] - run["t"][0])))
    b = int(round(grid / (ref["t"][1] - ref["t"][0])))
    return float(np.abs(run["y"][::a] - ref["y"][::b]).max() / np.abs(ref["y"]).max())


def rel(a, b):
    return abs(a - b) / abs(b)


def identical(a, b, path=""):
    """Same keys, shapes and bytes (NaN included)."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            identical(a[key], b[key], f"{path}/{key}")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes(), path


# ------------------------------------------------------------------------------------------ linear_u


@pytest.fixture(scope="module")
def pinned_reference(tmp_path_factory):
    """tests/reference/spec_reference.py as of PINNED_COMMIT (skipped without git or that commit)."""
    try:
        text = subprocess.run(["git", "show", f"{PINNED_COMMIT}:tests/reference/spec_reference.py"], cwd=ROOT,
                              capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"git or commit {PINNED_COMMIT[:7]} not available")
    path = tmp_path_factory.mktemp("pinned") / "spec_reference_pinned.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("spec_reference_pinned", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


LINEAR_CASES = [("example2", "proposed", 0.4, 2e-3, {}), ("example1", "proposed", 0.4, 1e-3, {}),
                ("example1", "multi_nussbaum", 0.2, 1e-3, {"pre_history": "step"}),
                ("example2", "nussbaum_last_step", 0.2, 2e-3, {})]


def test_default_history_is_linear_u():
    assert R.DEFAULT_HISTORY == "linear_u"
    assert R.HISTORY_SCHEMES == ("linear_u", "cubic_v")


@pytest.mark.parametrize("example,variant,T,dt,overrides", LINEAR_CASES)
def test_linear_u_is_unchanged_bit_for_bit(pinned_reference, example, variant, T, dt, overrides):
    """Single and batched runs, default and history="linear_u", byte-identical to the pinned reference."""
    old = pinned_reference.simulate_reference(example, variant, T=T, dt=dt, overrides=overrides)
    identical(R.simulate_reference(example, variant, T=T, dt=dt, overrides=overrides), old)
    identical(R.simulate_reference(example, variant, T=T, dt=dt, overrides=overrides, history="linear_u"), old)
    params = {"tau": np.array([0.18, 0.1, 0.3]) if example == "example2" else np.array([0.35, 0.3, 0.4]),
              **overrides}
    old_b = pinned_reference.simulate_reference_batch(example, variant, T=T, dt=dt, params=params, transient=0.1)
    identical(R.simulate_reference_batch(example, variant, T=T, dt=dt, params=params, transient=0.1), old_b)
    identical(R.simulate_reference_batch(example, variant, T=T, dt=dt, params=params, transient=0.1,
                                         history="linear_u"), old_b)


def test_linear_u_refuses_the_new_options():
    for option in ({"events": True}, {"tableau": "rk4"}, {"crossing": "stages"}, {"break_at_load_step": True},
                   {"sharp_crossings": False}):
        with pytest.raises(ValueError, match="cubic_v"):
            R.simulate_reference("example2", T=0.1, dt=0.01, history="linear_u", **option)
    with pytest.raises(ValueError, match="history"):
        R.simulate_reference("example2", T=0.1, dt=0.01, history="cubic")


# ------------------------------------------------------------------------------------------ grid rules


def test_windows_must_be_grid_points():
    """Spec §7 item 3: T_tr/dt and 0.75 T/dt whole, else an error naming dt."""
    with pytest.raises(ValueError, match=r"dt = 0\.08: T_tr = 1"):
        R.simulate_reference("example2", T=3.2, dt=0.08, history="cubic_v", transient=1.0)
    with pytest.raises(ValueError, match=r"dt = 0\.08: 0\.75 T = 3"):
        R.simulate_reference_batch("example2", T=4.0, dt=0.08, history="cubic_v", transient=1.6)
    R.simulate_reference("example2", T=0.32, dt=0.08, history="cubic_v", transient=0.08)  # whole: runs


# ------------------------------------------------------------------------------------------ orders


DTS2 = (0.04, 0.02, 0.01)


def _example2_orders(overrides):
    """Fitted orders (y and the W2 metrics) and the errors at dt = 0.01 on Example 2 (proposed) over T = 3.2
    min, which holds two crossings of u_min = 0 and their delayed images; reference dt = 0.0025."""
    kw = dict(T=3.2, overrides=overrides, history="cubic_v", transient=1.6)
    ref = R.simulate_reference("example2", dt=0.0025, **kw)
    runs = [R.simulate_reference("example2", dt=dt, **kw) for dt in DTS2]
    assert all(len(r["events"]) >= 2 for r in runs)  # the crossings were split
    errors = {"y": [y_error(r, ref, 0.04) for r in runs]}
    for key in W2_METRICS:
        errors[key] = [max(rel(r["metrics"][key], ref["metrics"][key]), 1e-15) for r in runs]
    return {key: lsq_order(DTS2, e) for key, e in errors.items()}, {key: e[-1] for key, e in errors.items()}


@settings(max_examples=3, derandomize=True, deadline=None)
@given(tau=st.floats(0.1, 0.27))
def test_order4_on_a_short_example2_horizon(tau):
    """The nominal plant with any delay tau in [0.1, 0.27] (the population's range): y and the W2 metrics
    converge with fitted order >= 3.5 over dt = 0.04, 0.02, 0.01 (measured 3.96-4.23)."""
    orders, _ = _example2_orders({"tau": tau})
    for key, order in orders.items():
        assert order >= 3.5, (key, orders)


def test_perturbed_example2_plant_y_order4_metrics_small():
    """A perturbed plant (k_r1, k_r2 scaled, x_0 = 0.6 nominal, tau = 0.27): y is order 4 (measured 4.1), but
    the metrics carry a third-order term (measured int_u2 order 1.8 over these steps and ~3 below them,
    rms_z1_late 2.6): v is only C^1 at a crossing (v'' jumps), and the cubic history stencils that straddle
    it interpolate with O(dt^2) error where the delayed input reads them (the spec's scheme has no
    one-sided stencils at crossings). The errors stay below the spec's 1e-6 at dt = 0.01."""
    orders, last = _example2_orders({"tau": 0.27, "kr1": 0.428 * 0.8, "kr2": 0.454 / 0.8, "x0_1": 3.10 * 0.6})
    assert orders["y"] >= 3.5
    assert max(last.values()) < 1e-6


DTS1 = (0.05, 0.025, 0.0125)


@pytest.mark.parametrize("tau", [0.35, 0.33])
def test_example1_jump_at_s0_is_known(tau):
    """Example 1 over t <= 1 s: u(0) = -10 != u_pre = 0, so u(t - tau) jumps at t = tau. The order-4 scheme
    reads u_pre on one side and the one-sided cubic on the other (a step is split at t = tau when
    tau/dt is not whole, tau = 0.33): fitted order >= 3.5 in y (measured 5.0); the linear ramp of
    linear_u on (-dt, 0) is first order (measured 1.5 over these steps, tending to 1)."""
    ov = {"tau": tau}
    ref = R.simulate_reference("example1", T=1.0, dt=0.003125, overrides=ov, history="cubic_v", transient=0.0)
    runs = [R.simulate_reference("example1", T=1.0, dt=dt, overrides=ov, history="cubic_v", transient=0.0)
            for dt in DTS1]
    assert lsq_order(DTS1, [y_error(r, ref, 0.05) for r in runs]) >= 3.5
    if not math.isclose(tau / 0.0125, round(tau / 0.0125)):
        assert any(abs(e - tau) < 1e-12 for e in runs[-1]["events"])  # the split at t - tau = 0
    ref_lin = R.simulate_reference("example1", T=1.0, dt=0.003125, overrides=ov)
    lin = [y_error(R.simulate_reference("example1", T=1.0, dt=dt, overrides=ov), ref_lin, 0.05) for dt in DTS1]
    assert lsq_order(DTS1, lin) < 1.8


# ------------------------------------------------------------------------------------------ quadrature


def test_quadrature_states_against_a_closed_form_plant():
    """Example 2 with the plant cut from the input and linear (F_i = F_1 = k_r2 = 0, no load step): y(t) =
    x_0 e^{-a t}, a = F_2/V_2, so z_1 = y - y_r and its integrals are known. The quadrature states (spec §7
    item 3) meet them to < 1e-7 at dt = 0.05 (measured 3e-8) and converge with order 4; the trapezoid of linear_u is
    second order."""
    ov = {"Fi": 0.0, "F1": 0.0, "kr2": 0.0, "d1_step": 0.0}
    x0, a, yr, T, T_tr = 3.10, 10.0 / 25.0, 1.15, 2.0, 0.5

    def integral(t0, t1):  # int (x0 e^{-a t} - yr)^2 dt
        F = lambda t: (-x0 * x0 * math.exp(-2 * a * t) / (2 * a) + 2 * yr * x0 * math.exp(-a * t) / a  # noqa: E731
                       + yr * yr * t)
        return F(t1) - F(t0)

    exact = {"rms_z1": math.sqrt(integral(T_tr, T) / (T - T_tr)),
             "rms_z1_late": math.sqrt(integral(0.75 * T, T) / (0.25 * T))}
    errs, errs_lin = {k: [] for k in exact}, {k: [] for k in exact}
    for dt in (0.1, 0.05, 0.025):
        m = R.simulate_reference_batch("example2", T=T, dt=dt, params=ov, transient=T_tr, history="cubic_v")
        m_lin = R.simulate_reference_batch("example2", T=T, dt=dt, params=ov, transient=T_tr)
        for key, value in exact.items():
            errs[key].append(rel(float(m["metrics"][key][0]), value))
            errs_lin[key].append(rel(float(m_lin["metrics"][key][0]), value))
        assert float(m["metrics"]["z1_final"][0]) == pytest.approx(x0 * math.exp(-a * T) - yr, abs=1e-7)
    for key in exact:
        assert errs[key][1] < 1e-7, (key, errs[key])
        assert lsq_order((0.1, 0.05, 0.025), errs[key]) > 3.5, (key, errs[key])
        order = lsq_order((0.1, 0.05, 0.025), errs_lin[key])
        assert order > 1.7 and order < 2.5, (key, errs_lin[key])


def _feed(fun, dt, T, T_tr, u_min, u_max, tableau="rk38"):
    """Drive the metrics machinery with known signals: grid samples at t_k, quadrature increments from
    the stage values at t_k + c_i dt, as the simulators do."""
    n = int(round(T / dt))
    k_tr, k_late = R._window_steps(T, dt, T_tr, n)
    met = R._Order4Metrics(1, dt, k_tr, k_late, observer=True, second_gain=False, has_lambda_signal=True,
                           u_min=u_min, u_max=u_max)
    one = np.ones(1, dtype=bool)
    for k in range(n + 1):
        t = k * dt
        s = fun(t)
        met.update(k, {key: np.array([s[key]]) for key in ("z1", "u", "v", "zeta", "lambda", "nussbaum")},
                   np.array([s["obs"]]), one, final=k == n)
        if k == n:
            break
        fs = []
        for c in R._C[tableau]:
            g = fun(t + c * dt)
            fs.append(np.array([g["z1"] ** 2 * (k >= k_tr), g["z1"] ** 2 * (k >= k_late), g["u"] ** 2, abs(g["u"]),
                                g["obs"] ** 2 * (k >= k_tr)]))
        met.add_quadrature(R._combine(tableau, 0.0, dt, fs).reshape(1, -1), one)
    return {key: float(v[0]) for key, v in met.result(np.array([math.nan])).items()}


def _signals(t):
    v = 0.8 * math.sin(3 * t) + 0.1  # never saturated in [-1, 1]
    return {"z1": 0.3 + 0.5 * math.sin(2 * t), "v": v, "u": v, "zeta": math.cos(1.3 * t),
            "lambda": t * math.exp(-t / 1.234), "nussbaum": 1.0, "obs": 2.0 + math.sin(t)}


def test_quadrature_and_extremum_refinement_on_known_functions():
    """The metrics machinery on known smooth signals over T = 4 (T_tr = 1): the quadrature states (error
    < 1e-7 at dt = 0.05) and the refined maxima and TV (< 5e-5) meet their closed forms with order ~4
    (measured 4.0-5.0); the raw grid maximum (what linear_u reports) is off by far more."""
    T, T_tr = 4.0, 1.0
    i2 = lambda f, t0, t1: f(t1) - f(t0)  # noqa: E731
    Fz = lambda t: 0.09 * t - 0.15 * math.cos(2 * t) + 0.25 * (t / 2 - math.sin(4 * t) / 8)  # int z1^2  # noqa: E731
    Fu = lambda t: 0.64 * (t / 2 - math.sin(6 * t) / 12) - 0.16 / 3 * math.cos(3 * t) + 0.01 * t  # int u^2  # noqa: E731
    Fo = lambda t: 4 * t - 4 * math.cos(t) + (t / 2 - math.sin(2 * t) / 4)  # int (2 + sin t)^2  # noqa: E731
    # u = 0.8 sin 3t + 0.1 on [0, 4]: extrema at 3t = pi/2 + n pi, n = 0..3; TV from the extremal values
    ext = [0.0] + [(math.pi / 2 + n * math.pi) / 3 for n in range(4)] + [T]
    uval = [0.8 * math.sin(3 * t) + 0.1 for t in ext]
    exact = {
        "rms_z1": math.sqrt(i2(Fz, T_tr, T) / (T - T_tr)),
        "rms_z1_late": math.sqrt(i2(Fz, 0.75 * T, T) / (0.25 * T)),
        "int_u2": i2(Fu, 0, T),
        "rms_obs_err_tr": math.sqrt(i2(Fo, T_tr, T) / (T - T_tr)),
        "tv_u": sum(abs(b - a) for a, b in zip(uval[:-1], uval[1:])),
        "max_z1": 0.8,  # at t = pi/4 + n pi (inside [1, 4]: 5 pi/4)
        "peak_v": 0.9,
        "peak_zeta": 1.0,  # cos(1.3 t) = -1 at t = pi/1.3
        "peak_lam": 1.234 / math.e,  # at t = 1.234 (no grid point)
        "peak_obs_err": 3.0,  # at t = pi/2
    }
    dts = (0.1, 0.05, 0.025)
    got = [_feed(_signals, dt, T, T_tr, -1.0, 1.0) for dt in dts]
    quadrature = ("rms_z1", "rms_z1_late", "int_u2", "rms_obs_err_tr")  # measured <= 4.4e-8 at dt = 0.05
    for key, value in exact.items():
        errors = [max(rel(g[key], value), 1e-15) for g in got]
        assert errors[1] < (1e-7 if key in quadrature else 5e-5), (key, errors)  # tv_u, peak_v ~1e-5
        assert lsq_order(dts, errors) > 3.5 or errors[-1] < 1e-12, (key, errors)
    # what the refinement removes: the raw grid maximum of lambda is off by ~1e-4 at dt = 0.05
    raw = max(_signals(k * 0.05)["lambda"] for k in range(int(round(T / 0.05)) + 1))
    assert rel(raw, exact["peak_lam"]) > 100 * rel(got[1]["peak_lam"], exact["peak_lam"])


def test_tv_plateaus_at_a_limit_count_no_extremum():
    """u = sat(1.5 sin 3t) in [-1, 1] on [0, 3.6]: u goes 0 -> 1 (plateau) -> -1 -> 1 -> -1 (plateau at T),
    so TV = 7 exactly from the samples of the monotone ramps; a plateau is no extremum, so no correction."""
    T = 3.6

    def sig(t):
        v = 1.5 * math.sin(3 * t)
        return {"z1": 0.0, "v": v, "u": min(max(v, -1.0), 1.0), "zeta": 0.0, "lambda": 0.0, "nussbaum": 1.0,
                "obs": 0.0}

    assert sig(T)["u"] == -1.0
    for dt in (0.05, 0.02):
        assert _feed(sig, dt, T, 0.0, -1.0, 1.0)["tv_u"] == pytest.approx(7.0, abs=1e-12)


# ------------------------------------------------------------------------------------------ batch


def test_batch_with_events_reproduces_single_runs_plant_by_plant():
    """Four Example 2 plants with different delays (tau/dt whole, not whole, in [1.25, 1.6]) and load steps,
    events on: the batch (max_b m_b + 1 sub-steps, zero-length padding) reproduces each plant's single run
    to rounding, trajectories and metrics, with the same event count per plant."""
    params = {"tau": np.array([0.18, 0.13, 0.03, 0.25]), "kr1": np.array([0.428, 0.38, 0.47, 0.43]),
              "t_step": np.array([1.0, 1.2, 0.4, 3.0])}
    kw = dict(T=2.4, dt=0.02, history="cubic_v", transient=1.2, events=True, break_at_load_step=True)
    rb = R.simulate_reference_batch("example2", params=params, **kw)
    assert rb["split_steps"] > 0 and len(set(rb["n_events"])) > 1  # padding was exercised
    for b in range(4):
        r = R.simulate_reference("example2", overrides={k: float(v[b]) for k, v in params.items()}, **kw)
        assert len(r["events"]) == rb["n_events"][b]
        for key in ("y", "u", "v", "zeta", "lambda", "z2", "I"):
            scale = max(np.abs(r[key]).max(), 1e-3)
            assert np.abs(rb[key][:, b] - r[key]).max() / scale < 1e-12, (b, key)
        for key, value in r["metrics"].items():
            if math.isnan(value):
                assert math.isnan(rb["metrics"][key][b]), key
            else:
                assert rb["metrics"][key][b] == pytest.approx(value, rel=1e-12, abs=1e-14), (b, key)


def test_batch_reproduces_single_runs_on_example1_with_the_classical_tableau():
    params = {"tau": np.array([0.35, 0.33]), "g1": np.array([0.3, -0.28])}
    kw = dict(T=1.0, dt=0.025, history="cubic_v", transient=0.0, tableau="rk4")
    rb = R.simulate_reference_batch("example1", params=params, **kw)
    for b in range(2):
        r = R.simulate_reference("example1", overrides={k: float(v[b]) for k, v in params.items()}, **kw)
        assert len(r["events"]) == rb["n_events"][b]
        for key in ("y", "u", "v", "lambda"):
            assert np.abs(rb[key][:, b] - r[key]).max() / max(np.abs(r[key]).max(), 1e-3) < 1e-11, (b, key)


# plant 5 of the seed-0 Example 1 population: |v| reaches ~1e5 while u sits at +-10 (the sharp-crossing guard)
UNRESOLVED_PLANT = {"g1": 0.2725048791787321, "b2": 5.734527208121333, "a2": 14.400016185120107,
                    "d1_amp": 0.17440196157216065, "d2_amp": 0.11635732330793697, "x0_1": 2.3851672064756304,
                    "x0_2": 1.5332883192585893, "tau": 0.4757561549775783}


def test_sharp_crossing_guard_batch_single_and_effect(monkeypatch):
    """Example 1, the nominal plant and UNRESOLVED_PLANT, T = 2 s, dt = 0.05, the defaults (sharp crossings):
    the guard (_branch_astray: a kept branch differing from sat(v) at a stage by more than BRANCH_TOLERANCE
    (u_max - u_min) -> plain sat, no Newton step) is the same rule in the batch and the single path (equal to
    rounding, same event counts); int_u2 of the unresolved plant is within 1e-2 of the run at dt = 0.00625
    (measured 2.3e-3), and with the guard off (BRANCH_TOLERANCE = inf) off by more than 10 (measured 1.4e2)."""
    kw = dict(T=2.0, history="cubic_v", transient=0.5, events=True, crossing="stages", sharp_crossings=True,
              break_at_load_step=True)
    params = {k: np.array([v0, UNRESOLVED_PLANT[k]]) for k, v0 in (("g1", 0.3), ("b2", 7.0), ("a2", 15.0),
              ("d1_amp", 0.2), ("d2_amp", 0.1), ("x0_1", 1.5), ("x0_2", 1.0), ("tau", 0.35))}
    rb = R.simulate_reference_batch("example1", params=params, dt=0.05, **kw)
    for b in range(2):
        r = R.simulate_reference("example1", overrides={k: float(v[b]) for k, v in params.items()}, dt=0.05, **kw)
        assert len(r["events"]) == rb["n_events"][b]
        assert np.abs(rb["y"][:, b] - r["y"]).max() < 1e-12
        for key, value in r["metrics"].items():
            if not math.isnan(value):
                assert rb["metrics"][key][b] == pytest.approx(value, rel=1e-12, abs=1e-14), (b, key)
    fine = R.simulate_reference("example1", overrides=UNRESOLVED_PLANT, dt=0.00625, **kw)["metrics"]["int_u2"]
    assert rel(rb["metrics"]["int_u2"][1], fine) < 1e-2
    monkeypatch.setattr(R, "BRANCH_TOLERANCE", math.inf)
    unguarded = R.simulate_reference("example1", overrides=UNRESOLVED_PLANT, dt=0.05, **kw)["metrics"]["int_u2"]
    assert rel(unguarded, fine) > 10.0
