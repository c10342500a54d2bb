"""The work-precision benchmark (benchmarks._workprecision): the error measure, equal-error interpolation,
and a tiny end-to-end run of the library curve. No timing assertions."""

import math

import numpy as np
import pytest

from torch_adaptive.benchmarks import _workprecision as wp
from torch_adaptive.benchmarks._bench import check_out_dir


def _metrics(*rows):
    """{metric: (P,) array} from one tuple (rms_z1, rms_z1_late, tv_u, int_u2) a plant."""
    return {key: np.array([r[i] for r in rows], dtype=float) for i, key in enumerate(wp.METRICS)}


# ------------------------------------------------------------------------------------------------ error measure
def test_relative_errors_by_hand():
    ref = _metrics((0.5, 0.1, 20.0, 400.0), (0.25, 1e-9, 10.0, 100.0))
    run = _metrics((0.51, 0.1, 19.0, 400.0), (0.25, 3e-9, 10.0, 101.0))
    y_ref = np.array([[1.0, 2.0], [2.0, -4.0]])  # (n_rec, P): max |y*| = 2 and 4
    y = np.array([[1.1, 2.0], [2.0, -3.0]])
    err = wp.relative_errors(run, ref, y, y_ref, floor=1e-6)
    np.testing.assert_allclose(err["rms_z1"], [0.02, 0.0])
    np.testing.assert_allclose(err["tv_u"], [0.05, 0.0])
    np.testing.assert_allclose(err["int_u2"], [0.0, 0.01])
    # |3e-9 - 1e-9| / max(1e-9, floor 1e-6) = 2e-3: the floor keeps a near-zero reference from dominating
    np.testing.assert_allclose(err["rms_z1_late"], [0.0, 2e-3])
    np.testing.assert_allclose(err["y"], [0.1 / 2.0, 1.0 / 4.0])
    assert wp.error_measure(err) == pytest.approx(0.25)


def test_diverged_plants():
    ref = _metrics((1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, 1.0))
    run = _metrics((1.1, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, 1.0), (9.0, math.nan, 9.0, 9.0))
    # plant 1 diverged in the run only: infinite; plant 2 diverged in the reference: left out
    err = wp.relative_errors(run, ref, None, None, bounded=[True, False, False], ref_bounded=[True, True, False])
    assert err["rms_z1"][0] == pytest.approx(0.1) and math.isinf(err["rms_z1"][1]) and math.isnan(err["rms_z1"][2])
    assert math.isinf(wp.error_measure(err))
    ok = wp.relative_errors(run, ref, None, None, ref_bounded=[True, True, False])
    assert wp.error_measure(ok) == pytest.approx(0.1)  # plant 2 (NaN in the run) ignored with its reference


def test_a_point_leaves_out_and_counts_plants_whose_status_differs():
    ones = np.ones(3)
    arrays = dict(**{f"m_{k}": ones for k in wp.METRICS}, bounded=np.array([True, True, False]),
                  y=np.ones((2, 3)), t=np.arange(2.0))
    ref = wp.RunOutput({}, dict(arrays, bounded=np.ones(3, bool)))
    run = wp.RunOutput(dict(wall_s=3.0, steps=10), dict(arrays, **{"m_tv_u": np.array([1.5, 1.0, 50.0])}))
    row = wp._row("c", "m", wp.quick_setups()["example2"], run, wp._ref_errors(run, ref, 3), batch=3)
    assert row["err"] == pytest.approx(0.5) and row["n_status_mismatch"] == 1 and row["n_err_plants"] == 2
    assert row["s_per_plant"] == pytest.approx(1.0)


def test_nonfinite_run_metric_against_finite_reference_is_infinite():
    err = wp.relative_errors(_metrics((math.nan, 1.0, 1.0, 1.0)), _metrics((1.0, 1.0, 1.0, 1.0)), None, None)
    assert math.isinf(err["rms_z1"][0])


