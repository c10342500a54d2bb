"""Populations, ablations, design searches and their commands (torch_adaptive.studies, commands ablate / tune /
reproduce). Studies are tiny: Example 2, T = 1 min at dt = 1e-2 (100 steps), Example 1, T = 0.5 s."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from torch_adaptive.cli import main
from torch_adaptive.design._config import load_config
from torch_adaptive.design._examples import build_example, get_example
from torch_adaptive.design._examples import resolve_config as resolve
from torch_adaptive.design._population import POPULATIONS, sample_population
from torch_adaptive.design._variants import VARIANTS
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies._ablation import collect_ablation, plan_ablation
from torch_adaptive.studies._sweep import default_run, read_csv_exact, run_sweep, study_transient
from torch_adaptive.studies._tuning import (
    SEARCH_SPACE,
    design_parameters,
    draw_candidates,
    load_tuned,
    rank_candidates,
    unit_samples,
)

RUN2 = default_run("example2", t_end=1.0)
RUN1 = default_run("example1", t_end=0.5)
# Tolerance of "plant 0 equals simulate": the study runs plant 0 in a batch, simulate alone; the
# simulator's node reductions may round differently at B = 1 (last bits), nothing else differs.
PLANT0_RTOL = 1e-12


# ------------------------------------------------------------------------------------------- population
def test_population_plant0_nominal_bounds_signs_determinism():
    nominal = get_example("example1").defaults()
    pop = sample_population("example1", 64, 5, nominal, dt=1e-3)
    spec = POPULATIONS["example1"]
    first = pop.iloc[0]
    for name in spec.columns:
        assert first[name] == nominal[name]  # plant 0 is the nominal plant, exactly
    rest = pop.iloc[1:]
    for name in spec.scaled:
        ratio = rest[name].abs() / abs(nominal[name])
        assert ratio.between(0.8, 1.2).all(), name  # +-20 %
        assert ratio.max() - ratio.min() > 0.2  # and actually spread
    for name in spec.signed:  # unknown control directions: both signs occur
        assert (rest[name] > 0).any() and (rest[name] < 0).any(), name
    for name, width in spec.initial_offset.items():
        assert (rest[name] - nominal[name]).abs().le(width).all()
    tau = rest["tau"] / nominal["tau"]
    assert tau.between(0.5, 1.5).all() and (rest["tau"] >= 2e-3).all()
    again = sample_population("example1", 64, 5, nominal, dt=1e-3)
    pd.testing.assert_frame_equal(pop, again, check_exact=True)  # determinism for a seed
    small = sample_population("example1", 10, 5, nominal, dt=1e-3)
    pd.testing.assert_frame_equal(small, pop.iloc[:10], check_exact=True)  # a plant's draws: (seed, index) only
    other = sample_population("example1", 10, 6, nominal, dt=1e-3)
    assert not other.iloc[1:].equals(small.iloc[1:])


def test_population_example2_and_delay_floor():
    nominal = dict(get_example("example2").defaults(), tau=0.01)  # tau * U(0.5, 1.5) may fall below dt
    pop = sample_population("example2", 32, 0, nominal, dt=1e-2)
    assert pop["tau"].iloc[0] == 0.01  # the nominal plant keeps its own delay
    assert (pop["tau"].iloc[1:] >= 0.01).all() and (pop["tau"].iloc[1:] == 0.01).any()  # floor dt (binds)
    assert (pop[["x0_1", "x0_2"]] > 0).all().all()  # concentrations stay positive
    for name in POPULATIONS["example2"].scaled:
        assert (pop[name].iloc[1:] / nominal[name]).between(0.8, 1.2).all()
    assert "t_step" not in pop.columns
    with pytest.raises(ValueError, match="plants"):
        sample_population("example2", 0, 0, nominal, dt=1e-2)


def test_study_transient():
    assert study_transient(10.0, 40.0) == 10.0
    assert study_transient(5.0, 0.5) == 0.125  # short horizon: T / 4
    assert default_run("example2").dt == 1e-2 and default_run("example1").dt == 1e-3
    with pytest.raises(ValueError, match="whole number"):
        default_run("example2", t_end=1.005)


# -------------------------------------------------------------------------------------------- ablation
def _assert_close(study_value, direct_value, name):
    if math.isnan(direct_value):
        assert math.isnan(study_value), name
    else:
        assert study_value == pytest.approx(direct_value, rel=PLANT0_RTOL, abs=1e-300), name


# Example 2 over half a minute (50 steps, ~3 delays; was RUN2's 1 min): no_dsc's forward-mode step (~10x the cost)
# made this the file's slowest case; plant 0 of the study against a direct run is an identity at any horizon.
@pytest.mark.parametrize(("example", "variants", "run", "sets"), [
    ("example2", ("proposed", "multi_nussbaum", "no_dsc"), default_run("example2", t_end=0.5), {}),
    ("example1", ("proposed",), RUN1, {"K": 5.0}),
])
def test_plant0_equals_simulate(tmp_path, example, variants, run, sets):
    plan = plan_ablation(example, tmp_path, variants=list(variants), n_plants=3, seed=0, base=sets, run=run,
                         chunk_size=3)
    frame = collect_ablation(plan, run_sweep(plan.all_tasks, progress=False))
    for variant in variants:
        direct = simulate(build_example(example, variant, batch=1, overrides=sets), run.t_end, run.dt,
                          transient=run.transient).metrics_frame().iloc[0]
        row = frame[(frame["variant"] == variant) & (frame["plant"] == 0)].iloc[0]
        assert bool(row["bounded"]) == bool(direct["bounded"])
        for name in direct.index.drop(["plant", "bounded"]):
            _assert_close(float(row[name]), float(direct[name]), f"{variant}: {name}")
        assert not frame[(frame["variant"] == variant) & (frame["plant"] == 1)]["rms_z1"].eq(row["rms_z1"]).all()


# ---------------------------------------------------------------------------------------------- tuning
def test_design_parameters():
    assert design_parameters("proposed") == ("K", "C_1", "C_2", "pi_2", "sigma", "gamma_s1", "gamma_1", "gamma_2",
                                             "gamma_S", "gamma_H", "beta", "vartheta")
    assert design_parameters("multi_nussbaum") == ("K", "K_2", "C_1", "C_2", "pi_2", "sigma", "gamma_s1", "gamma_2")
    assert "K_2" in design_parameters("nussbaum_last_step") and "vartheta" not in design_parameters(
        "nussbaum_last_step")
    assert "sigma" not in design_parameters("no_sigma")
    assert "pi_2" not in design_parameters("no_dsc")
    assert "gamma_S" not in design_parameters("no_delay_comp") and "gamma_S" not in design_parameters("exact_hdot")
    assert "beta" not in design_parameters("no_lambda")
    for variant in VARIANTS:  # every variant can be tuned
        assert set(design_parameters(variant)) <= set(SEARCH_SPACE)


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_candidates_ranges_pairing_determinism(method):
    nominal = get_example("example2").defaults()
    a = draw_candidates("proposed", 33, 4, nominal, method)
    b = draw_candidates("multi_nussbaum", 33, 4, nominal, method)
    for name in design_parameters("proposed"):
        assert a[name].iloc[0] == nominal[name]  # candidate 0: the example's own set
        lo, hi = SEARCH_SPACE[name]
        assert a[name].iloc[1:].between(lo, hi).all()
    shared = set(design_parameters("proposed")) & set(design_parameters("multi_nussbaum"))
    assert shared == {"K", "C_1", "C_2", "pi_2", "sigma", "gamma_s1", "gamma_2"}
    for name in shared:  # paired searches: identical draws of the shared parameters
        np.testing.assert_array_equal(a[name].to_numpy(), b[name].to_numpy())
    assert not np.array_equal(a["K"].to_numpy()[1:], a["C_1"].to_numpy()[1:])  # columns differ
    pd.testing.assert_frame_equal(a, draw_candidates("proposed", 33, 4, nominal, method), check_exact=True)
    assert not draw_candidates("proposed", 33, 5, nominal, method).equals(a)
    logs = np.log(a["K"].iloc[1:] / 0.5) / np.log(200 / 0.5)  # log-uniform: unit values spread over [0, 1)
    assert logs.min() < 0.15 and logs.max() > 0.85


def test_latin_hypercube_is_stratified():
    points = unit_samples(16, 3, "lhs")
    for column in points.T:
        assert sorted(np.floor(column * 16).astype(int)) == list(range(16))
    with pytest.raises(ValueError, match="method"):
        unit_samples(4, 0, "grid")


def test_rank_candidates_failures_last():
    frame = pd.DataFrame(dict(candidate=[0, 1, 2, 3, 4], bounded=[True, False, True, True, True],
                              rms_z1=[0.3, 0.01, math.nan, 0.1, 0.3]))
    ranked = rank_candidates(frame)
    assert ranked["candidate"].tolist() == [3, 0, 4, 1, 2]  # ties by index; diverged / NaN last
    assert ranked["rank"].tolist() == [1, 2, 3, 4, 5]
    assert math.isinf(ranked["score"].iloc[-1])


# -------------------------------------------------------------------------------------------- commands
# The step of the command chain below: the one --accuracy's default (1e-3) chooses for Example 2 proposed at T = 1
# (probed 0.05, 0.025, 0.01, 0.005). The first tune searches it (the command's own step search, end to end, checked
# below to give this step); the later commands are given it, so their runs are those of the default without three
# more searches (about half of this test's time; ablate's search is tested by test_accuracy.py).
CHAIN_DT = 0.005


def test_tune_then_simulate_and_ablate_with_the_best_set(tmp_path, capsys):
    tuned = tmp_path / "tuned"
    for variant, step in (("proposed", []), ("multi_nussbaum", ["--dt", str(CHAIN_DT)])):
        code = main(["tune", "example2", "--samples", "3", "--variant", variant, "--T", "1", *step,
                     "--executor", "serial", "--out", str(tuned)])
        assert code == 0
    assert load_config(tuned / "proposed" / "best.toml")["run"]["dt"] == CHAIN_DT  # chosen by the search
    ranked = read_csv_exact(tuned / "proposed" / "ranked.csv")
    assert sorted(ranked["candidate"]) == [0, 1, 2] and ranked["rank"].tolist() == [1, 2, 3]
    best = load_config(tuned / "proposed" / "best.toml")
    assert best["example"] == "example2" and best["variant"] == "proposed"
    assert best["parameters"]["K"] == ranked["K"].iloc[0]
    resolve("example2", best, {})  # accepted as a configuration
    sim_out = tmp_path / "sim"
    assert main(["simulate", "--config", str(tuned / "proposed" / "best.toml"), "--T", "0.2", "--no-figures",
                 "--no-progress", "--out", str(sim_out)]) == 0
    params = load_tuned(tuned, "example2", ["proposed", "multi_nussbaum", "no_sigma"])
    assert set(params) == {"proposed", "multi_nussbaum"}  # no_sigma was not tuned: keeps the example's set
    assert params["multi_nussbaum"]["K_2"] == load_config(tuned / "multi_nussbaum" / "best.toml")["parameters"]["K_2"]
    out = tmp_path / "ablate"
    code = main(["ablate", "example2", "--variants", "proposed", "no_sigma", "--plants", "2", "--T", "1",
                 "--dt", str(CHAIN_DT), "--tuned", str(tuned), "--executor", "serial", "--out", str(out)])
    assert code == 0
    for name in ("per_plant.csv", "summary.md", "summary.csv", "summary.tex", "manifest.json", "config.toml",
                 "figures/box_rms_z1.png", "figures/nominal_trajectories.png"):
        assert (out / name).exists(), name
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 0
    assert manifest["config"]["ablation"]["tuned"]["proposed"]["K"] == best["parameters"]["K"]
    per_plant = read_csv_exact(out / "per_plant.csv")
    assert len(per_plant) == 4 and {"variant", "plant", "tau", "kr1", "rms_z1", "bounded"} <= set(per_plant)
    capsys.readouterr()
    # the written config.toml replays the study: same plants, variants, seed; every chunk is reused
    assert main(["ablate", "--config", str(out / "config.toml"), "--tuned", str(tuned), "--executor", "serial",
                 "--out", str(out)]) == 0
    assert "0 chunks computed, 2 reused" in capsys.readouterr().out
    pd.testing.assert_frame_equal(read_csv_exact(out / "per_plant.csv"), per_plant, check_exact=True)
    with pytest.raises(ValueError, match="tuned for"):
        load_tuned(tuned, "example1", ["proposed"])


@pytest.mark.parametrize("argv", [
    ["ablate", "example2", "--variants", "no_such_variant"],
    ["ablate", "example2", "--plants", "0"],
    ["ablate", "example2", "--set", "K"],
    ["ablate", "example2", "--set", "no_such_parameter=1"],
    ["ablate", "example2", "--config", "/no/such/file.toml"],
    ["ablate", "example2", "--tuned", "/no/such/folder"],
    ["ablate", "example2", "--T", "1.005"],
    ["ablate", "example2", "--executor", "cluster"],
    ["ablate", "example3"],
    ["tune", "example2", "--samples", "0"],
    ["tune", "example2", "--samples", "4", "--variant", "no_such_variant"],
    ["tune", "example2", "--samples", "4", "--method", "grid"],
    ["tune", "example2"],
    ["reproduce", "--workers", "0"],
])
def test_bad_arguments_exit_2_before_any_work(tmp_path, capsys, argv):
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "error" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("example", ["example1", "example2"])
def test_experiment_configs(example):
    """experiments/{ablation,tune}_<example>.toml: the studies of reproduce's full mode, accepted as configs."""
    import argparse

    from torch_adaptive.commands.tune import resolve_study, study_table
    from torch_adaptive.studies._tuning import plan_tuning

    root = Path(__file__).resolve().parents[1] / "experiments"
    args = argparse.Namespace(example=None, config=str(root / f"ablation_{example}.toml"), sets=[], T=None, dt=None)
    setup = resolve_study(args)
    table = study_table(setup.config, "ablation", args.config)
    assert table["variants"] == list(VARIANTS) and setup.config["run"]["plants"] == 64
    assert setup.run.dt == default_run(example).dt and setup.run.t_end == get_example(example).t_end
    plan = plan_ablation(example, "unused", variants=table["variants"], n_plants=setup.config["run"]["plants"],
                         seed=table["seed"], base=setup.overrides, run=setup.run)
    assert len(plan.all_tasks) == len(VARIANTS)  # one chunk of 64 plants a variant
    args.config = str(root / f"tune_{example}.toml")
    setup = resolve_study(args)
    table = study_table(setup.config, "tune", args.config)
    assert table == {"samples": 256, "seed": 0, "method": "sobol"} and setup.overrides == {}
    plan_tuning(example, setup.config["variant"], table["samples"], "unused", seed=table["seed"], run=setup.run)


def test_reproduce_index(tmp_path):
    from torch_adaptive.commands.reproduce import QUICK, Step, write_index

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "t.md").write_text("x")
    steps = [Step("examples", entries=[(tmp_path / "a" / "t.md", "a table")]),
             Step("benchmarks", status="skipped", note="torch_adaptive.benchmarks._bench is not installed")]
    index = write_index(tmp_path, steps, QUICK, quick=True, seed=0, wall_s=12.0)
    text = index.read_text()
    assert "- [a/t.md](a/t.md): a table" in text
    assert "| benchmarks | skipped (torch_adaptive.benchmarks._bench is not installed) |" in text
    assert "--quick" in text


def test_import_does_not_pull_matplotlib_or_dask():
    """(scipy is not checked: torchdiffeq, a dependency, imports it when it is installed.)"""
    import subprocess
    import sys

    code = ("import sys, torch_adaptive, torch_adaptive.studies, torch_adaptive.commands.ablate, "
            "torch_adaptive.commands.tune, torch_adaptive.commands.reproduce; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'dask', 'distributed')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stdout + proc.stderr

