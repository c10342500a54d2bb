"""Accuracy as a parameter (torch_adaptive.studies._accuracy, ``--accuracy`` / ``--record-every`` on the commands).

Runs are short: Example 2 at T = 4 or 1 min with a coarse ladder, Example 1 at T = 0.5 s.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch

from torch_adaptive.base._grid import default_record_every
from torch_adaptive.cli import main
from torch_adaptive.design._config import load_config
from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies import _accuracy as accuracy
from torch_adaptive.studies._accuracy import (
    ABSOLUTE_FLOOR,
    NICE_STEPS,
    PROBED_METRICS,
    AccuracyWarning,
    StepRules,
    check_rel,
    choose_step,
    probe_population,
    relative_changes,
    step_rules,
)

# Example 2, T = 4 min, T_tr = 1 min (the quick studies' transient): three rungs, 0.05 / 0.025 / 0.01
T2, TR2, LADDER2 = 4.0, 1.0, (0.05, 0.025, 0.01)
# dt against dt/4 is at most (1 + 2^-p) <= 1.5 times dt against dt/2 for a scheme of order p >= 1
# (m(dt) - m(0) ~ C dt^p, module docstring of torch_adaptive.studies._accuracy)
FINER_RUN_FACTOR = 1.5


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------------------------ grid
def test_grid_rules_by_hand():
    rules = StepRules(t_end=40.0, transient=10.0, discontinuities=(20.0,), nominal_delay=0.18, min_delay=0.09)
    assert rules.violation(0.08) is None and rules.violation(0.05) is None
    assert "T = 40" in rules.violation(0.09)  # 40 / 0.09 is not whole
    assert "T_tr" in StepRules(t_end=36.0, transient=10.0).violation(0.09)  # 36 and 27 are, 10 / 0.09 is not
    assert "0.75 T" in StepRules(t_end=4.0).violation(0.08)  # 4 / 0.08 = 50, 3 / 0.08 = 37.5
    assert "tau/2" in rules.violation(0.1)
    assert "tau = 0.07" in StepRules(t_end=40.0, min_delay=0.07).violation(0.08)  # a study plant's tau >= dt
    assert "discontinuity" in StepRules(t_end=4.0, discontinuities=(20.03,)).violation(0.05)
    assert "recording interval" in StepRules(t_end=40.0, record_every=0.05).violation(0.04)
    assert StepRules(t_end=4.0, transient=10.01).violation(0.1) is None  # T_tr >= T: no samples, no rule
    assert rules.compatible() == (0.08, 0.05, 0.04, 0.025, 0.02, 0.01, 0.005, 0.004, 0.0025, 0.002, 0.001)
    assert StepRules(t_end=0.5, transient=0.125).compatible() == (0.025, 0.005, 0.0025, 0.001)


def test_step_rules_of_the_examples():
    ex2 = step_rules("example2", {}, 40.0, 10.0)
    assert ex2.discontinuities == (20.0,) and ex2.nominal_delay == 0.18  # the load step, from the loop
    assert 0.09 <= ex2.min_delay < 0.18  # a probed population plant's tau in [0.5, 1.5] x 0.18
    assert ex2.compatible()[0] == 0.08
    moved = step_rules("example2", {"t_step": 20.03}, 4.0, 1.0)
    assert moved.compatible()[0] == 0.01  # 20.03 / 0.025 is not whole
    short_delay = step_rules("example2", {}, 40.0, 10.0, delays=[0.045])  # a study plant with tau = 0.045
    assert short_delay.compatible()[0] == 0.04
    ex1 = step_rules("example1", {}, 20.0, 5.0)
    assert ex1.discontinuities == () and ex1.compatible()[0] == 0.1


@pytest.mark.parametrize(("dt", "expected"), [(1e-3, 0.05), (1e-2, 0.05), (2e-3, 0.05), (0.04, 0.08),
                                              (0.03, 0.06), (0.08, 0.08), (0.1, 0.1)])
def test_default_record_every(dt, expected):
    assert default_record_every(dt) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1e-3, math.nan, math.inf, 1.0, 2.0, True, "1e-3"])
def test_check_rel_rejects(bad):
    with pytest.raises(ValueError, match="--accuracy"):
        check_rel(bad)


# ------------------------------------------------------------------------------------------------ changes
def test_relative_changes_by_hand():
    coarse = {"bounded": [1.0, 1.0, 0.0], "t_div": [math.nan, math.nan, 3.0],
              "rms_z1": [0.101, 0.2, math.nan], "z1_final": [1e-6, 0.0, math.nan], "rms_z1_late": [0.05, 0.1, 1.0],
              "tv_u": [math.nan, 2.0, 1.0], "peak_lam": [0.0, 0.0, 0.0]}
    fine = {"bounded": [1.0, 1.0, 0.0], "t_div": [math.nan, math.nan, 3.3],
            "rms_z1": [0.1, 0.2, math.nan], "z1_final": [-1e-6, 0.0, math.nan], "rms_z1_late": [0.05, 0.1, 2.0],
            "tv_u": [math.nan, 2.2, 5.0], "peak_lam": [0.0, 0.0, 7.0]}
    per_metric, mismatched = relative_changes(coarse, fine)
    assert mismatched == 0
    assert per_metric["rms_z1"] == pytest.approx(0.001 / 0.1)
    assert per_metric["z1_final"] == pytest.approx(2e-6 / 0.05)  # floored by rms_z1_late, not by |z1_final|
    assert per_metric["tv_u"] == pytest.approx(0.2 / 2.2)  # NaN at both steps agrees
    assert per_metric["peak_lam"] == 0.0  # 0 at both: the absolute floor keeps it finite
    assert per_metric["t_div"] == pytest.approx(0.3 / 3.3)  # diverged at both: only t_div, not its metrics
    assert ABSOLUTE_FLOOR > 0
    fine["tv_u"] = [1.0, 2.2, 5.0]
    assert math.isinf(relative_changes(coarse, fine)[0]["tv_u"])  # NaN at one step only
    fine["bounded"] = [1.0, 0.0, 0.0]
    assert relative_changes(coarse, fine)[1] == 1  # boundedness differs: the step fails


# ------------------------------------------------------------------------------------------------ search
# The search against a finer run at T = 2 min, T_tr = 0.5 (half of T2, TR2: the test's cost halves, 18 -> 7 s):
# the probe's largest change is peak_lam's, reached in the first minute, so the probed errors are those at
# T = 4 to the digit (0.0122, 0.0058, 0.0012 at 0.05, 0.025, 0.01): the same rungs fail and the same rung is chosen.
T_FINER, TR_FINER = 2.0, 0.5


def test_chosen_step_meets_rel_against_a_finer_run():
    """Independent check: the chosen dt against dt/4 on the probe plants, by a plain metrics comparison."""
    rel = 5e-3
    choice = choose_step("example2", "proposed", {}, T_FINER, TR_FINER, rel, candidates=LADDER2)
    assert choice.source == "chosen" and choice.meets and choice.error <= rel
    assert choice.dt in LADDER2 and choice.probed[-1] == (choice.dt, choice.error)
    assert choice.dt == 0.01 and len(choice.probed) == 3  # two rungs fail, the third is chosen (measured above)
    assert all(error > rel for _, error in choice.probed[:-1])  # every larger step was probed and failed
    assert choice.probe_plants == accuracy.PROBE_PLANTS + 1 and choice.probe_steps > 0 and choice.probe_wall_s > 0
    assert set(choice.per_metric) == set(PROBED_METRICS)
    population = probe_population("example2", {}, 3, 0)
    overrides = {c: torch.tensor(population[c].tolist(), dtype=torch.float64) for c in population if c != "plant"}
    frames = []
    for dt in (choice.dt, choice.dt / 4):
        loop = build_example("example2", "proposed", batch=len(population), overrides=overrides)
        frames.append(simulate(loop, T_FINER, dt, transient=TR_FINER, record_every=None).metrics_frame())
    coarse, fine = frames
    assert coarse["bounded"].all() and fine["bounded"].all()
    for metric in PROBED_METRICS:
        scale = np.abs(fine[metric].to_numpy())
        if metric == "z1_final":
            scale = np.maximum(scale, np.abs(fine["rms_z1_late"].to_numpy()))
        change = np.abs(coarse[metric].to_numpy() - fine[metric].to_numpy()) / scale
        assert change.max() <= FINER_RUN_FACTOR * rel, (metric, change.max())


def test_impossible_rel_falls_back_with_a_warning():
    """Example 1, T = 0.5 s: the metrics converge (first order), but 1e-9 is out of the ladder's reach."""
    with pytest.warns(AccuracyWarning, match="no step meets"):
        choice = choose_step("example1", "proposed", {}, 0.5, 0.125, 1e-9, candidates=(0.025, 0.005, 0.0025),
                             fallback_dt=1e-3)
    assert choice.source == "fallback" and not choice.meets and choice.dt == 1e-3
    # two probes show the order (~1, 0.21 -> 0.041 over a 5x step); 1e-9 then needs dt ~ 0.005 (1e-9 / e)^(1/2),
    # far below the ladder's 0.0025, so that step is not probed
    assert "out of reach" in choice.note
    assert [dt for dt, _ in choice.probed] == [0.025, 0.005]
    assert choice.error_dt == 0.005 and choice.error > 1e-9  # the spread at the finest probed step
    assert choice.error == max(choice.per_metric.values())
    with pytest.warns(AccuracyWarning):  # a REL within reach of the extrapolation, not met: both probed
        reachable = choose_step("example1", "proposed", {}, 0.5, 0.125, 1e-2, candidates=(0.025, 0.005))
    assert [dt for dt, _ in reachable.probed] == [0.025, 0.005] and reachable.probed[1][1] < reachable.probed[0][1]
    assert reachable.dt == 0.005 and reachable.error_dt == 0.005  # no fallback_dt: the finest candidate
    assert "numerical error > 1e-09 at every probed step" in choice.caption() and "dt = 0.001" in choice.caption()
    record = choice.describe()
    assert record["meets"] is False and record["source"] == "fallback" and record["probed"][-1] == [0.005, choice.error]


