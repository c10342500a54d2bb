"""The order-4 scheme of spec §7 ("An order-4 scheme", 2026-12-18) in the library: ``history="cubic_v"``.

Checked against independent things: the stability polynomial of RK4 (tableaux), polynomials that the cubic
history must reproduce exactly, the method-of-steps solution of y' = -y(t - 1), closed-form integrals of a
plant whose z_1 is known (quadrature states), the numpy reference implementation (tests/reference, written
from the spec alone: ``history="cubic_v"``, ``events=``), and convergence orders fitted against a finer run.
``history="linear_u"`` (the default) must be unchanged.
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
import torch

from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._events import cubic_roots, merge_events, newton_coefficients
from torch_adaptive.sim._history import read_history_v
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.sim._step import rk_step
from torch_adaptive.sim._tableau import CLASSICAL_RK4, RK38, TABLEAUX
from torch_adaptive.systems._dde import LinearDDE
from torch_adaptive.systems._delays import ConstantDelay

QUAD_KEYS = ("rms_z1", "rms_z1_late", "int_u2", "int_abs_u", "rms_obs_err_tr")
PEAK_KEYS = ("max_z1", "peak_zeta", "peak_v", "peak_lam", "peak_obs_err")  # refined by the cubic's extremum
AGREED_KEYS = QUAD_KEYS + ("tv_u", "z1_final") + PEAK_KEYS  # with the reference


def lsq_order(dts, errors) -> float:
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


def _reference():
    """The numpy reference (tests/reference/spec_reference.py) with the order-4 scheme."""
    from reference import spec_reference

    return spec_reference


def _literal_events(R) -> dict:
    """The reference's options for the literal reading of spec §7 item 2 (the library's sharp_crossings=False,
    break_at_load_step=False): t* of a crossing of v from the cubic through the step's stage values, and
    u = sat(stage v) on every stage (no branch kept)."""
    options = {"crossing": "stages"}
    parameters = inspect.signature(R.simulate_reference).parameters
    for name in ("keep_branch", "sharp_crossings", "break_at_load_step"):  # beyond the literal reading
        if name in parameters:
            options[name] = False
    return options


def _order4_events(R) -> dict:
    """The reference's options of the library's defaults: sharp crossings and the load-step break."""
    return dict(crossing="stages", sharp_crossings=True, break_at_load_step=True)


def _close(a: float, b: float, rtol: float = 1e-9) -> bool:
    return abs(a - b) <= rtol * max(abs(b), 1e-6) or (math.isnan(a) and math.isnan(b))


# ------------------------------------------------------------------------------------------ building blocks
@pytest.mark.parametrize("tableau", [RK38, CLASSICAL_RK4])
def test_tableaux_have_the_rk4_stability_polynomial(tableau):
    """y' = z y: one step multiplies y by 1 + z + z^2/2 + z^3/6 + z^4/24 for every 4-stage order-4 method."""
    z = torch.tensor([-2.5, -1.0, -0.1, 0.3], dtype=torch.float64)
    dt = torch.tensor(1.0, dtype=torch.float64)
    y0 = torch.ones(4, dtype=torch.float64)
    slopes = [z * y0]
    for index in range(1, tableau.stages):
        slopes.append(z * tableau.stage_state(index, y0, dt, slopes))
    expected = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    assert torch.allclose(tableau.combine(y0, dt, slopes), expected, rtol=0, atol=1e-15)
    assert tableau.order == 4 and abs(sum(tableau.b) - 1) < 1e-15
    for c, row in zip(tableau.c[1:], tableau.a):
        assert abs(sum(row) - c) < 1e-15  # row sums = abscissae


