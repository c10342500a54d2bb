"""``tune``'s objective, constraints and reports (issue 15 item 2): population objectives against hand-computed
quantiles and CVaRs (with failures as +inf), the ranking tiers on hand-made frames, the bang-bang flag, the winner's
own dt vs dt/2 error measured on the winner (and checked against an independent simulation at dt/2), ranked.md's
columns, order-n tuning ranges by family, a user example of order 3 through the command line, and bad input refused
before any work. Runs are tiny: 2-3 candidates, T <= 1, a few plants.
"""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from torch_adaptive.cli import main
from torch_adaptive.design._config import load_config
from torch_adaptive.studies._sweep import SweepOutcome, default_run, read_csv_exact
from torch_adaptive.studies._tuning import (
    BANG_BANG_FRAC_SAT,
    SEARCH_SPACE,
    Constraints,
    Objective,
    check_declarations,
    expand_ranges,
    parse_objective,
    plan_tuning,
    rank_candidates,
    score_runs,
    winner_error,
    winner_warnings,
    write_tuning,
)

INF = math.inf


# ------------------------------------------------------------------------------------------- objective
def test_quantile_cvar_mean_by_hand_with_failures():
    values = [0.3, 0.1, INF, 0.2, 0.5]  # M = 5, one failed plant; sorted: 0.1, 0.2, 0.3, 0.5, inf
    assert parse_objective("q60", 5).aggregate(values) == 0.3  # k = ceil(0.6 * 5) = 3
    assert parse_objective("q80", 5).aggregate(values) == 0.5  # k = 4
    assert parse_objective("q90", 5).aggregate(values) == INF  # k = ceil(4.5) = 5: the failure
    assert parse_objective("cvar20", 5).aggregate(values) == INF  # the 1 largest is the failure
    assert parse_objective("mean", 5).aggregate(values) == INF
    finite = [0.3, 0.1, 0.4, 0.2]  # M = 4
    assert parse_objective("cvar50", 4).aggregate(finite) == pytest.approx((0.4 + 0.3) / 2, abs=1e-15)
    assert parse_objective("cvar10", 4).aggregate(finite) == 0.4  # k = ceil(0.4) = 1
    assert parse_objective("mean", 4).aggregate(finite) == pytest.approx(0.25, abs=1e-15)
    assert parse_objective("q50", 4).aggregate(finite) == 0.2  # k = 2
    rng = np.random.default_rng(1)
    x = rng.random(37)
    for p in (10, 25, 50, 90, 100):  # a second method: numpy's inverted empirical CDF
        assert parse_objective(f"q{p}", 37).aggregate(x) == np.quantile(x, p / 100, method="inverted_cdf")


