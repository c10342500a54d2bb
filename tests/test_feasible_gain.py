"""An observer gain for which inequality (76) holds: torch_adaptive.design._design_checks.feasible_observer_gain.

Independent checks: the first-order case in closed form, the 2x2 closed-form singular value against an SVD,
the known Example 1 figures through the existing riccati_lmi_check with the P it returns checked against
(76) by its eigenvalues, a random search with the existing norm routine that must not beat the search, the
n = 2 infimum gbar' sqrt(c)/2, and Example 2 ruled out by the necessary condition gbar'^2 (4 + 3 u_m) < 4.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from torch_adaptive.design._design_checks import (
    _hinf_norm,
    _resolvent_peak,
    feasible_observer_gain,
    observer_matrix,
    riccati_lmi_check,
    run_design_checks,
)
from torch_adaptive.design._examples import resolve_config as resolve

EX1 = dict(u_m=10.0, g_bar=0.3)  # c = 34, gbar' sqrt(c)/2 = 0.8746
EX2 = dict(u_m=20.0, g_bar=0.4)  # c = 64, gbar' sqrt(c)/2 = 1.6


def _lmi_lhs(gains, u_m, g_bar, q, P):
    """A^T P + P A + c P P + (gbar'^2/4) I + Q, written out from (76) (<= 0 means (76) holds)."""
    A = observer_matrix(gains)
    n = A.shape[0]
    c = 4.0 + 3.0 * u_m
    return A.T @ P + P @ A + c * P @ P + (g_bar**2 / 4.0 + q) * np.eye(n)


def _assert_p_solves_76(check, gains, u_m, g_bar):
    assert check.feasible and check.P is not None
    P = check.P
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0  # P = P^T > 0
    lhs = _lmi_lhs(gains, u_m, g_bar, check.q, P)
    scale = np.abs(lhs).max() + check.q
    assert np.linalg.eigvalsh(0.5 * (lhs + lhs.T)).max() <= 1e-9 * scale  # (76), to rounding


def _norm_q0(gains, u_m, g_bar):
    """The bounded-real norm of (76) as Q -> 0, with the existing frequency-sweep routine."""
    A = observer_matrix(gains)
    n = A.shape[0]
    return _hinf_norm(A, 4.0 + 3.0 * u_m, (g_bar**2 / 4.0 + 1e-12) * np.eye(n))[0]


# ----------------------------------------------------------------------------------- closed forms
def test_first_order_case_in_closed_form():
    """n = 1: (sI - A)^(-1) = 1/(s + k), peak 1/k at w = 0; norm sqrt(c (gbar'^2/4 + q))/k, best k = max_pole."""
    found = feasible_observer_gain(1, max_pole=5.0, **EX1)
    c = 34.0
    assert found.observer_gain == (5.0,)
    assert found.hinf_norm_q0 == pytest.approx(math.sqrt(c) * 0.15 / 5.0, rel=1e-9)  # 0.17493
    assert found.q_max == pytest.approx(25.0 / c - 0.3**2 / 4, rel=1e-6)  # k^2/c - gbar'^2/4 = 0.71279
    assert found.feasible and not found.ruled_out and found.norm_lower_bound == 0.0
    _assert_p_solves_76(found.check, found.observer_gain, **EX1)


def test_two_by_two_closed_form_matches_svd():
    rng = np.random.default_rng(3)
    gains = np.exp(rng.uniform(-2, 4, size=(40, 2)))
    w = np.concatenate([[0.0], np.logspace(-3, 3, 300)])
    A = np.zeros((40, 2, 2))
    A[:, :, 0] = -gains
    A[:, 0, 1] = 1.0
    resolvent = np.linalg.inv(1j * w[None, :, None, None] * np.eye(2) - A[:, None])
    by_svd = np.linalg.svd(resolvent, compute_uv=False)[..., 0].max(axis=1)
    assert np.allclose(_resolvent_peak(gains, w), by_svd, rtol=1e-10)


def test_q_max_factors_through_the_norm():
    """Q = q I: norm(q) = sqrt(c (gbar'^2/4 + q)) ||(sI - A)^(-1)||_inf, so q_max = (gbar'^2/4)(1/norm0^2 - 1)."""
    found = feasible_observer_gain(2, max_pole=30.0, **EX1)
    assert found.q_max == pytest.approx(0.3**2 / 4 * (1 / found.hinf_norm_q0**2 - 1), rel=1e-6)


# ----------------------------------------------------------------------------------- Example 1
def test_example1_known_figures_with_the_existing_check():
    paper = riccati_lmi_check((30.0, 50.0), q=1e-6, **EX1)
    assert paper.hinf_norm_q0 == pytest.approx(1.02, abs=0.005) and not paper.feasible  # issue 10's 1.02
    other = riccati_lmi_check((5.6, 15.4), q=0.0034, **EX1)
    assert other.hinf_norm_q0 == pytest.approx(0.93, abs=0.005)  # issue 10's 0.93
    assert other.q_max == pytest.approx(0.0034, abs=5e-5)  # issue 10's "q < 0.0034" (0.003426)
    _assert_p_solves_76(other, (5.6, 15.4), **EX1)
    assert not riccati_lmi_check((5.6, 15.4), q=0.0035, **EX1).feasible


@pytest.mark.parametrize("max_pole", [28.23, 30.0])
def test_example1_gain_found_is_feasible_and_beats_the_known_ones(max_pole):
    found = feasible_observer_gain(2, max_pole=max_pole, **EX1)
    assert found.feasible and not found.ruled_out and found.reason == ""
    assert found.norm_lower_bound == pytest.approx(0.3 * math.sqrt(34) / 2)
    assert found.norm_lower_bound < found.hinf_norm_q0 < 0.88  # below (5.6, 15.4)'s 0.93 and the paper's 1.02
    assert found.q_max > 0.0068 and found.q_max < found.q_sup == pytest.approx(1 / 34 - 0.0225)
    assert max(abs(p) for p in found.poles) <= max_pole * (1 + 1e-3)  # k is rounded to 4 digits
    k1, k2 = found.observer_gain  # Butterworth placement on the bound: k = (sqrt(2) rho, rho^2)
    assert k1 == pytest.approx(math.sqrt(2) * max_pole, rel=2e-3) and k2 == pytest.approx(max_pole**2, rel=2e-3)
    _assert_p_solves_76(found.check, found.observer_gain, **EX1)  # with Q = (q_max/2) I
    assert riccati_lmi_check(found.observer_gain, q=0.99 * found.q_max, **EX1).feasible
    assert not riccati_lmi_check(found.observer_gain, q=1.01 * found.q_max, **EX1).feasible


def test_random_gains_do_not_beat_the_search():
    """300 random Hurwitz gains with poles |p| <= 30, through the existing norm routine."""
    found = feasible_observer_gain(2, max_pole=30.0, **EX1)
    rng = np.random.default_rng(0)
    best = math.inf
    for _ in range(300):
        if rng.random() < 0.5:  # complex pair r e^(+-j theta)
            r, theta = 30.0 * rng.random() ** 0.5, rng.uniform(0.5 * math.pi + 0.05, math.pi)
            gains = (-2 * r * math.cos(theta), r**2)
        else:  # two real poles
            a, b = 30.0 * rng.random(2)
            gains = (a + b, a * b)
        if min(gains) > 1e-6:
            best = min(best, _norm_q0(gains, **EX1))
    assert best >= found.hinf_norm_q0 - 1e-6


def test_two_state_infimum_is_the_gain_free_bound():
    """n = 2: the norm falls to gbar' sqrt(c)/2 (q_max to 1/c - gbar'^2/4) only as the poles go to infinity."""
    norms = [feasible_observer_gain(2, max_pole=rho, **EX1).hinf_norm_q0 for rho in (4.0, 10.0, 30.0, 1000.0)]
    assert all(a > b for a, b in zip(norms, norms[1:]))
    far = feasible_observer_gain(2, max_pole=1000.0, **EX1)
    assert far.hinf_norm_q0 == pytest.approx(far.norm_lower_bound, abs=1e-4)
    assert far.q_max == pytest.approx(far.q_sup, rel=1e-2)
    slow = feasible_observer_gain(2, max_pole=4.0, **EX1)  # about the (5.6, 15.4): (5.66, 16), 0.929
    assert slow.hinf_norm_q0 == pytest.approx(0.929, abs=0.002) and slow.q_max == pytest.approx(0.00355, abs=2e-5)


def test_too_slow_a_bound_finds_none_and_says_so():
    found = feasible_observer_gain(2, max_pole=2.0, **EX1)
    assert not found.feasible and not found.ruled_out and found.q_max == 0.0
    assert "raise max_pole" in found.reason and found.summary().startswith("no observer gain satisfies (76)")


def test_given_q_is_checked_with_the_gain_found():
    found = feasible_observer_gain(2, max_pole=30.0, q=0.005, **EX1)
    assert found.feasible_at_q is True and found.check.q == 0.005
    assert feasible_observer_gain(2, max_pole=30.0, q=0.01, **EX1).feasible_at_q is False
    assert feasible_observer_gain(2, max_pole=30.0, **EX1).feasible_at_q is None


# ----------------------------------------------------------------------------------- Example 2
def test_example2_is_ruled_out_for_every_gain():
    found = feasible_observer_gain(2, max_pole=30.0, **EX2)
    assert found.ruled_out and not found.feasible and found.q_max == 0.0 and found.q_sup == 0.0
    assert found.necessary_lhs == pytest.approx(0.4**2 * 64) and found.necessary_lhs == pytest.approx(10.24)
    assert found.norm_lower_bound == pytest.approx(1.6)
    assert "10.24" in found.reason and "1.6" in found.reason and "every observer gain" in found.reason
    assert found.hinf_norm_q0 >= 1.6
    assert not riccati_lmi_check(found.observer_gain, q=1e-9, **EX2).feasible
    rng = np.random.default_rng(1)  # the bound itself: ||A^(-1)||_2 >= 1 because A^(-1) e_1 = e_2
    for gains in np.exp(rng.uniform(-3, 5, size=(50, 2))):
        A = observer_matrix(gains)
        assert np.allclose(np.linalg.solve(A, [1.0, 0.0]), [0.0, 1.0])
        assert np.linalg.norm(np.linalg.inv(A), 2) >= 1 - 1e-12
        assert _norm_q0(gains, **EX2) >= 1.6 * (1 - 1e-9)


# ----------------------------------------------------------------------------------- general n, arguments
def test_third_order_search():
    found = feasible_observer_gain(3, u_m=10.0, g_bar=0.1, max_pole=30.0)
    assert all(p.real < 0 for p in found.poles) and max(abs(p) for p in found.poles) <= 30.0 * (1 + 1e-3)
    assert found.hinf_norm_q0 >= found.norm_lower_bound
    assert found.hinf_norm_q0 == pytest.approx(_norm_q0(found.observer_gain, 10.0, 0.1), rel=1e-6)
    for poles in ([-30.0] * 3, [-10.0] * 3, [-15 + 15j, -15 - 15j, -30.0]):  # standard placements
        gains = np.real(np.poly(poles))[1:]
        assert found.hinf_norm_q0 <= _norm_q0(gains, 10.0, 0.1) + 1e-9
    assert found.feasible and found.q_max > 0
    _assert_p_solves_76(found.check, found.observer_gain, 10.0, 0.1)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(order=0), "order"), (dict(order=2, max_pole=0.0), "max_pole"), (dict(order=2, q=0.0), "Q"),
])
def test_bad_arguments_raise(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        feasible_observer_gain(u_m=10.0, g_bar=0.3, **kwargs)


# ----------------------------------------------------------------------------------- report and CLI
def test_design_report_searches_no_faster_than_the_examples_gains():
    report = run_design_checks("example1", resolve("example1", None, {}))
    assert report.feasible_gain.max_pole == pytest.approx(max(abs(r) for r in report.observer.roots))
    assert report.feasible_gain.max_pole == pytest.approx(28.23, abs=0.01)
    assert report.feasible_gain.feasible and not report.lmi.feasible  # existing result unchanged


def _run(argv, capsys):
    from torch_adaptive.cli import main

    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_check_example1_prints_a_gain_that_works(capsys):
    code, out, _ = _run(["check", "example1"], capsys)
    assert code == 0
    line = next(line for line in out.splitlines() if "a gain for which (76) holds" in line)
    m = re.search(r"k = \(([^,]+), ([^)]+)\), norm ([0-9.]+), feasible for Q = qI with q < ([0-9.e-]+)", line)
    assert m, line
    gains = (float(m[1]), float(m[2]))
    q_max = float(m[4])
    assert _norm_q0(gains, **EX1) == pytest.approx(float(m[3]), abs=1e-4)  # the printed k gives the printed norm
    _assert_p_solves_76(riccati_lmi_check(gains, q=0.99 * q_max, **EX1), gains, **EX1)
    assert not riccati_lmi_check(gains, q=1.01 * q_max, **EX1).feasible
    step2 = out.split("Step 2:")[1].split("Step 3:")[0]
    assert line in step2 and "for Q -> 0 the norm is 1.02" in step2  # under the (76) lines, which stay


def test_check_example2_says_no_gain_and_why(capsys):
    code, out, _ = _run(["check", "example2"], capsys)
    assert code == 0
    line = next(line for line in out.splitlines() if "no observer gain satisfies (76):" in line)
    assert "10.24 >= 4" in line and "every observer gain" in line


def test_check_max_pole_option(capsys):
    code, out, _ = _run(["check", "example1", "--max-pole", "4"], capsys)
    assert code == 0 and "k = (5.66, 16), norm 0.9293" in out and "searched |p| <= 4" in out