# ------------------------------------------------------------------------------------------------ equal error
def test_time_at_error_interpolates_in_log_log():
    # hand-derived: between (1e-1, 1 s) and (1e-3, 100 s) the envelope is t = 1e-2 / e in log-log,
    # so at e = 1e-2: t = 10 s, at e = 10^-1.5: t = 10^0.5; the point (1e-1, 50 s) is dominated
    errors, times = [1e-1, 1e-3, 1e-1], [1.0, 100.0, 50.0]
    env_e, env_t = wp.lower_envelope(errors, times)
    np.testing.assert_allclose(env_e, [1e-1, 1e-3])
    np.testing.assert_allclose(env_t, [1.0, 100.0])
    t, q = wp.time_at_error(errors, times, 1e-2)
    assert q == "=" and t == pytest.approx(10.0)
    assert wp.time_at_error(errors, times, 10**-1.5)[0] == pytest.approx(10**0.5)
    assert wp.time_at_error(errors, times, 1e-3) == (100.0, "=")
    assert wp.time_at_error(errors, times, 1.0) == (1.0, "<=")  # the cheapest point already reaches it
    assert wp.time_at_error(errors, times, 1e-4) == (100.0, ">")  # not reached: a lower bound
    t, q = wp.time_at_error([math.inf], [1.0], 1e-3)  # no finite point
    assert q == "none" and math.isnan(t)


def test_speedup_qualifiers():
    assert wp.speedup_at_error((2.0, "="), (60.0, "=")) == (30.0, "=")
    assert wp.speedup_at_error((2.0, "<="), (60.0, "=")) == (30.0, ">=")
    assert wp.speedup_at_error((2.0, "="), (60.0, "<=")) == (30.0, "<=")
    assert wp.speedup_at_error((2.0, "="), (60.0, ">")) == (30.0, ">=")
    assert wp.speedup_at_error((2.0, ">"), (60.0, "="))[1] == "n/a"
    assert wp.speedup_at_error((2.0, "<="), (60.0, "<="))[1] == "n/a"


def test_common_error_and_observed_order():
    curves = {"a": ([1e-2, 1e-4], [1, 2]), "b": ([1e-1, 1e-3, math.inf], [1, 2, 3])}
    assert wp.common_error(curves) == pytest.approx(1e-3)
    dts = np.array([0.1, 0.05, 0.025])
    assert wp.observed_order(dts, 3.0 * dts**4) == pytest.approx(4.0)


# ------------------------------------------------------------------------------------------------ setup checks
def test_sweep_must_respect_the_metric_windows_and_recording_grid():
    with pytest.raises(ValueError, match="dt 0.03: must divide"):
        wp.SweepSetup("example2", 40.0, 10.0, (2e-3, 0.03), 0.06).check()  # 0.03 does not divide 40
    with pytest.raises(ValueError, match="record_every"):
        wp.SweepSetup("example2", 40.0, 10.0, (2e-3, 4e-2), 0.05).check()
    for setup in (*wp.full_setups().values(), *wp.quick_setups().values()):
        setup.check()


def test_out_must_be_a_writable_folder(tmp_path):
    path = tmp_path / "a_file"
    path.write_text("x")
    with pytest.raises(ValueError, match="--out"):
        check_out_dir(path)
    assert check_out_dir(tmp_path / "new") == tmp_path / "new"


# ------------------------------------------------------------------------------------------------ end to end
def test_library_curve_error_falls_with_dt_before_the_load_step(tmp_path):
    """B = 2, two dts, T = 1.6 (the load step is at 20): the error against dt_ref = 2e-3 falls as dt shrinks."""
    setup = wp.SweepSetup("example2", 1.6, 0.4, (0.02, 0.04), 0.04, batch=2, n_ref=2, per_curve_process=True)
    study = wp.measure_example(setup, tmp_path, progress=False, curves=("library",))
    lib = study.frame.sort_values("dt")
    assert list(lib["dt"]) == [0.02, 0.04]
    assert (lib["n_err_plants"] == 2).all() and (lib["n_inf_plants"] == 0).all()
    fine, coarse = lib["err"].to_numpy()
    assert 0 < fine < coarse
    assert (lib["s_per_plant"] > 0).all() and (lib["rhs_evals"] == 4 * lib["steps"]).all()
    assert "falls monotonically" in wp.convergence_text(study)
    figure = wp.plot_work_precision(study, tmp_path / "wp.png", (1e-3,))
    assert figure.stat().st_size > 0


_STUB = '''
import numpy as np

def solve_plant(example, params=None, method="RK45", rtol=1e-6, atol=None, eval_dt=None, transient=None,
                t_end=None):
    """Instant stand-in for baseline_scipy.solve_plant: metrics off the reference by rtol."""
    t = np.linspace(0.0, t_end, 11)
    y = np.stack([np.ones_like(t), np.zeros_like(t)])
    metrics = dict(rms_z1=1.0 + rtol, rms_z1_late=1.0, tv_u=1.0, int_u2=1.0, bounded=1.0)
    return dict(wall_s=0.0, nfev=10, steps=2, status="finished", metrics=metrics, t=t, y=y)
'''