def test_the_3_8_tableau_is_torchdiffeqs_rk4_up_to_rounding():
    """The data tableau reproduces the hand-written 3/8 step that linear_u keeps (torchdiffeq's arithmetic)."""
    gen = torch.Generator().manual_seed(1)
    y0 = torch.randn(5, 3, generator=gen, dtype=torch.float64)

    def f(t, y):
        return torch.sin(3 * y) * (1 + t) - y**2

    t0, t1 = torch.tensor(0.2, dtype=torch.float64), torch.tensor(0.45, dtype=torch.float64)
    k1 = f(t0, y0)
    expected = rk_step(f, "rk4", t0, t1, y0, k1)
    slopes = [k1]
    for index in range(1, 4):
        t = t1 if RK38.c[index] == 1.0 else t0 + (t1 - t0) * RK38.c[index]
        slopes.append(f(t, RK38.stage_state(index, y0, t1 - t0, slopes)))
    assert torch.allclose(RK38.combine(y0, t1 - t0, slopes), expected, rtol=0, atol=1e-14)
    assert set(TABLEAUX) >= {"rk4", "euler", "midpoint"}


def _queue(values, capacity=16):
    """(1, L) ring buffer holding ``values`` at grid indices 0..len-1."""
    samples = torch.zeros(1, capacity, dtype=torch.float64)
    for i, v in enumerate(values):
        samples[0, i % capacity] = v
    return samples, torch.tensor(len(values)), torch.zeros(1, dtype=torch.float64), torch.arange(1)


def test_cubic_history_reproduces_cubics_and_respects_s0():
    """vtilde is exact on cubics (any stencil), of degree m - 1 with m < 4 nodes, u_pre on the side s < 0,
    saturated after the read, and v_k (pending) is used only when given."""
    dt = 0.1

    def p(s):
        return 1.0 - 2.0 * s + 3.0 * s**2 - 5.0 * s**3

    samples, count, history, rows = _queue([p(k * dt) for k in range(10)])
    right = torch.tensor([True])
    for s in (0.0, 0.03, 0.17, 0.55, 0.8, 0.9):  # the last reach the four newest nodes (shifted stencil)
        value = read_history_v(samples, count, history, rows, dt, torch.tensor([s], dtype=torch.float64), None,
                               right)
        assert abs(float(value) - p(s)) < 1e-12, s
    # s = 0.87 with v_10 pending: the stencil may use node 10
    pending = torch.tensor([p(1.0)], dtype=torch.float64)
    value = read_history_v(samples, count, history, rows, dt, torch.tensor([0.97], dtype=torch.float64), pending,
                           right)
    assert abs(float(value) - p(0.97)) < 1e-12
    # two nodes only (v_0, v_1): the line through them; the left side of s = 0 reads u_pre = history
    samples2, count2, _, _ = _queue([p(0.0), p(dt)])
    line = p(0.0) + (p(dt) - p(0.0)) * 0.5
    value = read_history_v(samples2, count2, torch.tensor([7.0], dtype=torch.float64), rows, dt,
                           torch.tensor([0.05], dtype=torch.float64), None, right)
    assert abs(float(value) - line) < 1e-14
    left = read_history_v(samples2, count2, torch.tensor([7.0], dtype=torch.float64), rows, dt,
                          torch.tensor([0.05], dtype=torch.float64), None, torch.tensor([False]))
    assert float(left) == 7.0
    clipped = read_history_v(samples, count, history, rows, dt, torch.tensor([0.55], dtype=torch.float64), None,
                             right, lambda v: torch.clamp(v, min=0.0))
    assert float(clipped) == 0.0 and p(0.55) < -0.02  # saturation after the read, of the interpolant


def test_cubic_roots_and_event_merging():
    """Roots of known cubics (w - 0.3)(w - 1.1)(w - 2.6) = level inside brackets; events sorted and merged."""
    roots = torch.tensor([0.3, 1.1, 2.6], dtype=torch.float64)
    values = [float(torch.prod(w - roots)) for w in (0.0, 1.0, 2.0, 3.0)]
    c = newton_coefficients(*[torch.tensor([v], dtype=torch.float64) for v in values], 4)
    found = cubic_roots(c, torch.tensor([0.0], dtype=torch.float64), torch.tensor([3.0], dtype=torch.float64),
                        torch.tensor([0.0], dtype=torch.float64))
    assert np.allclose([float(r) for r in found], [0.3, 1.1, 2.6], atol=1e-12)
    none = cubic_roots(c, torch.tensor([1.2], dtype=torch.float64), torch.tensor([2.5], dtype=torch.float64),
                       torch.tensor([0.0], dtype=torch.float64))
    assert all(math.isnan(float(r)) for r in none)
    nan = float("nan")
    merged = merge_events(torch.tensor([[0.5, nan, 0.2, 0.2 + 1e-13, 1.0, 0.0]], dtype=torch.float64),
                          torch.tensor(0.0, dtype=torch.float64), torch.tensor(1.0, dtype=torch.float64), 1.0)
    assert merged[0, :2].tolist() == [0.2, 0.5] and bool(torch.isnan(merged[0, 2:]).all())


