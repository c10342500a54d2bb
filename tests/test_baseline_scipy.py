"""The scipy baseline (torch_adaptive.benchmarks._baseline_scipy) against the library and against itself.

* its right-hand side equals ClosedLoop.evaluate at random states (both examples, saturated or not);
* at rtol 1e-10 it follows the library's fine fixed-step Example 2 run (before the load step at t = 20,
  whose discretisation rule is the library's own business);
* two solvers at tight tolerances agree on the Example 2 metrics over the full horizon (convergence).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("scipy")

from torch_adaptive import build_example, simulate  # noqa: E402
from torch_adaptive.benchmarks._baseline_scipy import Model, solve_ivp_example2, solve_plant  # noqa: E402


def _to_library(model: Model, loop, state: np.ndarray) -> torch.Tensor:
    """The baseline's state vector in the library's packed layout, (1, N)."""
    pieces = [state[model.slices[name]] for name, _ in loop.state_layout()]
    for (name, size), piece in zip(loop.state_layout(), pieces):
        assert piece.shape == (size,), name
    return torch.as_tensor(np.concatenate(pieces))[None, :]


def _random_state(model: Model, rng: np.random.Generator, lam_scale: float) -> np.ndarray:
    s = model.initial_state()
    s = s + rng.uniform(-1.0, 1.0, s.size) * 0.3
    s[model.slices["w_input_gain"]] = rng.uniform(0.2, 0.8, model.q**2)  # Hhat away from 0
    s[model.i_lam] = lam_scale * rng.uniform(-1, 1)
    s[model.i_zeta] = rng.uniform(-3, 3)
    s[model.i_I] = rng.uniform(-1, 1)
    return s


@pytest.mark.parametrize("example", ["example1", "example2"])
@pytest.mark.parametrize("lam_scale", [0.1, 50.0])  # v inside the limits / far outside (saturated)
def test_rhs_equals_library_evaluate(example, lam_scale):
    model = Model(example)
    loop = build_example(example)
    assert [(n, s) for n, s in loop.state_layout()] == model.layout
    rng = np.random.default_rng(7 if lam_scale < 1 else 8)
    t, u_del = 3.7, float(rng.uniform(0.5, 5.0))
    state = _random_state(model, rng, lam_scale)
    mine = model.derivative(t, state, u_del)
    lib, signals = loop.evaluate(torch.tensor(t, dtype=torch.float64), _to_library(model, loop, state),
                                 torch.tensor([u_del], dtype=torch.float64))
    lib = lib[0].numpy()
    np.testing.assert_allclose(mine, lib, rtol=0, atol=1e-12 * max(1.0, np.abs(lib).max()))
    sig = model.law(np.array([t]), state[:, None])
    np.testing.assert_allclose(sig["v"][0], float(signals["v"][0]), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(sig["u"][0], float(signals["u"][0]), rtol=1e-13, atol=1e-12)
    if lam_scale > 1:
        assert sig["u"][0] != sig["v"][0]  # the saturated branch is exercised


def test_initial_state_equals_library_pack():
    for example in ("example1", "example2"):
        model, loop = Model(example), build_example(example)
        np.testing.assert_allclose(_to_library(model, loop, model.initial_state())[0].numpy(),
                                   loop.pack()[0].numpy(), rtol=0, atol=1e-15)


# The fine run's horizon: 3 min (was 4; this run is the file's cost). It holds both switches of the saturation
# (u = v from t = 0.367 to 2.543, saturated before and after), so both branches of sat (2) and the switching
# between them are integrated; the largest differences over 4 min (I 3.9e-7 at t = 1.6, u 1.6e-7 at 2.5, x 8e-8
# at 1.15, against 1e-6) are reached before t = 3 (lambda's, 1.5e-7, grows to t = 4).
T_FINE = 3.0


@pytest.fixture(scope="module")
def library_example2_fine():
    torch.set_num_threads(1)
    return simulate(build_example("example2"), t_end=T_FINE, dt=1e-3, record_every=0.05, path="fused", commit=False)


def test_example2_tight_tolerance_matches_library_before_load_step(library_example2_fine):
    lib = library_example2_fine
    out = solve_plant("example2", rtol=1e-10, t_end=T_FINE, eval_dt=0.05)
    assert out["status"] == "finished" and out["future_reads"] <= 1
    np.testing.assert_allclose(out["t"], lib.t.numpy(), rtol=0, atol=1e-12)
    model, y = Model("example2"), out["y"]
    pairs = [("x", y[model.slices["x"]].T), ("x_hat", y[model.slices["x_hat"]].T), ("lambda", y[model.i_lam]),
             ("zeta", y[model.i_zeta]), ("I", y[model.i_I]), ("u", out["u"])]
    for name, mine in pairs:
        ref = lib.series[name][:, 0].numpy()
        assert np.abs(mine - ref).max() < 1e-6, (name, np.abs(mine - ref).max())


def test_solvers_agree_on_example2_metrics():
    a = solve_plant("example2", method="RK45", rtol=1e-8)
    b = solve_plant("example2", method="DOP853", rtol=1e-10)
    assert a["status"] == b["status"] == "finished"
    for key in ("rms_z1", "rms_z1_late", "tv_u", "int_u2", "int_abs_u", "z1_final", "peak_lam", "frac_sat"):
        x, y = a["metrics"][key], b["metrics"][key]
        assert abs(x - y) <= 1e-5 * max(1.0, abs(y)), (key, x, y)
    assert a["metrics"]["bounded"] == b["metrics"]["bounded"] == 1.0
    assert a["segments"] > 1 and 20.0 in [round(t, 9) for t in a["breakpoints"]]  # the load step restarts


def test_blow_up_returns_nan_metrics():
    # symmetric limits on Example 2 diverge (spec R2: negative inlet concentration, -k_r1 C_A1^2 escapes)
    out = solve_plant("example2", params={"u_min": -20.0}, rtol=1e-4)
    assert out["metrics"]["bounded"] == 0.0
    assert out["status"] == "diverged" or out["status"].startswith("failed")
    assert all(math.isnan(v) for k, v in out["metrics"].items() if k != "bounded")


def test_legacy_entry_point():
    out = solve_ivp_example2(1.0, rtol=1e-6)
    assert out["status"] == "finished" and out["steps"] > 0 and math.isfinite(out["y_end"])
    assert out["wall_s"] > 0 and "y" not in out
    assert out["y_end"] == solve_plant("example2", t_end=1.0, rtol=1e-6)["y"][0, -1]  # deterministic


def test_parameter_overrides_and_errors():
    out = solve_plant("example2", params={"kr1": 0.5, "x0_1": 2.0}, t_end=0.5, rtol=1e-6)
    assert out["y"][0, 0] == 2.0 and out["status"] == "finished"
    with pytest.raises(ValueError, match="unknown parameter"):
        solve_plant("example2", params={"nope": 1.0}, t_end=0.5)
    with pytest.raises(ValueError, match="max_step"):
        solve_plant("example2", max_step=1.0, t_end=0.5)