def test_scipy_curve_through_a_stub_and_a_missing_numpy_implementation(tmp_path):
    """The scipy and numpy curves' plumbing with a stub solver (and an absent file skipped with a message)."""
    stub = tmp_path / "stub_scipy.py"
    stub.write_text(_STUB)
    setup = wp.SweepSetup("example2", 1.6, 0.4, (0.04, 0.08), 0.08, batch=2, n_ref=2, rtols=(1e-2, 1e-4),
                          scipy_methods=("RK45",), per_curve_process=True, scipy_solver=f"{stub}:solve_plant",
                          numpy_solver=f"{tmp_path / 'absent.py'}:simulate_reference_batch")
    t = np.arange(21) * 0.08
    ones = np.ones(2)
    reference = wp.RunOutput(dict(wall_s=1.0, steps=200, path="fused"),
                             dict(**{f"m_{k}": ones for k in wp.METRICS}, bounded=np.ones(2, bool),
                                  y=np.ones((21, 2)), t=t))
    study = wp.measure_example(setup, tmp_path, progress=False, curves=("scipy", "numpy"), reference=reference)
    rows = study.frame.sort_values("rtol")
    np.testing.assert_allclose(rows["err"], [1e-4, 1e-2])
    assert (rows["rhs_evals"] == 10).all() and (rows["curve"] == "scipy RK45").all()
    assert any("numpy curve skipped" in message and "absent" in message for message in study.skipped)


def test_will_compile_mirrors_the_simulators_auto_rule():
    """The benchmark's warm-up choice reads the simulator's own "auto" rule (it named a module the regrouping
    moved, and failed only inside ``torch-adaptive bench``)."""
    from torch_adaptive import build_example
    from torch_adaptive.benchmarks._workprecision import _will_compile
    from torch_adaptive.sim._simulate import _auto_path

    loop = build_example("example2", "proposed", batch=2)
    for steps in (10, 10**7):
        assert _will_compile(loop, steps, "auto") == (_auto_path(loop, steps) == "compiled")
    assert _will_compile(loop, 10, "compiled") and not _will_compile(loop, 10, "fused")


# ------------------------------------------------------------------------------------------ the order-4 scheme
def test_step_for_error_by_hand():
    import pandas as pd

    table = pd.DataFrame(dict(scheme=["s"] * 4, dt=[0.02, 0.04, 0.08, math.nan],
                              w2_outside=[1e-6, 1.6e-5, 2.56e-4, 4.0]))
    # order 4 between the points: 1e-4 lies between 0.04 (1.6e-5) and 0.08 (2.56e-4) at 0.04 * (1e-4/1.6e-5)^(1/4)
    dt, qualifier = wp.step_for_error(table, "s", 1e-4)
    assert qualifier == "=" and dt == pytest.approx(0.04 * (1e-4 / 1.6e-5) ** 0.25)
    assert wp.step_for_error(table, "s", 1e-3) == (0.08, ">=")
    dt, qualifier = wp.step_for_error(table, "s", 1e-7)  # never reached
    assert math.isnan(dt) and qualifier == "none"


def test_scheme_table_library_equals_numpy_engine():
    """A tiny study (Example 2, T = 0.64 min, 2 plants): the library and the numpy reference give the same W2
    errors per scheme and dt (1e-6 relative: the two implementations agree to ~1e-14, the errors are ~1e-5),
    cubic_v is more accurate than linear_u, and the order rows are there."""
    study = wp.SchemeStudy("example2", 0.64, 0.32, (0.08, 0.04), 0.02, 0.08, n_plants=2)
    schemes = ("linear_u", "cubic_v")
    numpy_table, per_plant, ref = wp.scheme_table(study, schemes, engine="numpy")
    library_table, _, _ = wp.scheme_table(study, schemes, engine="library", reference=ref)
    rows = numpy_table.dt.notna()
    np.testing.assert_allclose(library_table.w2_all[rows], numpy_table.w2_all[rows], rtol=1e-6)
    at = numpy_table.set_index(["scheme", "dt"]).w2_all
    assert at["cubic_v", 0.04] < at["linear_u", 0.04] / 5
    assert len(per_plant) == 2 * len(schemes) * len(study.dts)
    assert numpy_table.dt.isna().sum() == len(schemes)
