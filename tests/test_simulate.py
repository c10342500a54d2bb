"""The batched fixed-step simulator (spec §7): accuracy against scipy, batching, divergence isolation,
the two integration paths, recording and committing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import linear_dde, rk4_factor
from scipy.integrate import solve_ivp

from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.systems._delays import ConstantDelay

F64 = torch.float64


class VanDerPol(torch.nn.Module):
    """x'' - mu (1 - x^2) x' + x = 0 as a delay system that ignores its delayed input (test protocol)."""

    def __init__(self, mu, x0):
        super().__init__()
        self.mu = torch.tensor(mu, dtype=F64)
        self.batch, self.history = len(mu), 0.0
        self.delay = ConstantDelay(0.5, self.batch)
        self.x = torch.tensor(x0, dtype=F64)

    def pack(self):
        return self.x.clone()

    def commit(self, state):
        self.x = state.clone()

    def evaluate(self, t, s, u_delayed, feature_major=False):
        sb = s.t() if feature_major else s  # (B, 2)
        x, v = sb[:, 0], sb[:, 1]
        d = torch.stack([v, self.mu * (1 - x**2) * v - x], 1)
        return (d.t() if feature_major else d), {"u": x, "y": x, "x": sb}

    def pushed_signal(self, signals):
        return signals["u"]


MU = [0.5, 1.0, 2.0]
X0 = [[2.0, 0.0], [1.0, -1.0], [0.5, 0.5]]
T_VDP = 4.0


@pytest.fixture(scope="module")
def vdp_reference():
    """DOP853 at rtol = atol = 1e-12, dense output (error ~1e-12, far below the RK4 error under test)."""
    return [solve_ivp(lambda t, y, m=m: [y[1], m * (1 - y[0] ** 2) * y[1] - y[0]], (0, T_VDP), X0[i],
                      method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True) for i, m in enumerate(MU)]


def vdp_error(ref, method, dt, path="fused"):
    r = simulate(VanDerPol(MU, X0), T_VDP, dt, method=method, record_every=10 * dt, record=("x",), path=path)
    tt, x = r.t.numpy(), r.series["x"].numpy()
    return max(np.abs(x[:, i, :] - ref[i].sol(tt).T).max() for i in range(len(MU)))


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_rk4_nonlinear_ode_against_solve_ivp(vdp_reference, path):
    """RK4 at dt = 2e-3 on Van der Pol (mu = 0.5, 1, 2): max error 5.2e-11 measured; bound 1e-10."""
    assert vdp_error(vdp_reference, "rk4", 2e-3, path) < 1e-10


@pytest.mark.parametrize("method,order,dts", [("rk4", 4, (8e-3, 4e-3)), ("midpoint", 2, (4e-3, 2e-3)),
                                              ("euler", 1, (4e-3, 2e-3))])
def test_solver_orders(vdp_reference, method, order, dts):
    """Halving dt divides the error by 2^order (within +-0.3 in the exponent): the tableaux are right."""
    e1, e2 = (vdp_error(vdp_reference, method, dt) for dt in dts)
    assert abs(math.log2(e1 / e2) - order) < 0.3, (e1, e2)


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_no_delay_linear_system_against_solve_ivp(path):
    """LinearDDE with b = 0 (no delay effect), a per plant: y = exp(a t). solve_ivp rtol 1e-12 and the
    closed form agree; RK4's relative error T |a|^5 dt^4 / 120 = 1.3e-11 for a = -2 at dt = 2e-3
    (8e-9 at dt = 0.01, which this test rejects): rtol 1e-10."""
    a = torch.tensor([-0.7, 0.4, -2.0], dtype=F64)
    r = simulate(linear_dde(a=a, b=0.0, delay=0.3, history=1.0, batch=3), 3.0, 2e-3, record_every=0.01, path=path)
    tt = r.t.numpy()
    for i in range(3):
        ai = a[i].item()
        ref = solve_ivp(lambda t, y, ai=ai: ai * y, (0, 3.0), [1.0], method="DOP853", rtol=1e-12, atol=1e-14,
                        t_eval=tt).y[0]
        assert np.allclose(ref, np.exp(ai * tt), rtol=1e-11, atol=0)
        assert np.allclose(r.series["y"][:, i].numpy(), ref, rtol=1e-10, atol=0)


