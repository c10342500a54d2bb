"""``tune --refine`` (issue 15 item 3): the refined sets are re-scored by the search's own scoring code, the
refinement sees the search's plants and per-plant values, the plant-step account against a hand count, the
constraints rank a violating refined set out of the feasible tier, the flags (and bad input refused before any
work), and experiments/refine_vs_search.py --quick. Runs are tiny: 4 candidates, 2 plants, T = 0.8 (20 steps).
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from torch_adaptive.cli import main
from torch_adaptive.design._config import load_config
from torch_adaptive.studies import _refine, _tuning
from torch_adaptive.studies._sweep import default_run, open_executor, run_sweep
from torch_adaptive.studies._tuning import (
    Constraints,
    Refinement,
    collect_tuning,
    parse_objective,
    plan_tuning,
    score_candidates,
)

ROOT = Path(__file__).resolve().parents[1]


def _search(tmp_path, refinement, constraints=None, samples=4, plants=2, objective="q90"):
    objective = parse_objective(objective, None if objective == "nominal" else plants)
    plan = plan_tuning("example2", "proposed", samples, tmp_path, run=default_run("example2", t_end=0.8, dt=0.04),
                       objective=objective, constraints=constraints or Constraints())
    plan.refinement = refinement
    with open_executor("serial", 1) as executor:
        outcome = run_sweep(plan.tasks, executor, progress=False)
    return plan, outcome


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
    """A 4-candidate q90 search on 2 plants, its 2 best refined by 2 Adam steps; the calls recorded."""
    calls = {"score": [], "refine": []}
    patch = pytest.MonkeyPatch()
    real_score, real_refine = _tuning.score_candidates, _refine.refine

    def score(plan, parameters, **kwargs):
        out = real_score(plan, parameters, **kwargs)
        calls["score"].append((list(parameters), kwargs, out))
        return out

    def refine(*args, **kwargs):
        out = real_refine(*args, **kwargs)
        calls["refine"].append((args, kwargs, out))
        return out

    patch.setattr(_tuning, "score_candidates", score)
    patch.setattr(_refine, "refine", refine)
    try:
        plan, outcome = _search(tmp_path_factory.mktemp("refined"), Refinement(steps=2, starts=2, lr=0.1))
        ranked = collect_tuning(plan, outcome)
    finally:
        patch.undo()
    search = _tuning.rank_candidates(_tuning.score_runs(plan, outcome.frame_of(plan.tasks)), plan.constraints,
                                     plan.objective)
    return plan, ranked, search, calls


def test_refined_rows_are_rescored_by_the_search_code(refined):
    plan, ranked, search, calls = refined
    (params, kwargs, scored), = calls["score"]  # one call: the refined sets, numbered after the search's
    assert kwargs == {"numbers": [4, 5]}
    rows = ranked[ranked["refined"]].sort_values("candidate")
    assert rows["candidate"].tolist() == [4, 5] and len(ranked) == 6
    assert np.array_equal(rows["score"].to_numpy(), scored.sort_values("candidate")["score"].to_numpy())
    # the starts: the 2 best feasible candidates of the search, in rank order
    assert rows["refined_from"].tolist() == search[search["feasible"]]["candidate"].head(2).tolist()
    # re-scoring a refined set again, and a search row, by score_candidates gives their table values bit for bit
    again = score_candidates(plan, [params[0]], numbers=[4])
    assert float(again["score"].iloc[0]) == float(rows["score"].iloc[0])
    first = search.iloc[0]
    own = score_candidates(plan, [{n: float(first[n]) for n in plan.parameters}])
    assert float(own["score"].iloc[0]) == float(first["score"])
    # the search rows keep their scores; refined = False
    kept = ranked[~ranked["refined"]].set_index("candidate")["score"].sort_index()
    assert np.array_equal(kept.to_numpy(), search.set_index("candidate")["score"].sort_index().to_numpy())


def test_the_refinement_sees_the_search_plants_and_values(refined):
    plan, ranked, search, calls = refined
    (args, kwargs, result), = calls["refine"]
    assert kwargs["metric"] == "rms_z1_late" and kwargs["objective"] == "smooth_max"  # q90: a soft maximum
    assert kwargs["plants"] is plan.population and kwargs["steps"] == 2
    runs = plan.runs  # the search's per-plant values (population.csv)
    start0 = result.history[(result.history["start"] == 0) & (result.history["iteration"] == 0)].iloc[0]
    first = int(search[search["feasible"]]["candidate"].iloc[0])
    late = runs[runs["candidate"] == first]["rms_z1_late"].to_numpy()  # (M,)
    # iteration 0 of start 0 is the start itself on the same plants: its mean over them, by a second code path
    assert start0["mean_rms_z1"] == pytest.approx(late.mean(), rel=1e-9)
    # the parameters refined: every searched one that is per-plant and positive; the others held at the start's
    assert set(kwargs["names"]) | set(kwargs["hold"]) == set(plan.parameters)


def test_budget_against_a_hand_count(refined):
    plan, ranked, search, calls = refined
    # K = 0.8 / 0.04 = 20 steps, M = 2 plants: a candidate-run is 40 plant-steps
    # search: 4 candidates x 40 = 160; descent: 2 starts x 40 = 80 a pass, 2 gradients x 3.1 + 1 final = 7.2
    # passes = 576; re-scoring 2 x 40 = 80; total 816
    assert plan.budget == {"search": 160, "refine": 576, "rescore": 80, "gradient_cost": 3.1, "starts": 2,
                           "total": 816}
    record = plan.record()
    assert record["budget"]["total"] == 816 and record["refine"]["steps"] == 2
    assert "search 160, refinement 576 (a gradient counted as 3.1 forward passes), re-scoring 80, total 816" in (
        _tuning.budget_caption(plan))


def test_constraints_rank_a_violating_refined_set_out_of_the_feasible_tier(tmp_path):
    plan, outcome = _search(tmp_path, None)
    search = collect_tuning(plan, outcome)
    limit = float(search["tv_u_max"].iloc[0]) * 1.0000001  # the best candidate just meets it
    plan, outcome = _search(tmp_path / "c", Refinement(steps=2, starts=1, lr=0.3), Constraints(max_tv=limit))
    ranked = collect_tuning(plan, outcome)
    tv = ranked["tv_u_max"].to_numpy(dtype=float)
    ok = ranked["failed_plants"].to_numpy() == 0
    assert (ranked["feasible"].to_numpy() == (ok & (tv <= limit))).all()  # refined rows included
    tiers = np.where(ranked["feasible"], 0, np.where(ok, 1, 2))
    assert (np.diff(tiers) >= 0).all()  # feasible rows first
    row = ranked[ranked["refined"]].iloc[0]
    assert row["feasible"] == (row["tv_u_max"] <= limit)


def test_nominal_objective_refines_on_the_nominal_plant(tmp_path, monkeypatch):
    seen = []
    real = _refine.refine
    monkeypatch.setattr(_refine, "refine", lambda *a, **k: seen.append(k) or real(*a, **k))
    plan, outcome = _search(tmp_path, Refinement(steps=1, starts=1), objective="nominal")
    ranked = collect_tuning(plan, outcome)
    (kwargs,) = seen
    assert kwargs["objective"] == "mean" and kwargs["metric"] == "rms_z1" and kwargs["plants"] is None
    row = ranked[ranked["refined"]].iloc[0]
    again = score_candidates(plan, [{n: float(row[n]) for n in plan.parameters}], numbers=[4])
    assert float(again["rms_z1"].iloc[0]) == float(row["rms_z1"]) == float(row["score"])
    # K = 20, M = 1: search 4 x 20; descent 20 x (3.1 + 1) = 82; re-scoring 20
    assert plan.budget["search"] == 80 and plan.budget["refine"] == 82 and plan.budget["total"] == 182


def test_no_feasible_start_refines_nothing(tmp_path):
    plan, outcome = _search(tmp_path, Refinement(steps=1, starts=2), Constraints(max_tv=0.0))
    ranked = collect_tuning(plan, outcome)
    assert not ranked["refined"].any() and plan.budget["refine"] == 0 and plan.budget["total"] == 160


@pytest.mark.parametrize("extra, message", [
    (["--refine", "adam", "--refine-steps", "-1"], "--refine-steps -1: expected an integer >= 1"),
    (["--refine", "sgd"], "--refine 'sgd': expected one of ['adam']"),
    (["--refine", "adam", "--refine-starts", "0"], "--refine-starts 0: expected an integer >= 1"),
    (["--refine", "adam", "--refine-lr", "0"], "--refine-lr 0.0: expected a finite number > 0"),
    (["--refine-steps", "3"], "--refine-steps: only with --refine adam"),
])
def test_bad_refine_input_is_refused_before_any_work(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    assert main(["tune", "example2", "--samples", "2", "--T", "1", *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_tune_refine_through_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["tune", "example2", "--samples", "3", "--T", "0.8", "--dt", "0.04", "--objective", "q90",
                 "--population", "2", "--refine", "adam", "--refine-steps", "1", "--refine-starts", "1",
                 "--refine-lr", "0.1", "--executor", "serial", "--out", str(out)]) == 0
    folder = out / "proposed"
    md = (folder / "ranked.md").read_text()
    # K = 20, M = 2: search 3 x 40 = 120; descent 40 x (3.1 + 1) = 164; re-scoring 40; total 324
    assert "search 120, refinement 164 (a gradient counted as 3.1 forward passes), re-scoring 40, total 324" in md
    assert "| refined" in md
    config = load_config(folder / "config.toml")  # the record replays (the keys are known)
    assert config["tune"]["budget"]["total"] == 324 and config["tune"]["refine"]["lr"] == 0.1
    import json

    manifest = json.loads((folder / "manifest.json").read_text())
    assert '"total": 324' in json.dumps(manifest)
    best = load_config(folder / "best.toml")
    assert isinstance(best["tune"]["refined"], bool)


def test_refine_vs_search_quick(tmp_path):
    spec = importlib.util.spec_from_file_location("refine_vs_search", ROOT / "experiments" / "refine_vs_search.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.refine_steps(256, 16, 1) == 14  # 16 + 3.1 x 14 + 1 + 1 = 61.4 <= 64 < 16 + 3.1 x 15 + 2
    assert module.main(["--quick", "--out", str(tmp_path), "--examples", "example2,example1"]) == 0
    import pandas as pd

    frame = pd.read_csv(tmp_path / "refinement.csv")
    assert len(frame) == 4 and set(frame["arm"]) == {"search", "search+refine"}
    small = frame[frame["arm"] == "search+refine"]
    assert (small["budget_share"] <= 0.25).all() and (small["refine_steps"] >= 1).all()
    # the budget share by hand: 48 x M K against 4 M K + (3.1 + 1) M K + M K = 9.1 M K
    assert small["budget_share"].to_numpy() == pytest.approx(9.1 / 48, rel=1e-6)
    assert math.isfinite(small["q90_rms_z1_late"].iloc[0])
    assert "goal (>= 2 x at <= 25 %)" in (tmp_path / "refinement.md").read_text()