# ------------------------------------------------------------------------------------ analytic systems
def _dde_exact(t):
    """y' = -y(t - 1), y = 1 for t <= 0 (method of steps): 1 - t, (t - 1)(t - 3)/2, then a cubic."""
    seg3 = -0.5 - ((t**3 / 3 - 3 * t**2 + 8 * t) - (8 / 3 - 12 + 16)) / 2
    return np.where(t <= 1, 1 - t, np.where(t <= 2, (t - 1) * (t - 3) / 2, seg3))


def _dde_int_y2(T):
    """int_0^T y^2 dt of :func:`_dde_exact` (numpy polynomials, exact)."""
    pieces = [(np.polynomial.Polynomial([1, -1]), 0, 1), (np.polynomial.Polynomial([1.5, -2, 0.5]), 1, 2),
              (np.polynomial.Polynomial([-0.5 + (8 / 3 - 12 + 16) / 2, -4, 1.5, -1 / 6]), 2, 3)]
    total = 0.0
    for poly, a, b in pieces:
        q = (poly**2).integ()
        total += q(min(b, T)) - q(a) if T > a else 0.0
    return total


def test_dde_method_of_steps_both_paths():
    """y' = -y(t - 1): cubic_v tracks the method-of-steps solution 40x closer than linear_u at dt = 0.1
    (2.1e-5 vs 8.3e-4: the solution is piecewise polynomial, the cubic history exact away from the
    breakpoints t = 1, 2, where y'' jumps: order 3 in y there); int y^2 by the quadrature state converges with
    order ~4; fused = torchdiffeq."""
    errors, quad_errors = {}, []
    for dt in (0.1, 0.05):
        runs = {}
        for path in ("fused", "torchdiffeq"):
            for history in ("linear_u", "cubic_v"):
                r = simulate(LinearDDE(a=0.0, b=-1.0, delay=1.0, history=1.0), 3.0, dt, path=path, history=history,
                             record_every=0.1, record=("y",))
                runs[path, history] = r
        for history in ("linear_u", "cubic_v"):
            a, b = runs["fused", history], runs["torchdiffeq", history]
            assert torch.allclose(a.series["y"], b.series["y"], rtol=0, atol=1e-12)
            assert abs(float(a.metrics["int_u2"][0] - b.metrics["int_u2"][0])) < 1e-12
        r = runs["fused", "cubic_v"]
        errors[dt] = {h: float(np.abs(runs["fused", h].series["y"][:, 0].numpy() - _dde_exact(r.t.numpy())).max())
                      for h in ("linear_u", "cubic_v")}
        quad_errors.append(abs(float(r.metrics["int_u2"][0]) - _dde_int_y2(3.0)))
    assert errors[0.1]["cubic_v"] < 5e-5 and errors[0.1]["linear_u"] > 5e-4
    # third order in y (ratio 8.0): the solution's breakpoint at t = 1 (y'' jumps) sits inside history stencils
    assert errors[0.05]["cubic_v"] < errors[0.1]["cubic_v"] / 7
    assert quad_errors[0] < 1e-5 and lsq_order((0.1, 0.05), quad_errors) > 3.5


