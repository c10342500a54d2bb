"""Margin maps (torch_adaptive.studies._margins, ``torch-adaptive margins``): grid, rows, cells, summaries.

Runs are tiny: Example 1 at T = 0.2 s, Example 2 at T = 0.4 min, 2 plants a cell.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import torch

from torch_adaptive.design._examples import build_example, get_example
from torch_adaptive.design._population import sample_population
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies._margins import (
    MarginGrid,
    collect_margins,
    parse_axis,
    plan_margins,
    summarize_cells,
    write_margins,
)
from torch_adaptive.studies._sweep import SerialExecutor, StudyRun, run_sweep


@pytest.mark.parametrize("text, expected", [("1:100:3", (1.0, 10.0, 100.0)), ("0.5:8:5", (0.5, 1.0, 2.0, 4.0, 8.0)),
                                            ("2:2:1", (2.0,))])
def test_parse_axis_is_geometric(text, expected):
    assert parse_axis(text, "--tau-scale") == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("text, needle", [("1:2", "LO:HI:N"), ("a:2:3", "LO:HI:N"), ("0:2:3", "0 < LO <= HI"),
                                          ("3:2:3", "0 < LO <= HI"), ("1:2:1", "N >= 2"), ("1:inf:3", "finite")])
def test_parse_axis_rejects(text, needle):
    with pytest.raises(ValueError, match="--u-max") as err:
        parse_axis(text, "--u-max")
    assert needle in str(err.value)


def _plan(tmp_path, example="example1", **kw):
    t_end, dt = (0.2, 0.005) if example == "example1" else (0.4, 0.01)
    run = StudyRun(T=t_end, dt=dt, transient=t_end / 4, record_every=dt)
    grid = kw.pop("grid", MarginGrid((0.5, 1.0), (10.0, 40.0) if example == "example1" else (10.0, 40.0)))
    return plan_margins(example, tmp_path / example, grid=grid, n_plants=2, seed=3, run=run, chunk_size=3, **kw)


def test_rows_scale_every_delay_and_set_the_limits(tmp_path):
    plan = _plan(tmp_path)
    nominal = get_example("example1").defaults()
    population = sample_population("example1", 2, 3, nominal, dt=0.0)
    rows = plan.rows
    assert len(rows) == 4 * 2 and list(rows["row"]) == list(range(8))
    assert list(rows["cell"]) == [0, 0, 1, 1, 2, 2, 3, 3] and list(rows["plant"]) == [0, 1] * 4
    for _, r in rows.iterrows():  # tau_b -> s tau_b exactly; Example 1's limits are symmetric: [-u, u]
        assert r["tau"] == population["tau"][r["plant"]] * r["tau_scale"]
        assert r["u_max"] == r["u_limit"] and r["u_min"] == -r["u_limit"]
    assert rows.loc[0, "tau"] == 0.5 * nominal["tau"]  # plant 0 is the nominal plant
    assert sum(t.size for t in plan.tasks["proposed"]) == 8 and len(plan.tasks["proposed"]) == 3  # chunks of 3


def test_one_sided_limits_keep_u_min(tmp_path):
    plan = _plan(tmp_path, "example2")
    assert "u_min" not in plan.tasks["proposed"][0].sampled and not plan.symmetric
    assert set(plan.rows["u_max"]) == {10.0, 40.0}
    with pytest.raises(ValueError, match="u_min = 0"):
        _plan(tmp_path, "example2", grid=MarginGrid((1.0,), (0.0,)))  # a limit at u_min = 0: an empty range


def test_a_step_longer_than_a_scaled_delay_is_refused_before_any_work(tmp_path):
    run = StudyRun(T=1.0, dt=0.05, transient=0.25, record_every=0.05)
    with pytest.raises(ValueError, match="dt"):
        plan_margins("example1", tmp_path, grid=MarginGrid((0.1,), (10.0,)), n_plants=2, run=run)


def test_bad_plan_arguments(tmp_path):
    with pytest.raises(ValueError, match="--variants"):
        _plan(tmp_path, variants=("nope",))
    with pytest.raises(ValueError, match="--plants"):
        plan_margins("example1", tmp_path, n_plants=0)


def test_a_cell_row_equals_a_direct_simulation_of_that_plant(tmp_path):
    """Independent check: the sweep's row = ``simulate`` of the same plant built by hand, to 1e-12."""
    plan = _plan(tmp_path)
    outcome = run_sweep(plan.all_tasks, SerialExecutor(), progress=False)
    assert not outcome.failures
    frame = collect_margins(plan, outcome)
    assert len(frame) == 8 and set(frame.columns) >= {"cell", "plant", "tau_scale", "u_limit", "rms_z1", "bounded"}
    row = plan.rows.iloc[5]  # cell 2 (s = 1, u = 10), plant 1
    names = [c for c in plan.tasks["proposed"][0].sampled]
    overrides = {n: torch.tensor([float(row[n])] * 2, dtype=torch.float64) for n in names}
    loop = build_example("example1", "proposed", batch=2, overrides=overrides)
    direct = simulate(loop, plan.run.t_end, plan.run.dt, transient=plan.run.transient, record_every=None,
                      path="fused").metrics_frame().iloc[0]
    swept = frame[frame["row"] == 5].iloc[0]
    for metric in ("rms_z1", "max_z1", "tv_u", "int_u2", "peak_zeta"):
        assert swept[metric] == pytest.approx(direct[metric], rel=1e-12, abs=1e-14), metric
    written = write_margins(plan, frame)
    names_written = {p.name for p, _ in written}
    assert names_written == {"margins.md", "margins.png", "cells.csv", "per_plant.csv"}
    text = (plan.out_dir / "margins.md").read_text()
    assert "Wilson 95 %" in text and "u ≤ 40" in text and "paper's operating point is s = 1, u = 10" in text


def test_summarize_cells_by_hand():
    """Two cells of 4 plants: counts, the Wilson interval, the median among bounded, n/a when none is bounded."""
    frame = pd.DataFrame({
        "variant": ["a"] * 8, "cell": [0] * 4 + [1] * 4, "plant": [0, 1, 2, 3] * 2,
        "tau_scale": [1.0] * 4 + [2.0] * 4, "u_limit": [10.0] * 8,
        "bounded": [True, True, False, True] + [False] * 4,
        "rms_z1_late": [0.1, 0.3, math.nan, 0.2] + [math.nan] * 4})
    cells = summarize_cells(frame).set_index("cell")
    assert cells.loc[0, "failed"] == 1 and cells.loc[0, "failure_rate"] == 0.25
    p, n, z = 0.25, 4, 1.959963984540054  # Wilson by hand
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (
        1 + z * z / n)
    assert cells.loc[0, "failure_lo"] == pytest.approx(centre - half) and cells.loc[0, "failure_hi"] == pytest.approx(
        centre + half)
    assert cells.loc[0, "median_rms_z1_late"] == pytest.approx(0.2) and cells.loc[0, "n_bounded"] == 3
    assert cells.loc[0, "nominal_rms_z1_late"] == 0.1
    assert cells.loc[1, "failure_rate"] == 1.0 and cells.loc[1, "failure_hi"] == 1.0
    assert np.isnan(cells.loc[1, "median_rms_z1_late"]) and np.isnan(cells.loc[1, "nominal_rms_z1_late"])
