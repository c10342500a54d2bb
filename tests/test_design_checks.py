"""Design checks of the paper's procedure (steps 1-4 after eq. (88)): torch_adaptive.design._design_checks."""

from __future__ import annotations

import numpy as np
import pytest

from torch_adaptive.design._design_checks import (
    RK4_REAL_AXIS_LIMIT,
    exact_tracking_input_example1,
    guideline_table,
    network_nodes,
    observer_matrix,
    observer_polynomial_check,
    reference_feasibility,
    riccati_lmi_check,
    rk4_amplification,
    run_design_checks,
    step_size_table,
)
from torch_adaptive.design._examples import resolve_config as resolve


@pytest.fixture(scope="module")
def params():
    return {name: resolve(name, None, {}).to_spec() for name in ("example1", "example2")}


def _row(table, text):
    rows = table[table["guideline"] == text]
    assert len(rows) == 1, f"no single row {text!r} in {table['guideline'].tolist()}"
    return rows.iloc[0]


# ----------------------------------------------------------------------------------- step 1
@pytest.mark.parametrize("gains", [(30.0, 50.0), (12.0, 19.5)])
def test_example_observer_polynomials_are_hurwitz(gains):
    check = observer_polynomial_check(gains)
    assert check.hurwitz and check.positive and check.passed
    assert np.allclose(np.sort(np.real(check.roots)), np.sort(np.linalg.eigvals(observer_matrix(gains)).real))


@pytest.mark.parametrize("gains", [(-1.0, 19.5), (12.0, -1.0), (0.0, 1.0)])
def test_non_hurwitz_gains_are_reported(gains):
    check = observer_polynomial_check(gains)
    assert not check.hurwitz and not check.passed


def test_observer_matrix_and_nodes_general_n():
    A = observer_matrix([1.0, 2.0, 3.0])
    assert np.array_equal(A, [[-1, 1, 0], [-2, 0, 1], [-3, 0, 0]])
    assert network_nodes(3, 4) == {"W_s1": 4, "W_1": 16, "W_2": 16, "W_3": 64, "W_H": 64, "W_S": 1024}


# ----------------------------------------------------------------------------------- step 4
def test_example2_violates_the_gamma_h_guideline(params):
    table = guideline_table(2, params["example2"])
    row = _row(table, "sigma/gamma_H >= (1/2 + 2 u_m) r_H")
    assert row["rhs"] == pytest.approx((0.5 + 40.0) * 16) and row["rhs"] == pytest.approx(648.0)
    assert row["lhs"] == pytest.approx(6.8 / 0.015) and row["lhs"] == pytest.approx(453.33, abs=0.01)
    assert not row["passed"]
    for i in (1, 2):
        r = _row(table, f"sigma/gamma_{i} >= (5/2) r_{i}")
        assert r["lhs"] == pytest.approx(68.0) and r["rhs"] == pytest.approx(40.0) and r["passed"]
    assert _row(table, "pi_2 < 2")["passed"]


def test_example1_violates_the_network_guidelines(params):
    table = guideline_table(2, params["example1"])
    row = _row(table, "sigma/gamma_1 >= (5/2) r_1")
    assert row["lhs"] == pytest.approx(0.14 / 0.06) and row["lhs"] == pytest.approx(2.33, abs=0.01)
    assert row["rhs"] == pytest.approx(40.0) and not row["passed"]
    assert _row(table, "sigma/gamma_2 >= (5/2) r_2")["lhs"] == pytest.approx(1.56, abs=0.01)
    gh = _row(table, "sigma/gamma_H >= (1/2 + 2 u_m) r_H")
    assert gh["lhs"] == pytest.approx(10.53, abs=0.01) and gh["rhs"] == pytest.approx(328.0)
    assert not gh["passed"]


def test_guideline_uses_the_larger_saturation_bound(params):
    p = dict(params["example2"], u_min=-30.0, u_max=20.0)  # u_m = max(|u_min|, |u_max|) = 30 (R2)
    row = _row(guideline_table(2, p), "sigma/gamma_H >= (1/2 + 2 u_m) r_H")
    assert row["rhs"] == pytest.approx(60.5 * 16)