def test_one_probe_says_nothing_of_the_order(monkeypatch):
    """A large first error (Example 1's 1.4 at dt = 0.02 over 8 plants) does not end the search as "out of
    reach": only two probes falling at least like dt do (module docstring). Example 1's errors do fall like that
    from 0.02 to 0.01 and only then flatten into a floor: the studies' setting (``out_of_reach_stops=False``)
    goes on down the ladder and runs at the floor, a single run's probe stops early."""
    errors = {0.1: math.inf, 0.05: math.inf, 0.04: math.inf, 0.025: math.inf, 0.02: 1.4, 0.01: 0.3, 0.005: 0.08,
              0.004: 0.1, 0.0025: 0.06, 0.002: 0.07, 0.001: 0.05}
    _scripted(monkeypatch, errors)
    with pytest.warns(AccuracyWarning):
        early = choose_step("example1", "proposed", {}, 20.0, 5.0, 1e-3, fallback_dt=1e-3)
    assert "out of reach" in early.note and early.dt == 1e-3 and [dt for dt, _ in early.probed][-1] == 0.01
    with pytest.warns(AccuracyWarning):
        choice = choose_step("example1", "proposed", {}, 20.0, 5.0, 1e-3, fallback_dt=1e-3, out_of_reach_stops=False)
    assert "out of reach" not in choice.note and "error floor" in choice.note
    assert choice.dt == 0.005 and choice.floor[0] == (0.005, 0.08)
    assert not accuracy._converging([accuracy.StepError(0.02, 1.4, {}, 0)])  # one finite probe
    two = [accuracy.StepError(0.02, 1.4, {}, 0), accuracy.StepError(0.01, 0.9, {}, 0)]  # falls like dt^0.64
    assert not accuracy._converging(two)
    two[1] = accuracy.StepError(0.01, 0.7, {}, 0)  # exactly like dt: converging (order 1)
    assert accuracy._converging(two)