@pytest.mark.parametrize("name, plants, match", [
    ("median", None, "--objective 'median'"), ("q", None, "--objective 'q'"), ("mean5", None, "--objective"),
    ("q0", None, r"level P in \(0, 100\]"), ("cvar101", None, "level P"), ("q90", 0, "--population 0"),
    ("nominal", 8, "only with a population objective"), (3, None, "--objective 3"),
])
def test_parse_objective_refuses(name, plants, match):
    with pytest.raises(ValueError, match=match):
        parse_objective(name, plants)


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_tv=-1.0), "--max-tv -1.0: expected a finite number >= 0"), (dict(max_tv=math.inf), "--max-tv inf"),
    (dict(max_frac_sat=1.5), r"--max-frac-sat 1.5: expected a share in \[0, 1\]"),
    (dict(max_frac_sat=math.nan), "--max-frac-sat nan"), (dict(max_tv=True), "--max-tv True"),
])
def test_constraints_refuse(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Constraints(**kwargs)


# ---------------------------------------------------------------------------------------------- ranking
def _nominal_frame():
    return pd.DataFrame(dict(candidate=[0, 1, 2, 3, 4], bounded=[True, True, True, False, True],
                             rms_z1=[0.30, 0.01, 0.20, 0.001, 0.05], frac_sat=[0.1, 0.99, 0.2, 0.0, 0.6],
                             tv_u=[5.0, 900.0, 50.0, 1.0, 20.0]))


def test_a_candidate_violating_max_frac_sat_is_never_the_feasible_winner():
    ranked = rank_candidates(_nominal_frame(), Constraints(max_frac_sat=0.5))
    # feasible 2 (0.2), 0 (0.3); infeasible 1 (0.01), 4 (0.05); the diverged 3 last whatever its rms_z1
    assert ranked["candidate"].tolist() == [2, 0, 1, 4, 3]
    assert ranked["feasible"].tolist() == [True, True, False, False, False]
    assert ranked["status"].iloc[0] == "feasible"
    assert ranked["status"].iloc[2] == "infeasible: frac_sat 0.99 > 0.5"
    assert ranked["status"].iloc[4].startswith("failed: diverged")
    both = rank_candidates(_nominal_frame(), Constraints(max_frac_sat=0.5, max_tv=30.0))
    assert both["candidate"].tolist() == [0, 1, 4, 2, 3]  # 2 now violates tv_u: 1, 4, 2 by rms_z1
    assert both["status"].iloc[1] == "infeasible: frac_sat 0.99 > 0.5; tv_u 900 > 30"
    plain = rank_candidates(_nominal_frame())  # no constraint: rms_z1, the failure last (as before)
    assert plain["candidate"].tolist() == [1, 4, 2, 0, 3] and plain["feasible"].tolist()[:4] == [True] * 4
    assert winner_warnings(plain) and "bang-bang" in winner_warnings(plain)[0]  # candidate 1: frac_sat 0.99


def test_bang_bang_rule():
    frame = pd.DataFrame(dict(candidate=[0, 1], bounded=[True, True], rms_z1=[0.1, 0.2],
                              frac_sat=[BANG_BANG_FRAC_SAT + 0.01, 0.1], tv_u=[900.0, 1.0]))
    (warning,) = winner_warnings(rank_candidates(frame))
    assert "bang-bang winner: candidate 0 saturates u 51.0 % of the time" in warning and "frac_sat > 0.5" in warning
    frame.loc[0, "frac_sat"] = BANG_BANG_FRAC_SAT  # the rule is strict: 0.5 is not flagged
    assert winner_warnings(rank_candidates(frame)) == []
    infeasible = winner_warnings(rank_candidates(frame, Constraints(max_tv=0.5)))
    assert infeasible == ["no candidate meets the constraints; the winner 0 is infeasible: tv_u 900 > 0.5"]  # by rms_z1


@pytest.fixture(scope="module")
def population_plan(tmp_path_factory):
    """A q50 search of 3 candidates on 4 plants of Example 2 (planned only, nothing simulated)."""
    return plan_tuning("example2", "proposed", 3, tmp_path_factory.mktemp("pop"),
                       run=default_run("example2", t_end=1.0, dt=0.01), objective=parse_objective("q50", 4),
                       constraints=Constraints(max_frac_sat=0.5))


def test_population_runs_are_candidate_major(population_plan):
    plan = population_plan
    (task,) = plan.tasks  # 12 rows, one chunk (whole candidates)
    assert task.index_name == "run" and task.size == 12
    assert list(task.sampled["K"]) == [plan.candidates["K"].iloc[c] for c in range(3) for _ in range(4)]
    assert list(task.sampled["kr1"]) == plan.population["kr1"].tolist() * 3
    assert plan.population["kr1"].iloc[0] == 0.428  # plant 0 nominal


def test_population_scores_by_hand(population_plan):
    plan = population_plan
    late = [[0.1, 0.2, 0.3, 0.4],  # candidate 0: q50 = 0.2 (k = 2)
            [0.05, INF, 0.06, 0.07],  # candidate 1: a diverged plant, q50 = 0.06 finite, yet ranked below 0 and 2
            [0.5, 0.1, 0.15, 0.12]]  # candidate 2: sorted 0.1, 0.12, 0.15, 0.5: q50 = 0.12; frac_sat 0.7 > 0.5
    rows = []
    for c in range(3):
        for p in range(4):
            value = late[c][p]
            rows.append({"variant": "proposed", "run": 4 * c + p,
                         **{k: plan.candidates[k].iloc[c] for k in plan.parameters},
                         "bounded": math.isfinite(value), "rms_z1_late": value if math.isfinite(value) else math.nan,
                         "frac_sat": 0.7 if (c, p) == (2, 3) else 0.1, "tv_u": 10.0 + p})
    scored = score_runs(plan, pd.DataFrame(rows))
    assert scored["q50_rms_z1_late"].tolist() == [0.2, 0.06, 0.12]
    assert scored["failed_plants"].tolist() == [0, 1, 0] and scored["bounded_share"].tolist() == [1.0, 0.75, 1.0]
    assert scored["frac_sat_max"].tolist() == [0.1, 0.1, 0.7] and scored["tv_u_max"].tolist() == [13.0] * 3
    assert scored["mean_bounded_rms_z1_late"].iloc[1] == pytest.approx(0.06, abs=1e-15)
    ranked = rank_candidates(scored, plan.constraints, plan.objective)
    assert ranked["candidate"].tolist() == [0, 2, 1]  # feasible, infeasible (frac_sat_max), failed
    assert ranked["status"].tolist() == ["feasible", "infeasible: frac_sat_max 0.7 > 0.5",
                                         "failed: 1 of 4 plants diverged or not finite"]


def test_failed_ties_go_to_fewer_failures_then_the_bounded_mean():
    frame = pd.DataFrame(dict(candidate=[0, 1, 2, 3], score=[INF, INF, INF, 0.3], failed_plants=[2, 1, 1, 0],
                              mean_bounded_rms_z1_late=[0.1, 0.5, 0.2, 0.3], frac_sat_max=0.1, tv_u_max=1.0))
    ranked = rank_candidates(frame, None, Objective("mean", "mean", None, 4))
    assert ranked["candidate"].tolist() == [3, 2, 1, 0]


# -------------------------------------------------------------------------------------- reports, winner
class _Outcome(SweepOutcome):
    def __init__(self, frame):
        super().__init__()
        self._frame = frame

    def frame_of(self, tasks):
        return self._frame


@pytest.fixture
def nominal_plan(tmp_path):
    return plan_tuning("example2", "proposed", 3, tmp_path, run=default_run("example2", t_end=1.0, dt=0.01))


def _fake_metrics(plan, frac_sat=(0.2, 0.9, 0.1)):
    return pd.DataFrame(dict(variant="proposed", candidate=[0, 1, 2], bounded=[True, True, False],
                             t_div=[math.nan, math.nan, 0.5], rms_z1=[0.3, 0.2, math.nan], rms_z1_late=[0.2, 0.1, 1.0],
                             tv_u=[1.0, 900.0, 3.0], frac_sat=list(frac_sat), n_sign_N2=0.0,
                             **{p: list(plan.candidates[p]) for p in plan.parameters}))


def test_ranked_md_columns_and_the_bang_bang_warning_in_best_toml(nominal_plan):
    from torch_adaptive.studies._tuning import collect_tuning

    plan = nominal_plan
    ranked = collect_tuning(plan, _Outcome(_fake_metrics(plan)))
    write_tuning(plan, ranked)
    md = (plan.out_dir / "ranked.md").read_text()
    header = [c.strip() for c in md.split("\n\n")[1].splitlines()[0].strip("|").split("|")]
    assert header == ["rank", "candidate", *plan.parameters, "rms_z1", "frac_sat", "tv_u", "bounded", "status"]
    assert "score" not in header and "t_div" not in header  # rms_z1 is the objective (score: ranked.csv)
    csv = read_csv_exact(plan.out_dir / "ranked.csv")
    assert {"score", "t_div", "rms_z1_late", "feasible", "status"} <= set(csv.columns)  # the full table
    caption = md.split("\n\n")[0]
    assert "WARNING: bang-bang winner: candidate 1 saturates u 90.0 % of the time" in caption
    assert "The winner's numerical error was not measured" in caption and "numerical error <=" not in caption
    text = (plan.out_dir / "best.toml").read_text()
    assert text.startswith("# WARNING: bang-bang winner: candidate 1")
    best = load_config(plan.out_dir / "best.toml")  # accepted as a configuration
    assert "bang-bang" in best["tune"]["warning"] and best["tune"]["candidate"] == 1
    quiet = collect_tuning(plan, _Outcome(_fake_metrics(plan, frac_sat=(0.2, 0.3, 0.1))))
    write_tuning(plan, quiet)
    assert "WARNING" not in (plan.out_dir / "ranked.md").read_text()
    assert "warning" not in load_config(plan.out_dir / "best.toml")["tune"]


def test_an_all_nan_column_is_left_out_of_ranked_md(nominal_plan):
    from torch_adaptive.studies._tuning import collect_tuning, shown_columns

    plan = nominal_plan
    frame = _fake_metrics(plan).assign(bounded=True, tv_u=math.nan, rms_z1=[0.3, 0.2, 0.1])
    columns = shown_columns(plan, collect_tuning(plan, _Outcome(frame)))
    assert "tv_u" not in columns and "status" not in columns and "frac_sat" in columns


def test_winner_error_reruns_the_winner_alone_at_half_the_step(nominal_plan):
    from torch_adaptive.studies._tuning import WINNER_CHUNKS, winner_tasks

    plan = nominal_plan
    params = {p: list(plan.candidates[p].iloc[[2, 0, 1]]) for p in plan.parameters}
    ranked = rank_candidates(pd.DataFrame(dict(candidate=[2, 0, 1], bounded=True, rms_z1=[0.1, 0.2, 0.3],
                                               frac_sat=0.1, tv_u=1.0, **params)))
    tasks = winner_tasks(plan, ranked)
    assert [t.run.dt for t in tasks] == [0.005] and all(t.size == 1 for t in tasks)  # dt/2 only: dt is the sweep's
    assert all(Path(t.chunk_dir) == plan.out_dir / "chunks" / WINNER_CHUNKS for t in tasks)
    for task in tasks:  # the winner's (candidate 2's) parameters, not candidate 0's
        assert {p: task.sampled[p][0] for p in plan.parameters} == {p: params[p][0] for p in plan.parameters}
    outcome = SweepOutcome()  # the re-run, as a sweep over several winners would hand it over
    outcome.frames[tasks[0].key] = pd.DataFrame(dict(variant="proposed", candidate=[0], bounded=[True],
                                                     rms_z1=[0.1004], frac_sat=[0.1], tv_u=[1.0],
                                                     **{p: [tasks[0].sampled[p][0]] for p in plan.parameters}))
    error = winner_error(plan, ranked, outcome)
    assert error.candidate == 2 and error.values["rms_z1"] == (0.1, 0.1004)  # the sweep's value at dt, the re-run's
    assert error.error == pytest.approx(4e-4, rel=1e-9) and error.relative == pytest.approx(4e-4 / 0.1004, rel=1e-9)
    assert "candidate 2 alone" in error.caption()


def test_winner_error_runs_the_re_run_itself_and_matches_a_direct_simulation(tmp_path):
    """Without a sweep outcome, winner_error simulates the dt/2 chunk (stored under chunks/winner/), and its value
    equals an independent route: score_candidates at dt/2 (no chunk files)."""
    from torch_adaptive.studies._sweep import run_with_step
    from torch_adaptive.studies._tuning import score_candidates

    plan = plan_tuning("example2", "proposed", 2, tmp_path, run=default_run("example2", t_end=0.4, dt=0.04))
    best = {p: float(plan.candidates[p].iloc[1]) for p in plan.parameters}
    ranked = rank_candidates(pd.DataFrame(dict(candidate=[1], bounded=True, rms_z1=[0.5], frac_sat=0.0, tv_u=1.0,
                                               **{p: [v] for p, v in best.items()})))
    error = winner_error(plan, ranked)
    direct = score_candidates(plan, [best], run=run_with_step(plan.run, 0.02))
    assert error.values["rms_z1"] == (0.5, float(direct["rms_z1"].iloc[0]))
    assert list((plan.out_dir / "chunks" / "winner").glob("*.csv"))


def test_expand_ranges_and_missing_declarations(tmp_path):
    ranges = expand_ranges({"K": (1, 2), "C_i": (0.5, 5), "C_3": (1, 3), "pi_{i}": (0.01, 1), "gamma_i": (0.1, 1)}, 3)
    assert list(ranges) == ["K", "C_1", "C_2", "C_3", "pi_2", "pi_3", "gamma_1", "gamma_2", "gamma_3"]
    assert ranges["C_3"] == (1, 3) and ranges["C_2"] == (0.5, 5)
    assert expand_ranges({"gamma_s1": (1, 2), "x_i": (1, 2)}, 3) == {"gamma_s1": (1, 2), "x_i": (1, 2)}  # not families
    assert list(expand_ranges({"C_{i}": (0.05, 20.0)}, 2)) == ["C_1", "C_2"] and "pi_2" in SEARCH_SPACE
    from dataclasses import replace

    from torch_adaptive.design._examples import get_example

    bare = replace(get_example("chain3"), population=None, tuning_ranges=None)  # an order-3 spec declaring neither
    with pytest.raises(ValueError, match="add ExampleSpec.tuning_ranges.*add ExampleSpec.population"):
        check_declarations(bare)  # both named in one message
    check_declarations("chain3")  # the chains declare both


# ---------------------------------------------------------------------------------------- command line
USER_SOURCE = textwrap.dedent('''
    import torch

    from torch_adaptive import ExampleSpec, PopulationSpec, StrictFeedbackPlant


    class Arm(StrictFeedbackPlant):
        """x1' = x2 + 0.1 sin x1, x2' = x3 - c x2, x3' = b u(t - tau) - a x3, y = x1."""

        order = 3
        parameter_names = ("a", "b", "c")
        nominal = dict(a=0.5, b=1.0, c=0.2)

        def rhs(self, t, x, u_delayed, t_hold=None):
            return torch.stack([x[:, 1] + 0.1 * torch.sin(x[:, 0]), x[:, 2] - self.c * x[:, 1],
                                self.b * u_delayed - self.a * x[:, 2]], dim=1)  # (B, 3)

        def ctrl_coeffs(self):
            return torch.stack([torch.ones_like(self.b), torch.ones_like(self.b), torch.sign(self.b)], dim=1)


    class Sine(torch.nn.Module):
        def forward(self, t):
            return 0.5 * torch.sin(0.5 * t), 0.25 * torch.cos(0.5 * t)


    PARAMS = dict(sigma_s1=None, W0=0.08, W_s1_0=0.1, W_1_0=0.13, W_f_0=0.13, W_S_0=0.0, W_H_0=0.3, zeta0=0.0,
                  u_pre=0.0, nodes=2, nodes_S=2, lo=-2.0, hi=2.0, width=2.0, K=2.0, K_2=2.0, sigma=0.5,
                  gamma_s1=0.05, gamma_S=0.02, gamma_H=0.02, beta=1.0, vartheta=0.5, tau=0.05, u_min=-20.0,
                  u_max=20.0, k_1=18.0, k_2=108.0, k_3=216.0, C_1=2.0, C_2=2.0, C_3=2.0, gamma_1=0.05,
                  gamma_2=0.05, gamma_3=0.05, pi_2=0.05, pi_3=0.05, x0_1=0.2, x0_2=0.0, x0_3=0.0, xhat0_1=0.0,
                  xhat0_2=0.0, xhat0_3=0.0)

    ARM = ExampleSpec(name="tune_arm", order=3, plant=Arm, plant_params=dict(Arm.nominal), reference=Sine,
                      params=PARAMS, t_end=10.0, dt=1e-3, transient=2.0,
                      population=PopulationSpec(scaled=("a", "b", "c"), initial_offset={"x0_1": 0.1}),
                      tuning_ranges={"K": (0.5, 20.0), "C_i": (0.5, 5.0), "gamma_i": (0.01, 0.1)})
''')


@pytest.fixture
def arm_module(tmp_path, monkeypatch):
    from torch_adaptive.design import _registry

    (tmp_path / "tunearm_user.py").write_text(USER_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    saved = (dict(_registry._REGISTRY.examples), dict(_registry._REGISTRY.origins), dict(_registry._REGISTRY.texts))
    yield "tunearm_user"
    sys.modules.pop("tunearm_user", None)
    _registry._REGISTRY.examples, _registry._REGISTRY.origins, _registry._REGISTRY.texts = saved


def test_user_example_of_order_3_through_tune(arm_module, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["tune", f"{arm_module}:ARM", "--samples", "2", "--T", "0.2", "--dt", "0.01", "--objective", "mean",
                 "--population", "2", "--max-tv", "1e6", "--executor", "serial", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    folder = out / "proposed"
    ranked = read_csv_exact(folder / "ranked.csv")
    assert sorted(ranked["candidate"]) == [0, 1]
    for name in ("C_1", "C_2", "C_3", "gamma_1", "gamma_2", "gamma_3", "K", "mean_rms_z1_late"):
        assert name in ranked.columns, name  # the family ranges at n = 3
    runs = read_csv_exact(folder / "population.csv")
    assert len(runs) == 4 and runs["plant"].tolist() == [0, 1, 0, 1] and runs["a"].iloc[0] == 0.5
    for c in (0, 1):  # the objective: the mean of rms_z1_late over the candidate's two plants
        part = runs[runs["candidate"] == c]
        expected = part["rms_z1_late"].mean() if part["bounded"].all() else INF
        assert ranked.loc[ranked["candidate"] == c, "score"].iloc[0] == pytest.approx(expected, rel=1e-12)
    best = load_config(folder / "best.toml")
    assert best["tune"]["objective"] == "mean" and best["tune"]["plants"] == 2 and best["tune"]["max_tv"] == 1e6
    assert best["tune"]["error_dt"] == 0.01 and math.isfinite(best["tune"]["error"])


def test_tune_reports_the_winners_error_against_an_independent_run(tmp_path, capsys):
    import torch_adaptive as ta

    out = tmp_path / "out"
    assert main(["tune", "example2", "--samples", "2", "--T", "0.4", "--dt", "0.01", "--executor", "serial",
                 "--out", str(out)]) == 0
    captured = capsys.readouterr()
    best = load_config(out / "proposed" / "best.toml")
    ranked = read_csv_exact(out / "proposed" / "ranked.csv")
    assert best["tune"]["candidate"] == int(ranked["candidate"].iloc[0])
    loop = ta.build_example("example2", "proposed", batch=2, overrides=best["parameters"])  # the winner's set
    result = ta.simulate(loop, 0.4, 0.005, transient=best["run"]["transient"], path="fused")
    half = result.metrics_frame()["rms_z1"].iloc[0]
    assert best["tune"]["score_half_dt"] == pytest.approx(half, rel=1e-12)
    assert best["tune"]["error"] == pytest.approx(abs(ranked["score"].iloc[0] - half), rel=1e-9, abs=1e-15)
    md = (out / "proposed" / "ranked.md").read_text()
    assert f"candidate {best['tune']['candidate']} alone, its run at dt = 0.01 against a re-run at dt/2" in md
    assert "numerical error <=" not in md  # not the probe's candidate-0 figure
    assert "The winner's numerical error" in captured.out


@pytest.mark.parametrize("extra, message", [
    (["--max-tv", "-1"], "--max-tv -1.0: expected a finite number >= 0"),
    (["--max-frac-sat", "1.5"], "--max-frac-sat 1.5: expected a share in [0, 1]"),
    (["--objective", "median"], "--objective 'median': expected one of"),
    (["--objective", "q90", "--population", "0"], "--population 0: expected an integer >= 1"),
    (["--population", "4"], "--population 4: only with a population objective"),
])
def test_bad_input_is_refused_before_any_work(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    assert main(["tune", "example2", "--samples", "2", "--T", "1", *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_reproduce_comparison_caption_names_each_winners_error(tmp_path):
    from types import SimpleNamespace

    from torch_adaptive.studies._reproduce import winner_errors

    (tmp_path / "proposed").mkdir()
    (tmp_path / "proposed" / "best.toml").write_text('example = "example2"\n[tune]\nerror = 1.5e-05\n'
                                                     'error_rel = 5e-05\n')
    plans = {"proposed": SimpleNamespace(out_dir=tmp_path / "proposed"),
             "multi_nussbaum": SimpleNamespace(out_dir=tmp_path / "multi_nussbaum")}  # no best.toml: left out
    assert winner_errors(plans) == ("; each winner's own numerical error (|change of rms_z1| from its run at dt to "
                                    "a re-run at dt/2): "
                                    "proposed 1.5e-05 (relative 5e-05)")
    assert winner_errors({"proposed": SimpleNamespace()}) == ""


def test_a_failed_winner_re_run_loses_none_of_the_search(tmp_path, monkeypatch, capsys):
    """The search's outputs are written when the winner's dt/2 re-run fails; the caption and best.toml say the
    error was not measured, and stderr says why."""
    import time

    from torch_adaptive.studies import _tuning
    from torch_adaptive.studies._pipeline import finish_tuning
    from torch_adaptive.studies._sweep import run_sweep

    plan = plan_tuning("example2", "proposed", 2, tmp_path, run=default_run("example2", t_end=0.4, dt=0.04))
    outcome = run_sweep(plan.tasks, progress=False)

    def broken(*args, **kwargs):
        raise RuntimeError("the worker died")

    monkeypatch.setattr(_tuning, "winner_error", broken)
    code, written = finish_tuning(plan, outcome, time.perf_counter(), quiet=True)
    assert code == 0 and {p.name for p, _ in written} >= {"ranked.csv", "ranked.md", "best.toml"}
    assert "The winner's numerical error was not measured." in (plan.out_dir / "ranked.md").read_text()
    best = load_config(plan.out_dir / "best.toml")
    assert "error" not in best["tune"] and best["tune"]["candidate"] in (0, 1)
    assert "the winner's re-run at dt/2 failed (RuntimeError: the worker died)" in capsys.readouterr().err