# ----------------------------------------------------------------------------------- step 2, (76)
def _lmi_lhs(gains, u_m, g_bar, q, P):
    A = observer_matrix(gains)
    n = A.shape[0]
    return A.T @ P + P @ A + 3 * (4 / 3 + u_m) * P @ P + g_bar**2 / 4 * np.eye(n) + q * np.eye(n)


def _best_lmi_value(gains, u_m, g_bar, q, seed=0):
    """min over P = L L^T > 0 of max eig of (76)'s left side + Q, by Nelder-Mead (no Riccati theory)."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)

    def objective(theta):
        L = np.array([[theta[0], 0.0], [theta[1], theta[2]]])
        return float(np.max(np.linalg.eigvalsh(_lmi_lhs(gains, u_m, g_bar, q, L @ L.T))))

    best = np.inf
    for _ in range(12):
        res = minimize(objective, rng.normal(scale=0.3, size=3), method="Nelder-Mead",
                       options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000})
        best = min(best, res.fun)
    return best


def test_example2_lmi_is_infeasible_for_every_q_and_gain():
    check = riccati_lmi_check([12.0, 19.5], u_m=20.0, g_bar=0.4, q=1.0)
    assert not check.feasible and check.P is None
    assert check.hinf_norm > 1 and check.hinf_norm_q0 > 1 and check.q_max == 0.0
    assert check.gain_free_bound == pytest.approx(0.4 * 8 / 2)  # gbar' sqrt(4 + 3 u_m)/2 = 1.6
    assert np.any(np.abs(check.hamiltonian_eigenvalues.real) < 1e-8)  # imaginary-axis eigenvalues
    assert _best_lmi_value([12.0, 19.5], 20.0, 0.4, 1e-6) > 0.01  # direct search: no P reaches <= 0 either


def test_example1_lmi_is_infeasible_with_its_gains():
    check = riccati_lmi_check([30.0, 50.0], u_m=10.0, g_bar=0.3, q=1.0)
    assert not check.feasible and check.hinf_norm > 1
    assert check.hinf_norm_q0 == pytest.approx(1.02, abs=0.005)  # just above 1: infeasible for every Q > 0
    assert check.gain_free_bound < 1  # ... but other observer gains could work


def test_feasible_lmi_gives_a_positive_definite_solution():
    gains, u_m, g_bar, q = [12.0, 19.5], 0.1, 0.1, 0.05
    check = riccati_lmi_check(gains, u_m, g_bar, q)
    assert check.feasible and check.hinf_norm < 1
    assert np.all(check.P_eigenvalues > 0) and np.allclose(check.P, check.P.T)
    lhs = _lmi_lhs(gains, u_m, g_bar, q, check.P)
    assert np.max(np.linalg.eigvalsh(lhs)) <= 1e-9  # (76) holds (with equality: the Riccati solution)
    assert check.residual_max_eig <= 1e-9
    assert not np.any(np.abs(check.hamiltonian_eigenvalues.real) < 1e-8)
    assert _best_lmi_value(gains, u_m, g_bar, q) < 0  # direct search finds a strictly feasible P too


def test_lmi_boundary_q_max_separates_feasible_from_infeasible():
    gains, u_m, g_bar = [30.0, 300.0], 10.0, 0.3
    check = riccati_lmi_check(gains, u_m, g_bar, 1.0)
    assert not check.feasible and 0 < check.q_max < 1
    assert riccati_lmi_check(gains, u_m, g_bar, 0.95 * check.q_max).feasible
    assert not riccati_lmi_check(gains, u_m, g_bar, 1.05 * check.q_max).feasible


def test_lmi_with_non_hurwitz_observer_is_infeasible():
    check = riccati_lmi_check([-1.0, 19.5], u_m=20.0, g_bar=0.4)
    assert not check.feasible and check.hinf_norm == np.inf


# ----------------------------------------------------------------------------------- numerics
def test_rk4_stability_limit():
    assert abs(rk4_amplification(-RK4_REAL_AXIS_LIMIT)) == pytest.approx(1.0, abs=1e-9)
    assert abs(rk4_amplification(-2.7)) < 1 < abs(rk4_amplification(-2.9))


def test_step_size_table_flags_a_stiff_filter(params):
    table = step_size_table(2, params["example2"], 2e-3)
    assert table["passed"].all()
    row = table[table["quantity"] == "dt/pi"].iloc[0]
    assert row["value"] == pytest.approx(2e-3 / 0.65)
    stiff = step_size_table(2, dict(params["example2"], pi_2=5e-4), 2e-3)  # dt/pi = 4 > 2.785
    assert not stiff[stiff["quantity"] == "dt/pi"].iloc[0]["passed"]
    fast_observer = step_size_table(2, dict(params["example2"], k_1=3000.0, k_2=1e4), 2e-3)
    assert not fast_observer[fast_observer["quantity"] == "dt*|p|"]["passed"].all()


# ----------------------------------------------------------------------------------- the reference
def test_example1_exact_tracking_needs_more_than_u_m(params):
    feas = reference_feasibility("example1", params["example1"], 20.0)
    assert feas.max_abs_received == pytest.approx(16.1, abs=0.06)  # spec R19
    assert feas.frac_outside_received == pytest.approx(0.32, abs=0.01)
    assert feas.max_abs_u > 10 and feas.frac_outside > 0.3  # the actuator's own time axis
    tau = params["example1"]["tau"]
    shifted, _, _ = exact_tracking_input_example1(feas.t + tau, params["example1"])
    assert np.allclose(feas.u_required, shifted)  # u(t) = u_d(t + tau)


def test_example1_inversion_is_consistent_with_the_plant(params):
    """x_2 and u_d of the inversion drive (89) exactly along x_1 = cos t (finite differences)."""
    p = params["example1"]
    t = np.linspace(0.0, 20.0, 200_001)
    u_d, x1, x2 = exact_tracking_input_example1(t, p)
    dx1 = np.gradient(x1, t)
    dx2 = np.gradient(x2, t)
    rhs1 = p["g1"] * x2 - x1 / (1 + x1**4) + p["d1_amp"] * np.sin(t / 3)
    rhs2 = p["b2"] * u_d / (p["a2"] + np.tanh(1 + x1)) - x2 * np.exp(-x1**2) - p["d2_amp"] * np.cos(t / 6)
    assert np.max(np.abs(dx1 - rhs1)[1:-1]) < 1e-6
    assert np.max(np.abs(dx2 - rhs2)[1:-1]) < 1e-6


def test_example2_steady_state_inputs(params):
    feas = reference_feasibility("example2", params["example2"], 40.0)
    assert feas.u_required == pytest.approx([9.57, 6.50], abs=0.005)  # spec §11.2
    assert feas.x_required[:, 1] == pytest.approx([2.651, 2.151], abs=0.0005)
    assert feas.frac_outside == 0


def test_run_design_checks_collects_everything(params):
    report = run_design_checks("example2", params["example2"])
    assert report.observer.hurwitz and not report.lmi.feasible and not report.passed
    assert report.lmi.g_bar == pytest.approx(0.4) and report.lmi.u_m == 20.0
    assert run_design_checks("example1", params["example1"]).lmi.g_bar == pytest.approx(0.3)
    bad = run_design_checks("example2", dict(params["example2"], k_1=-1.0))
    assert not bad.observer.hurwitz and not bad.lmi.feasible


@pytest.mark.parametrize("example", ["example2", "chain4", "chain5"])
def test_network_table_grid_matches_node_counts(example):
    """Each network's node count r is (points per axis)^(inputs): the grid column names the per-axis count the
    network uses (W_S its own, nodes_S), so the two columns agree (chain4 has nodes 4, nodes_S 3)."""
    import re

    from torch_adaptive.design._design_checks import network_table
    from torch_adaptive.design._examples import get_example

    spec = get_example(example)
    table = network_table(spec.order, spec.defaults())
    for row in table.itertuples():
        per_axis = int(re.match(r"linspace\([^,]+, [^,]+, (\d+)\)", row.grid).group(1))
        inputs = len(row.input.strip("[]").split(", "))
        assert per_axis**inputs == row._4, (row.network, row.grid, row.input, row._4)