def _scripted(monkeypatch, errors: dict):
    """Replace the probe by a script: dt -> its error (a StepError with one metric)."""
    def estimate(self, dt):
        return accuracy.StepError(dt=dt, error=errors[dt], per_metric={"rms_z1": errors[dt]}, bounded_mismatch=0)

    monkeypatch.setattr(accuracy._Prober, "estimate", estimate)


def test_search_stops_when_the_steps_do_not_converge(monkeypatch):
    """Errors that wander (no floor within 2x, none converging) stop the search after STALL_PROBES probes."""
    wandering = [0.5, 0.05, 0.6, 0.2, 0.9, 0.3, 0.8, 0.25, 0.7, 0.3, 0.9, 0.2]
    _scripted(monkeypatch, dict(zip(NICE_STEPS, wandering)))
    with pytest.warns(AccuracyWarning, match="no step meets"):
        choice = choose_step("example1", "proposed", {}, 20.0, 5.0, 1e-3, fallback_dt=1e-3)
    assert choice.source == "fallback" and choice.dt == 1e-3 and "not converging" in choice.note
    # T_tr = 5 rules out 0.08, so the probes read 0.5, 0.6, 0.2 (the best, 3rd), 0.9, 0.3, 0.8, 0.25, ...:
    # the STALL_PROBES probes after the best never go below 0.75 x 0.2
    assert [e for _, e in choice.probed][:3] == [0.5, 0.6, 0.2]
    assert len(choice.probed) == 3 + accuracy.STALL_PROBES < len(NICE_STEPS) and choice.floor == ()