@pytest.mark.parametrize("path", [
    "fused", "auto", "torchdiffeq",
])
def test_plain_protocol_system_on_every_path(path):
    """simulate() integrates 'anything with the same five members' (its docstring): the library's own
    LinearDDE, y' = -y(t - 1), y = 1 before 0, gives 1 - t on [0, 1] exactly (history constant)."""
    from torch_adaptive.systems._dde import LinearDDE

    r = simulate(LinearDDE(a=0.0, b=-1.0, delay=1.0, history=1.0), 1.0, 0.01, record_every=0.01, path=path)
    assert np.allclose(r.series["y"][:, 0].numpy(), 1 - r.t.numpy(), rtol=0, atol=1e-13)


# ------------------------------------------------------------------------------------------------ batching
def test_batched_equals_looped_example2():
    """64 Example 2 plants with k_r1, k_r2, x(0), C_1 drawn per plant: plants 0, 17, 63 equal their
    solo runs to 1e-12 (no batch reduction mixes plants; only rounding of vectorised kernels may differ)."""
    B = 64
    gen = torch.Generator().manual_seed(7)

    def draw(lo, hi):
        return lo + (hi - lo) * torch.rand(B, generator=gen, dtype=F64)

    params = dict(kr1=0.428 * draw(0.8, 1.2), kr2=0.454 * draw(0.8, 1.2), x0_1=draw(1.0, 4.0), x0_2=draw(2.0, 6.0),
                  C_1=draw(3.0, 10.0))
    batch = simulate(build_example("example2", batch=B, overrides=params), 0.5, 2e-3, record_every=0.05)
    assert batch.series["y"].shape == (11, B)
    for i in (0, 17, 63):
        solo = simulate(build_example("example2", overrides={k: v[i].item() for k, v in params.items()}), 0.5, 2e-3,
                        record_every=0.05)
        for name in ("y", "u", "v", "zeta", "lambda", "x_hat"):
            assert torch.allclose(batch.series[name][:, i], solo.series[name][:, 0], rtol=1e-12, atol=1e-12), name
        assert torch.allclose(batch.final_state[i], solo.final_state[0], rtol=1e-12, atol=1e-12)
        for key, val in batch.metrics.items():
            assert torch.allclose(val[i], solo.metrics[key][0], rtol=1e-12, atol=1e-12, equal_nan=True), key
    # the draws matter: plants differ from each other
    assert (batch.series["y"][-1] - batch.series["y"][-1, 0]).abs().max() > 1e-2