class KnownSignals(torch.nn.Module):
    """A delay system whose z_1 is known: y' = cos t, y(0) = 0, so z_1 = u = v = y = sin t, obs_err = |y|."""

    def __init__(self) -> None:
        super().__init__()
        self.batch, self.history = 1, 0.0
        self.delay = ConstantDelay(0.5, 1)
        self.y = torch.zeros(1, 1, dtype=torch.float64)

    def pack(self):
        return self.y.clone()

    def commit(self, state):
        self.y = state.clone()

    def evaluate(self, t, state, u_delayed):
        y = state[:, 0]
        signals = {"z1": y, "u": y, "v": y, "obs_err": y.abs()}
        return torch.cos(t).expand(1)[:, None], signals

    def pushed_signal(self, signals):
        return signals["u"]


def test_quadrature_states_against_closed_forms():
    """rms_z1 over [T_tr, T], rms_z1_late over [0.75 T, T], int u^2, int |u| and rms_obs_err_tr of sin t
    (closed forms) by the quadrature states, tv_u with the extremum correction at t = pi/2, and the grid
    maxima max_z1, peak_v, peak_obs_err (1 at pi/2, between grid points) refined by the cubic's extremum:
    order >= 3.5 (the trapezoid of linear_u: ~2; its grid TV and maxima miss the peak by an amount that
    depends on the grid's alignment)."""
    T, T_tr = 4.0, 1.0

    def sq(a, b):  # int_a^b sin^2
        return (b - a) / 2 - (math.sin(2 * b) - math.sin(2 * a)) / 4

    exact = {"rms_z1": math.sqrt(sq(T_tr, T) / (T - T_tr)), "rms_z1_late": math.sqrt(sq(3.0, T) / 1.0),
             "int_u2": sq(0.0, T), "int_abs_u": 2 + (1 - math.cos(T - math.pi)),  # |sin| on [0, pi], [pi, 4]
             "rms_obs_err_tr": math.sqrt(sq(T_tr, T) / (T - T_tr)),
             "tv_u": 2 - math.sin(T),  # up to 1 at pi/2 (no grid point), down to sin 4
             "max_z1": 1.0, "peak_v": 1.0, "peak_obs_err": 1.0}  # max |sin| at pi/2: refined by the cubic
    dts = (0.1, 0.05, 0.025)
    errors = {h: {k: [] for k in exact} for h in ("cubic_v", "linear_u")}
    for history in errors:
        for dt in dts:
            m = simulate(KnownSignals(), T, dt, path="fused", history=history, transient=T_tr).metrics
            for key, value in exact.items():
                errors[history][key].append(abs(float(m[key][0]) - value))
    for key in exact:
        if key == "int_abs_u":  # |u| kinks at u = 0 (t = pi, inside a step): lower order, stated in spec §7
            assert errors["cubic_v"][key][-1] < 1e-3
            continue
        assert errors["cubic_v"][key][1] < (1e-6 if key in QUAD_KEYS else 1e-5), (key, errors["cubic_v"][key])
        assert lsq_order(dts, errors["cubic_v"][key]) > 3.5, (key, errors["cubic_v"][key])
        if key in ("tv_u",) + PEAK_KEYS:  # the plain grid TV and maxima: errors set by the grid's alignment
            assert errors["linear_u"][key][1] > 100 * errors["cubic_v"][key][1]
            continue
        order = lsq_order(dts, errors["linear_u"][key])
        assert order > 1.7 and order < 2.5, key
    with pytest.raises(ValueError, match="dt"):  # T_tr = 1.0 is no grid point of dt = 0.3
        simulate(KnownSignals(), 3.0, 0.3, path="fused", history="cubic_v", transient=1.0)