def test_search_stops_at_an_error_floor_and_runs_at_its_largest_step(monkeypatch):
    """Example 1's measured probe errors (plant 0 + 3 population plants, 2026-12-15): a floor from 5e-3 down."""
    measured = {0.1: math.inf, 0.05: math.inf, 0.04: 0.84, 0.025: 0.063, 0.02: 0.72, 0.01: 0.21, 0.005: 0.075,
                0.004: 0.09, 0.0025: 0.052, 0.002: 0.06, 0.001: 0.05}
    _scripted(monkeypatch, measured)
    with pytest.warns(AccuracyWarning):
        choice = choose_step("example1", "proposed", {}, 20.0, 5.0, 1e-3, fallback_dt=1e-3)
    assert [dt for dt, _ in choice.probed][-1] == 0.0025  # stopped once the floor spans 2x in dt
    assert choice.floor == ((0.005, 0.075), (0.004, 0.09), (0.0025, 0.052))
    assert choice.dt == 0.005 and choice.error_dt == 0.005 and choice.error == 0.075  # the run's own step
    assert "error floor" in choice.note and "spread 0.075 at dt = 0.005 (" in choice.caption()
    assert choice.describe()["floor"] == [[0.005, 0.075], [0.004, 0.09], [0.0025, 0.052]]


@pytest.mark.parametrize("order", [1.0, 2.0, 4.0])
def test_a_converging_scheme_shows_no_floor(order):
    """e = 8 dt^p over the whole ladder: no suffix is a floor (its slope is p >= 1), whatever its length."""
    probes = [accuracy.StepError(dt=dt, error=8.0 * dt ** order, per_metric={}, bounded_mismatch=0)
              for dt in NICE_STEPS]
    assert all(accuracy.error_floor(probes[:k]) is None for k in range(1, len(probes) + 1))
    flat = [accuracy.StepError(dt=dt, error=0.1, per_metric={}, bounded_mismatch=0) for dt in (0.01, 0.005)]
    assert accuracy.error_floor(flat) is None  # two probes spanning 2x: too little evidence
    flat.append(accuracy.StepError(dt=0.004, error=0.1, per_metric={}, bounded_mismatch=0))
    assert [p.dt for p in accuracy.error_floor(flat)] == [0.01, 0.005, 0.004]


def test_error_bound_covers_the_true_error_of_a_first_order_metric(monkeypatch):
    """m(dt) = 1 + c dt (m(0) = 1): the reported error at dt is >= the true |m(dt) - 1| / 1 to first order."""
    c = 0.01

    def first_order(self, dt):
        return {"bounded": [1.0] * self.batch, "t_div": [math.nan] * self.batch, "rms_z1": [1.0 + c * dt] * self.batch}

    monkeypatch.setattr(accuracy._Prober, "metrics", first_order)
    estimate = accuracy.estimate_error("example2", "proposed", {}, 4.0, 1.0, 0.05)
    true_error = c * 0.05
    change = (c * 0.05 - c * 0.025) / (1 + c * 0.025)  # hand-derived: the relative change between dt and dt/2
    assert estimate.error == pytest.approx(2 * change, rel=1e-12)
    assert estimate.error >= true_error * (1 - c * 0.05)  # 2 x change = c dt / (1 + c dt / 2)


def test_bad_requests_raise_before_any_run(monkeypatch):
    def no_run(self, dt):
        raise AssertionError("a probe ran")

    monkeypatch.setattr(accuracy._Prober, "metrics", no_run)
    with pytest.raises(ValueError, match="not grid compatible"):
        choose_step("example2", "proposed", {}, T2, TR2, 1e-3, dt=0.03)  # 4 / 0.03 is not whole
    with pytest.raises(ValueError, match="tau/2"):
        choose_step("example2", "proposed", {}, T2, TR2, 1e-3, dt=0.1)
    with pytest.raises(ValueError, match="no candidate step"):
        choose_step("example2", "proposed", {}, 0.0123, 0.0, 1e-3)
    with pytest.raises(ValueError, match="--accuracy"):
        choose_step("example2", "proposed", {}, T2, TR2, math.nan)