# ------------------------------------------------------------------------------------------------ divergence
def test_divergence_isolation_linear():
    """Plant 1 (y' = 50 y) diverges; it is flagged at the first grid point with |y| > 1e6 and frozen.

    With b = 0 the RK4 iterate is y_k = R^k, R = 1 + z + z^2/2 + z^3/6 + z^4/24, z = 50 dt: so
    t_div = dt * min{k : R^k > 1e6}, the frozen state is R^(k-1), and its metrics stop at k - 1
    (trapezoid of u^2 = y^2 over 0..k-1, TV = R^(k-1) - 1). The neighbours (with delays) are
    bit-identical to a run where plant 1 is replaced by a stable one.
    """
    dt = 0.01
    a = torch.tensor([-1.0, 50.0, -2.0], dtype=F64)
    b = torch.tensor([-0.5, 0.0, -1.0], dtype=F64)
    r = simulate(linear_dde(a=a, b=b, delay=0.3, batch=3), 1.0, dt, record_every=dt)
    a_ok = a.clone()
    a_ok[1] = -3.0
    r_ok = simulate(linear_dde(a=a_ok, b=b, delay=0.3, batch=3), 1.0, dt, record_every=dt)
    R = rk4_factor(50 * dt)
    k_div = next(k for k in range(1, 100) if R**k > 1e6)
    assert r.bounded.tolist() == [True, False, True]
    assert r.t_div[1].item() == pytest.approx(k_div * dt, abs=1e-12)
    assert math.isnan(r.t_div[0].item()) and math.isnan(r.t_div[2].item())
    frozen = r.final_state[1, 0].item()
    assert math.isfinite(frozen) and abs(frozen) <= 1e6
    assert frozen == pytest.approx(R ** (k_div - 1), rel=1e-12)
    assert torch.equal(r.series["y"][k_div - 1:, 1], torch.full_like(r.series["y"][k_div - 1:, 1], frozen))
    y_hand = R ** np.arange(k_div)
    assert r.metrics["int_u2"][1].item() == pytest.approx(np.trapezoid(y_hand**2, dx=dt), rel=1e-12)
    assert r.metrics["tv_u"][1].item() == pytest.approx(y_hand[-1] - 1, rel=1e-12)
    for i in (0, 2):
        assert torch.equal(r.series["y"][:, i], r_ok.series["y"][:, i])
        assert torch.equal(r.final_state[i], r_ok.final_state[i])
        for key in r.metrics:
            assert torch.equal(r.metrics[key][i].isnan(), r_ok.metrics[key][i].isnan()), key
            assert torch.equal(r.metrics[key][i].nan_to_num(), r_ok.metrics[key][i].nan_to_num()), key


def test_divergence_isolation_example2():
    """An Example 2 plant with k_r1 = -5 (x_2' ~ +5 x_2^2: finite-time blow-up) in a batch of 3.

    It is flagged (bounded False, t_div set), frozen at a finite state <= 1e6, and plants 0 and 2
    are bit-identical (series, final state, metrics) to the batch in which plant 1 is nominal.
    build_example refuses a negative rate constant, so the fault is injected into the built plant.
    """
    kr = torch.tensor([0.428, -5.0, 0.5], dtype=F64)
    kr_ok = torch.tensor([0.428, 0.428, 0.5], dtype=F64)

    def run(k):
        loop = build_example("example2", batch=3, overrides={"kr1": kr_ok})
        loop.plant.kr1 = k.clone()  # the fault: an unphysical plant behind the validation
        return simulate(loop, 0.2, 2e-3, record_every=2e-3)

    r, r_ok = run(kr), run(kr_ok)
    assert r.bounded.tolist() == [True, False, True]
    assert r_ok.bounded.all()
    t_div = r.t_div[1].item()
    assert 0 < t_div < 0.2
    k = round(t_div / 2e-3)
    assert torch.isfinite(r.final_state[1]).all() and r.final_state[1].abs().max() <= 1e6
    # frozen: the recorded plant state stays at the last finite one from t_div - dt on
    x = r.series["x"][:, 1]
    assert torch.equal(x[k - 1:], x[k - 1].expand_as(x[k - 1:]))
    assert torch.equal(r.final_state[1, :2], x[k - 1])
    assert r.metrics["bounded"][1].item() == 0.0 and r.metrics["t_div"][1].item() == t_div
    for i in (0, 2):
        for name, series in r.series.items():
            assert torch.equal(series[:, i], r_ok.series[name][:, i]), name
        assert torch.equal(r.final_state[i], r_ok.final_state[i])
        for key in r.metrics:
            assert torch.equal(r.metrics[key][i].nan_to_num(), r_ok.metrics[key][i].nan_to_num()), key