# --------------------------------------------------------------------------------- the numpy reference
def test_example2_matches_the_reference_with_and_without_events():
    """Example 2, T = 1.44 min, dt = 0.045 (tau = 4 dt): y and every metric (quadrature states, tv_u, the
    refined maxima) of the fused and torchdiffeq paths (events off) and of the fused path with events (two
    crossings of u_min = 0, the stage-cubic rule ``crossing="stages"``), both with sharp crossings (the
    default) and with the literal reading (sat of the stage v on every stage), equal the reference's (1e-12 in
    y, 1e-9 relative in the metrics; measured <= 3e-15); sharp crossings change int_u2 by ~2e-5. tau/dt is
    whole here so that the torchdiffeq path (which cannot split at t = tau, spec §7 item 1) agrees too."""
    R = _reference()
    T, T_tr, dt = 1.44, 0.72, 0.045
    int_u2 = {}
    for events, sharp, paths in ((False, False, ("fused", "torchdiffeq")), (True, False, ("fused",)),
                                 (True, True, ("fused",))):
        options = _order4_events(R) if sharp else _literal_events(R)
        ref = R.simulate_reference("example2", "proposed", T=T, dt=dt, history="cubic_v", events=events,
                                   transient=T_tr, **options)
        assert (len(ref["events"]) == 2) == events
        for path in paths:
            r = simulate(build_example("example2"), T, dt, path=path, history="cubic_v", events=events,
                         transient=T_tr, record_every=dt, record=("y",), sharp_crossings=sharp)
            assert np.abs(r.series["y"][:, 0].numpy() - ref["y"]).max() < 1e-12, (path, events)
            for key in AGREED_KEYS:
                assert _close(float(r.metrics[key][0]), ref["metrics"][key]), (path, events, key)
            if events:
                assert float(r.info["events_per_plant"][0]) == 2
                int_u2[sharp] = float(r.metrics["int_u2"][0])
    assert abs(int_u2[True] - int_u2[False]) > 1e-6


def test_batch_with_events_is_the_reference_plant_by_plant():
    """Three plants with tau = 0.18 (split at t = tau), 0.2 and 0.13 at dt = 0.04 and the load step moved to
    t_s = 0.8 min (the break: stencils never straddle t_s, a split at t_s + tau): each plant splits at its own
    events (4, 2, 4 of them: crossings of u_min, t = tau, t_s + tau), the batch pads; every plant equals its own
    single reference run under the library's defaults (sharp crossings, break), y to 1e-12 and every metric to
    1e-9 relative (measured <= 1e-14). Events off (the break on): the fused path still splits at the known
    discontinuities t = tau and t_s + tau (spec §7 item 1) and equals the reference's events-off mode plant by
    plant; torchdiffeq (one grid for the batch) cannot split, so it equals fused (1e-12) only on the plant whose
    tau/dt is whole (tau = 0.2) and differs on the other two."""
    R = _reference()
    T, T_tr, dt, taus = 1.6, 0.8, 0.04, [0.18, 0.2, 0.13]
    overrides = {"tau": np.array(taus), "t_step": np.full(3, 0.8)}
    r = simulate(build_example("example2", batch=3, overrides=overrides), T, dt, path="fused",
                 history="cubic_v", events=True, transient=T_tr, record_every=dt, record=("y",))
    assert r.info["sharp_crossings"] and r.info["break_at_load_step"]
    for b, tau in enumerate(taus):
        ref = R.simulate_reference("example2", "proposed", T=T, dt=dt, history="cubic_v", events=True,
                                   transient=T_tr, overrides={"tau": tau, "t_step": 0.8}, **_order4_events(R))
        assert float(r.info["events_per_plant"][b]) == len(ref["events"])
        assert np.abs(r.series["y"][:, b].numpy() - ref["y"]).max() < 1e-12
        for key in AGREED_KEYS:
            assert _close(float(r.metrics[key][b]), ref["metrics"][key]), (tau, key)
    assert list(r.info["events_per_plant"]) == [4, 2, 4]
    assert r.info["rhs_evaluations"] > 4 * 40  # the sub-steps of the lockstep batch are counted
    runs = [simulate(build_example("example2", batch=3, overrides=overrides), T, dt, path=path, history="cubic_v",
                     transient=T_tr, record_every=dt, record=("y",)) for path in ("fused", "torchdiffeq")]
    for b, tau in enumerate(taus):
        ref = R.simulate_reference("example2", "proposed", T=T, dt=dt, history="cubic_v", events=False,
                                   transient=T_tr, overrides={"tau": tau, "t_step": 0.8}, break_at_load_step=True)
        assert np.abs(runs[0].series["y"][:, b].numpy() - ref["y"]).max() < 1e-12, tau
        for key in AGREED_KEYS:
            assert _close(float(runs[0].metrics[key][b]), ref["metrics"][key]), (tau, key)
        gap = float((runs[0].series["y"][:, b] - runs[1].series["y"][:, b]).abs().max())
        assert (gap < 1e-12) == (tau == 0.2), (tau, gap)  # torchdiffeq: no split at t = tau, t_s + tau
    for key in AGREED_KEYS:
        a, b = runs[0].metrics[key][1], runs[1].metrics[key][1]
        assert bool((a - b).abs() < 1e-12 * b.abs().clamp(min=1.0)), key