# ------------------------------------------------------------------------------------------------ CLI
def test_record_every_default_derived_from_dt_and_flag(tmp_path):
    out = tmp_path / "coarse"
    assert main(["simulate", "example2", "--T", "0.4", "--dt", "0.04", "--no-figures", "--no-progress",
                 "--out", str(out)]) == 0
    assert np.allclose(np.diff(pd.read_csv(out / "example2.csv")["t"]), 0.08)  # smallest multiple >= 0.05
    out = tmp_path / "flag"
    assert main(["simulate", "example2", "--T", "0.48", "--dt", "0.04", "--record-every", "0.12", "--no-figures",
                 "--no-progress", "--out", str(out)]) == 0
    assert np.allclose(np.diff(pd.read_csv(out / "example2.csv")["t"]), 0.12)
    assert load_config(out / "config.toml")["run"]["record_every"] == pytest.approx(0.12)
    assert "accuracy" not in json.loads((out / "manifest.json").read_text())  # no --accuracy: no probe


@pytest.mark.parametrize(("argv", "needle"), [
    (["--accuracy", "0"], "'0'"),
    (["--accuracy", "nan"], "'nan'"),
    (["--accuracy=-1e-3"], "'-1e-3'"),
    (["--accuracy", "1.5"], "'1.5'"),
    (["--accuracy", "1e-3", "--dt", "0.03"], "not grid compatible"),
    (["--accuracy", "1e-3", "--dt", "0.1"], "tau/2"),
    (["--dt", "0.02", "--record-every", "0.03"], "--record-every 0.03"),
    (["--record-every", "0"], "'0'"),
])
def test_simulate_bad_accuracy_input_exits_2_before_work(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    code, _, err = _run(["simulate", "example2", "--T", "1.2", *argv, "--out", str(out)], capsys)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_ablate_bad_dt_exits_2_before_work(tmp_path, capsys):
    out = tmp_path / "never"
    code, _, err = _run(["ablate", "example2", "--T", "1", "--dt", "0.125", "--plants", "2", "--out", str(out)],
                        capsys)  # studies probe by default: 0.125 > tau/2
    assert code == 2 and "tau/2" in err and not out.exists()


def test_simulate_accuracy_manifest_and_config_round_trip(tmp_path, capsys):
    first = tmp_path / "chosen"
    code, out, _ = _run(["simulate", "example2", "--T", "1", "--accuracy", "5e-3", "--no-figures", "--no-progress",
                         "--out", str(first)], capsys)
    assert code == 0 and "numerical error <=" in out
    record = json.loads((first / "manifest.json").read_text())["accuracy"]
    assert record["source"] == "chosen" and record["meets"] and record["error"] <= 5e-3 and record["rel"] == 5e-3
    assert set(record["per_metric"]) <= set(PROBED_METRICS) | {"t_div"}
    assert record["probe_wall_s"] > 0 and record["probe_steps"] > 0 and record["probed"][-1][0] == record["dt"]
    config = load_config(first / "config.toml")
    assert config["run"]["dt"] == record["dt"] and config["accuracy"]["rel"] == 5e-3
    assert config["run"]["record_every"] == pytest.approx(default_record_every(record["dt"]))
    again = tmp_path / "again"  # the config replays the run at its dt and estimates the error there again
    assert main(["simulate", "--config", str(first / "config.toml"), "--no-figures", "--no-progress",
                 "--out", str(again)]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(again / "example2.csv"), pd.read_csv(first / "example2.csv"))
    replay = json.loads((again / "manifest.json").read_text())["accuracy"]
    assert replay["source"] == "given" and replay["dt"] == record["dt"] and replay["error"] == record["error"]


def test_ablate_caption_manifest_and_csv_columns(tmp_path, capsys):
    out = tmp_path / "ablate"
    code, stdout, _ = _run(["ablate", "example2", "--variants", "proposed", "--plants", "2", "--T", "1",
                            "--accuracy", "5e-3", "--executor", "serial", "--out", str(out)], capsys)
    assert code == 0 and "numerical error <=" in stdout
    record = json.loads((out / "manifest.json").read_text())["accuracy"]
    assert record["variant"] == "proposed" and record["meets"]
    summary = (out / "summary.md").read_text().splitlines()[0]
    assert f"numerical error <= {record['error']:.1e} at dt = {record['dt']:g}" in summary
    assert "numerical error" in (out / "summary.tex").read_text()
    numeric = pd.read_csv(out / "summary.csv")
    assert numeric["dt"].eq(record["dt"]).all() and numeric["numerical_error"].eq(record["error"]).all()
    assert load_config(out / "config.toml")["run"]["dt"] == record["dt"]


def test_search_stops_when_rel_is_out_of_reach(monkeypatch):
    """A first-order metric, change(dt) = 4 dt: REL = 1e-3 would need dt = 1.25e-4 (below the ladder's 1e-3)."""
    def first_order(self, dt):
        value = [1.0 + 8.0 * dt] * self.batch  # m(dt) - m(dt/2) = 4 dt, relative to m(dt/2) ~ 1
        return {"bounded": [1.0] * self.batch, "t_div": [math.nan] * self.batch, "rms_z1": value}

    monkeypatch.setattr(accuracy._Prober, "metrics", first_order)
    with pytest.warns(AccuracyWarning):
        choice = choose_step("example1", "proposed", {}, 20.0, 5.0, 1e-3, fallback_dt=1e-3)
    assert "out of reach" in choice.note and choice.dt == 1e-3
    steps = [dt for dt, _ in choice.probed]
    # the bound is 2 x 4 dt = 8 dt; with order >= 2 assumed it reaches 1e-3 at dt' = dt sqrt(1e-3 / (8 dt)),
    # below the ladder's 1e-3 once dt < 8e-3: at dt = 0.005 (dt' = 7.9e-4) the search stops
    assert steps[-1] == 0.005 and 0.004 not in steps


def test_reproduce_plans_its_studies_at_the_chosen_steps(tmp_path):
    """reproduce: one probe an example (the examples' report shares it where its horizons agree), the
    studies planned at the chosen dt, the index naming each step and its error (nothing simulated)."""
    from torch_adaptive.commands.reproduce import FULL, QUICK, Step, plan_studies, step_requests, write_index
    from torch_adaptive.studies._accuracy import StepChoice

    full = step_requests(FULL, seed=0, accuracy=1e-3, quick=False)
    assert set(full) == {("study", "example1"), ("study", "example2")}  # the report's T and T_tr are the studies'
    # tau >= dt for every plant of the ablation and of every margin-map cell (delays scaled by each tau scale)
    scales = 5  # the default margin grid's delay scales (torch_adaptive.studies._margins.DEFAULT_GRIDS)
    assert len(full[("study", "example2")]["delays"]) == FULL.plants + scales * FULL.margin_plants
    assert full[("study", "example2")]["t_end"] == 40.0
    delays1 = full[("study", "example1")]["delays"]  # per-plant draws: the maps' 16 plants are the first 16
    assert min(delays1) == 0.125 * min(delays1[:FULL.margin_plants])  # the shortest: the 1/8 scale's
    quick = step_requests(QUICK, seed=0, accuracy=1e-3, quick=True)
    assert set(quick) == {("study", "example1"), ("study", "example2")}  # quick: the report runs the studies' T
    assert quick[("study", "example1")]["t_end"] == 0.5 and quick[("study", "example2")]["t_end"] == 4.0
    steps = {("study", ex): StepChoice(dt=dt, rel=1e-3, error=5e-4, per_metric={}, meets=True, probed=((dt, 5e-4),),
                                       source="chosen", error_dt=dt, probe_wall_s=1.0, probe_steps=10,
                                       probe_plants=4, example=ex, variant="proposed")
             for ex, dt in (("example1", 0.005), ("example2", 0.04))}
    plans = plan_studies(tmp_path, QUICK, seed=0, workers=1, steps=steps)
    assert plans.ablations["example2"].run.dt == 0.04 and plans.ablations["example2"].run.record_every == 0.08
    assert plans.tunings["example1"]["proposed"].run.dt == 0.005
    assert all(t.run.dt == 0.04 for t in plans.ablations["example2"].all_tasks)
    assert all(t.run.dt == 0.005 for t in plans.margins["example1"].all_tasks)  # the maps share the studies' step
    index = write_index(tmp_path, [Step("examples")], QUICK, quick=True, seed=0, wall_s=1.0,
                        choices={ex: steps[("study", ex)] for ex in ("example1", "example2")})
    text = index.read_text()
    assert "example2 dt = 0.04" in text and "numerical error <= 5.0e-04 at dt = 0.04" in text


@pytest.mark.parametrize(("table", "needle"), [("[accuracy]\nrel = 2.0\n", "rel"), ("accuracy = 1\n", "accuracy")])
def test_config_accuracy_table_is_checked(tmp_path, table, needle):
    path = tmp_path / "bad.toml"
    path.write_text('example = "example2"\n' + table)
    with pytest.raises(ValueError, match=needle):
        load_config(path)