def test_divergence_bound_is_configurable():
    r = simulate(linear_dde(a=1.0, b=0.0, delay=0.3), 3.0, 0.01, divergence_bound=10.0)
    assert not r.bounded.item()
    assert r.t_div.item() == pytest.approx(math.ceil(math.log(10.0) / math.log(rk4_factor(0.01)) - 1e-9) * 0.01,
                                           abs=1e-12)


# ------------------------------------------------------------------------------------------------ paths
@pytest.mark.parametrize("example,overrides,t_end,dt", [
    ("example2", {"x0_1": 0.3, "x0_2": 0.3}, 0.3, 2e-3),  # low start: u > 0 from t = 0 (nominal: u = 0 for 0.35 min)
    ("chain3", {}, 0.1, 1e-3),
])
def test_fused_equals_torchdiffeq(example, overrides, t_end, dt):
    """The fused loop and torchdiffeq's fixed-grid rk4 (3/8 rule, queue pushed in callback_step) agree
    to 1e-12 in float64 on every recorded signal and the final state."""
    runs = {p: simulate(build_example(example, overrides=overrides), t_end, dt, record_every=dt, path=p)
            for p in ("fused", "torchdiffeq")}
    a, b = runs["fused"], runs["torchdiffeq"]
    for name in a.series:
        assert torch.allclose(a.series[name], b.series[name], rtol=1e-12, atol=1e-12), name
    assert torch.allclose(a.final_state, b.final_state, rtol=1e-12, atol=1e-12)
    for key in a.metrics:
        assert torch.allclose(a.metrics[key], b.metrics[key], rtol=1e-12, atol=1e-12, equal_nan=True), key
    k_tau = round(build_example(example).delay.max_delay / dt)
    assert a.series["u"][:-k_tau].abs().max() > 1.0  # the delayed input read over the run is nonzero


# ------------------------------------------------------------------------------------------------ recording
def test_recording_grid_and_shapes():
    """record_every = 3 dt on 10 steps records t = 0, 0.03, 0.06, 0.09 and the end point 0.1."""
    r = simulate(build_example("example2", batch=2), 0.02, 2e-3, record_every=6e-3)
    assert r.t.tolist() == pytest.approx([0.0, 0.006, 0.012, 0.018, 0.02], abs=1e-15)
    assert r.series["y"].shape == (5, 2)
    assert r.series["x_hat"].shape == (5, 2, 2)
    assert r.final_state.shape == (2, build_example("example2").state_size)
    r = simulate(build_example("example2"), 0.02, 2e-3, record_every=None)
    assert r.t.tolist() == pytest.approx([0.0, 0.02], abs=1e-15)


def test_recorded_end_point_is_the_final_state():
    r = simulate(build_example("example2"), 0.02, 2e-3, record_every=0.01)
    assert torch.equal(r.series["x"][-1], r.final_state[:, :2])


def test_record_selects_signals():
    r = simulate(build_example("example2"), 0.01, 2e-3, record=("u", "M"))
    assert set(r.series) == {"u", "M"}


def test_commit_flag():
    """commit=True writes the final state into the modules' buffers; commit=False leaves them."""
    loop = build_example("example2")
    before = loop.pack()
    r = simulate(loop, 0.02, 2e-3, commit=False)
    assert torch.equal(loop.pack(), before)
    r = simulate(loop, 0.02, 2e-3, commit=True)
    assert torch.equal(loop.pack(), r.final_state)
    assert not torch.equal(before, r.final_state)


def test_frames():
    r = simulate(build_example("example2", batch=2), 0.02, 2e-3, record_every=0.01)
    df = r.to_frame(1)
    assert {"t", "y", "u", "x1", "x2", "xhat1", "xhat2"} <= set(df.columns)
    assert np.allclose(df["y"].to_numpy(), r.series["y"][:, 1].numpy())
    long = r.to_frame(None)
    assert len(long) == 2 * len(r.t) and set(long["plant"]) == {0, 1}
    mf = r.metrics_frame()
    assert len(mf) == 2 and mf["bounded"].dtype == bool and "rms_z1" in mf.columns