# ------------------------------------------------------------------------------------------- orders
def _errors(example, T, T_tr, dts, dt_ref, grid, keys=("rms_z1", "rms_z1_late"), overrides=None, **kw):
    def run(dt):
        return simulate(build_example(example, overrides=overrides), T, dt, path="fused", history="cubic_v",
                        transient=T_tr, record_every=grid, record=("y",), **kw)

    ref = run(dt_ref)
    out = {key: [] for key in ("y",) + tuple(keys)}
    for dt in dts:
        r = run(dt)
        out["y"].append(float((r.series["y"] - ref.series["y"]).abs().max()))
        for key in keys:
            out[key].append(abs(float(r.metrics[key][0] / ref.metrics[key][0]) - 1))
    return out


def test_order4_on_a_short_example2_horizon():
    """Example 2, T = 1.6 min with the load step moved to t_s = 0.8 (the first crossing of u_min = 0, its
    delayed image and the load step's corner of v), events on, the defaults (sharp crossings, the load-step
    break): y and the W2 metrics converge with fitted order >= 3.5 over dt = 0.08, 0.04, 0.02 against
    dt = 0.01 (on T = 2.56 measured 3.9-4.9; with break_at_load_step=False 2.2-2.6). tv_u is small here
    (5.4e-6, 1.2e-6, 8.1e-8: fitted 3.0 on this horizon, 3.9 on T = 2.56): bounded, not fitted."""
    keys = ("rms_z1", "rms_z1_late", "int_u2", "tv_u", "max_z1", "peak_zeta")
    errors = _errors("example2", 1.6, 0.8, (0.08, 0.04, 0.02), 0.01, 0.08, keys, {"t_step": 0.8}, events=True)
    assert errors["tv_u"][1] < 2e-6 and errors["tv_u"][2] < 2e-7, errors["tv_u"]
    for key, values in errors.items():
        if key != "tv_u":
            assert lsq_order((0.08, 0.04, 0.02), values) >= 3.5, (key, values)


def test_example1_jump_at_s0_is_a_known_discontinuity():
    """Example 1 over t <= 2 s: u(0) = -10 != u_pre = 0, so u(t - tau) jumps at t = tau = 0.35 (a grid point
    of these steps; the split inside a step is checked against the reference above): y, rms_z1 over [0, 2]
    and rms_z1_late over [1.5, 2] converge with order >= 3.5 (measured 5.0-5.2 against dt = 0.00625; linear_u
    1.8, its ramp on (-dt, 0) first order)."""
    dts = (0.05, 0.025, 0.0125)
    errors = _errors("example1", 2.0, 0.0, dts, 0.00625, 0.05, events=True)
    for key, values in errors.items():
        assert lsq_order(dts, values) >= 3.5, (key, values)


# plant 5 of the seed-0 Example 1 population (sample_population(..., dt=0.0125)): |v| reaches ~1e5 in the
# first second while u sits at +-10, so inside one step v can cross both limits and the cubic through the
# stage values misclassifies the sub-steps' branch of sat (spec §7 item 2, the sharp-crossing guard)
UNRESOLVED_PLANT = {"g1": 0.2725048791787321, "b2": 5.734527208121333, "a2": 14.400016185120107,
                    "d1_amp": 0.17440196157216065, "d2_amp": 0.11635732330793697, "x0_1": 2.3851672064756304,
                    "x0_2": 1.5332883192585893, "tau": 0.4757561549775783}


def test_sharp_crossing_guard_on_an_unresolved_crossing(monkeypatch):
    """Example 1, the nominal plant and UNRESOLVED_PLANT, T = 2 s, dt = 0.05, events on, the defaults: the
    guard (a kept branch that differs from sat(v) at a stage by more than half of u_max - u_min falls back to
    plain sat) fires on both, and the library still equals the reference plant by plant (y 1e-12, every metric
    1e-9 relative; measured <= 1e-14). int_u2 of the unresolved plant is within 1e-2 of the reference's at
    dt = 0.00625 (measured 2.3e-3; without the guard 1.4e2, checked here through the library's constant)."""
    from torch_adaptive.sim import _order4

    R = _reference()
    T, T_tr, dt = 2.0, 0.5, 0.05
    overrides = {key: torch.tensor([default, UNRESOLVED_PLANT[key]], dtype=torch.float64)
                 for key, default in (("g1", 0.3), ("b2", 7.0), ("a2", 15.0), ("d1_amp", 0.2), ("d2_amp", 0.1),
                                      ("x0_1", 1.5), ("x0_2", 1.0), ("tau", 0.35))}

    def run():
        return simulate(build_example("example1", batch=2, overrides=overrides), T, dt, path="fused",
                        history="cubic_v", events=True, transient=T_tr, record_every=dt, record=("y",))

    r = run()
    fine = R.simulate_reference("example1", "proposed", T=T, dt=0.00625, history="cubic_v", events=True,
                                transient=T_tr, overrides=UNRESOLVED_PLANT, **_order4_events(R))
    for b in range(2):
        ref = R.simulate_reference("example1", "proposed", T=T, dt=dt, history="cubic_v", events=True,
                                   transient=T_tr, overrides={k: float(v[b]) for k, v in overrides.items()},
                                   **_order4_events(R))
        assert float(r.info["events_per_plant"][b]) == len(ref["events"])
        assert np.abs(r.series["y"][:, b].numpy() - ref["y"]).max() < 1e-12
        for key in AGREED_KEYS:
            assert _close(float(r.metrics[key][b]), ref["metrics"][key]), (b, key)
    error = abs(float(r.metrics["int_u2"][1]) / fine["metrics"]["int_u2"] - 1)
    assert error < 1e-2, error
    monkeypatch.setattr(_order4, "BRANCH_TOLERANCE", math.inf)  # the guard off: the wrong branch is kept
    unguarded = abs(float(run().metrics["int_u2"][1]) / fine["metrics"]["int_u2"] - 1)
    assert unguarded > 10.0, unguarded


@pytest.mark.parametrize("bound", [4.0779, 47.547])
def test_a_stopped_plant_gets_its_last_centre_refined(monkeypatch, bound):
    """Example 1, T = 2 s, dt = 0.025, with a divergence bound that the state passes at t = 0.975 (4.0779: a
    strict extremum of u at the last centre, tv_u) or 1.45 (47.547: one of the observer error, peak_obs_err):
    the plant stops there, and its last centre is refined with the stencils shifted inwards as at the end of
    a run (spec §7 item 3), as the reference does: every metric equals the reference's run under the same
    bound (1e-9 relative; without the refinement tv_u resp. peak_obs_err differ by 4e-7 resp. 3e-3), and the
    torchdiffeq path (events off) equals the fused one (1e-12)."""
    R = _reference()
    monkeypatch.setattr(R, "_DIVERGENCE_BOUND", bound)
    T, T_tr, dt = 2.0, 0.5, 0.025
    ref = R.simulate_reference("example1", "proposed", T=T, dt=dt, history="cubic_v", events=True,
                               transient=T_tr, **_order4_events(R))
    runs = {(path, events): simulate(build_example("example1"), T, dt, path=path, history="cubic_v", events=events,
                                     transient=T_tr, record_every=dt, record=("y",), divergence_bound=bound)
            for path, events in (("fused", True), ("fused", False), ("torchdiffeq", False))}
    r = runs["fused", True]
    assert not bool(r.bounded[0]) and float(r.t_div[0]) == pytest.approx(float(ref["diverged_at"]), abs=1e-12)
    for key in AGREED_KEYS:
        assert _close(float(r.metrics[key][0]), ref["metrics"][key]), key
    for key in AGREED_KEYS:
        a, b = float(runs["fused", False].metrics[key][0]), float(runs["torchdiffeq", False].metrics[key][0])
        assert abs(a - b) <= 1e-12 * max(abs(b), 1.0) or (math.isnan(a) and math.isnan(b)), key


@pytest.mark.slow  # one compile of the order-4 step: ~1-2 min on a quiet machine (11 min measured under load)
def test_compiled_equals_torchdiffeq_with_events_off():
    """path="compiled" runs the order-4 step through torch.compile (events off): y and every metric equal the
    torchdiffeq path's to 1e-12 (three plants, the load step at 0.8 min, the break on; measured 2e-16 in y,
    1e-15 in the metrics)."""
    T, T_tr, dt = 1.6, 0.8, 0.04
    overrides = {"tau": np.array([0.18, 0.2, 0.13]), "t_step": np.full(3, 0.8)}
    runs = {path: simulate(build_example("example2", batch=3, overrides=overrides), T, dt, path=path,
                           history="cubic_v", transient=T_tr, record_every=dt, record=("y",))
            for path in ("compiled", "torchdiffeq")}
    assert runs["compiled"].info["path"] == "compiled"
    assert float((runs["compiled"].series["y"] - runs["torchdiffeq"].series["y"]).abs().max()) < 1e-12
    for key in AGREED_KEYS:
        a, b = runs["compiled"].metrics[key], runs["torchdiffeq"].metrics[key]
        assert bool(((a - b).abs() < 1e-12 * b.abs().clamp(min=1.0)).all()), key


# ----------------------------------------------------------------------------- linear_u and bad input
def test_linear_u_is_the_default_and_unchanged():
    """The default is the earlier scheme, bit for bit the same as history="linear_u" (Example 2, 10 steps)."""
    a = simulate(build_example("example2"), 0.2, 0.02, path="fused", record_every=0.02)
    b = simulate(build_example("example2"), 0.2, 0.02, path="fused", record_every=0.02, history="linear_u")
    assert "history" not in a.info
    for key in a.series:
        assert torch.equal(a.series[key], b.series[key]), key
    for key in a.metrics:
        assert torch.equal(a.metrics[key], b.metrics[key]) or bool(torch.isnan(a.metrics[key]).all()), key


def test_a_committed_cubic_v_run_leaves_a_u_history_and_refuses_a_warm_start():
    """After a committed cubic_v run the stored input history is u_k = sat(v_k) at the grid points (what a
    linear_u continuation reads); a second cubic_v call from t_0 > 0 is refused (s = 0 is its known jump)."""
    loop = build_example("example2")
    r = simulate(loop, 0.24, 0.02, path="fused", history="cubic_v", record_every=0.02, record=("u", "v"))
    stored = loop.input_history[0, :10]
    assert torch.equal(stored, r.series["u"][:10, 0])
    assert bool((r.series["u"] != r.series["v"]).any())  # the run saturated (v(0) = -17.8 < u_min = 0)
    with pytest.raises(ValueError, match="history"):
        simulate(loop, 0.24, 0.02, path="fused", history="cubic_v")


@pytest.mark.parametrize("options, match", [
    (dict(history="cubic"), "history"),
    (dict(events=True), "events"),  # linear_u
    (dict(history="cubic_v", events=True, path="torchdiffeq"), "events"),
    (dict(history="cubic_v", events=True, method="midpoint"), "events"),
    (dict(history="cubic_v", events=True, path="compiled"), "path"),  # a data-dependent sub-step count
    (dict(history="cubic_v", transient=0.05), "dt"),
    (dict(sharp_crossings=True), "sharp_crossings"),  # linear_u
    (dict(break_at_load_step=False), "break_at_load_step"),  # linear_u
    (dict(history="cubic_v", sharp_crossings="yes"), "sharp_crossings"),
])
def test_bad_scheme_options_are_refused(options, match):
    with pytest.raises(ValueError, match=match):
        simulate(KnownSignals(), 0.4, 0.04, **{**dict(path="fused"), **options})
