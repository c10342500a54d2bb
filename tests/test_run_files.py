"""Config files that reproduce their run (issue 9, items 4-8): strict configs with a did-you-mean, T_tr and the
simulator path recorded, simulate's T_tr rule, --out checked before the work, ablate's step against the delays.

Horizons are a few hundred steps at most (Example 2: T = 0.2 min at dt = 2e-3, or T = 1 min at dt = 1e-2).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
from pathlib import Path

import pandas as pd
import pytest

from torch_adaptive.cli import main
from torch_adaptive.design._config import TABLE_KEYS, check_layout, load_config, recorded_path
from torch_adaptive.design._examples import resolve_config as resolve
from torch_adaptive.studies._ablation import check_delays, plan_ablation, population_delays
from torch_adaptive.studies._pipeline import resolve_transient
from torch_adaptive.studies._sweep import default_run, read_csv_exact, study_transient

REPO = Path(__file__).resolve().parents[1]
T_SHORT = "0.2"  # Example 2: 100 steps of dt = 2e-3 min; the example's T_tr = 10 min is >= T


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _simulate(out: Path, *extra: str) -> list[str]:
    return ["simulate", *extra, "--no-figures", "--no-progress", "--out", str(out)]


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a simulation or a study's probe starts (the checks must come first)."""
    import importlib

    def work(*args, **kwargs):
        raise AssertionError("the work started before the check")

    # by module (the package's ``simulate`` attribute is the function, not the module)
    for module, name in (("torch_adaptive.sim._simulate", "simulate"),
                         ("torch_adaptive.studies._accuracy", "choose_step"),
                         ("torch_adaptive.studies._sweep", "run_sweep")):
        monkeypatch.setattr(importlib.import_module(module), name, work)


# ------------------------------------------------------------------------- item 4: strict configs
@pytest.mark.parametrize("text, needle", [
    ('[paramters]\nK = 5.0\n', "unknown table [paramters] (did you mean [parameters]?)"),
    ('varient = "no_dsc"\n', "unknown key 'varient' (did you mean variant?)"),
    ("T = 4.0\n", "did you mean [run] T?"),  # a [run] key at the top level
    ("[run]\ntransiant = 1.0\n", "unknown key 'transiant' in [run] (did you mean transient?)"),
    ("[accuracy]\nrell = 1e-3\n", "did you mean rel?"),
    ("[tune]\nsampels = 8\n", "did you mean samples?"),
    ('[ablation]\nvariant = ["proposed"]\n', "did you mean variants?"),
    ("[results]\nx = 1\n", "unknown table [results]"),
    ('[run]\npath = "gpu"\n', "[run] path must be one of"),
])
def test_unknown_keys_and_tables_are_errors_with_a_did_you_mean(tmp_path, text, needle):
    path = tmp_path / "typo.toml"
    path.write_text('example = "example2"\n' + text)
    with pytest.raises(ValueError) as err:
        load_config(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_config_typo_exits_2_before_any_work(tmp_path, capsys, no_work):
    """``[paramters]`` ran with K = 45 instead of 5, ``varient`` ran ``proposed``: now both are refused."""
    for text, needle in (("[paramters]\nK = 5.0\n", "[parameters]"), ('varient = "no_dsc"\n', "variant?")):
        config = tmp_path / "typo.toml"
        config.write_text('example = "example2"\n' + text)
        out = tmp_path / "never"
        code, _, err = _run(_simulate(out, "--config", str(config), "--T", T_SHORT), capsys)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()


@pytest.mark.parametrize("sets, needle", [
    ({"Kk": 5.0}, "--set Kk: unknown parameter for example2 (did you mean K?)"),
    ({"sigam": 1.0}, "(did you mean sigma?)"),
    ({"c_1": 1.0}, "(did you mean C_1?)"),  # case
    ({"T": 1.0}, "T is a run setting, not a parameter: --T or [run] T"),
    ({"transient": 1.0}, "transient is a run setting"),
])
def test_unknown_set_names_have_a_did_you_mean(sets, needle):
    with pytest.raises(ValueError) as err:
        resolve("example2", None, sets)
    assert needle in str(err.value)


def test_unknown_parameter_in_the_file_has_a_did_you_mean():
    with pytest.raises(ValueError, match=r"\[parameters\] sigam: .*did you mean sigma\?"):
        resolve("example2", {"parameters": {"sigam": 1.0}}, {})


def test_every_config_the_library_writes_or_ships_is_accepted():
    """The strict check knows every table and key the commands write (study records included)."""
    from torch_adaptive.studies._tuning import best_config, plan_tuning

    for path in glob.glob(str(REPO / "experiments" / "*.toml")) + glob.glob(str(REPO / "reports" / "**" / "*.toml"),
                                                                          recursive=True):
        load_config(path)
    plan = plan_ablation("example2", "unused", variants=["proposed"], n_plants=2, run=default_run("example2", 1.0))
    check_layout({"ablation": plan.describe()})
    tuning = plan_tuning("example2", "proposed", 2, "unused", run=default_run("example2", 1.0))
    ranked = tuning.candidates.assign(score=[0.5, 0.6], rank=[1, 2])
    best = best_config(tuning, ranked)
    check_layout(best)
    assert set(best["run"]) <= set(TABLE_KEYS["run"])


# ------------------------------------------------------------- items 5, 6: config.toml reproduces the run
def test_simulate_config_records_transient_and_reproduces_the_metrics_bitwise(tmp_path, capsys):
    first, again = tmp_path / "first", tmp_path / "again"
    assert main(_simulate(first, "example2", "--T", T_SHORT, "--transient", "0.1")) == 0
    config = load_config(first / "config.toml")
    assert config["run"]["transient"] == 0.1 and config["run"]["T"] == 0.2 and config["run"]["path"] == "fused"
    assert json.loads((first / "manifest.json").read_text())["config"]["run"]["transient"] == 0.1
    capsys.readouterr()
    assert main(_simulate(again, "--config", str(first / "config.toml"))) == 0
    assert "T_tr = 0.1 (--config" in capsys.readouterr().out
    name = "example2_metrics.csv"
    assert (again / name).read_bytes() == (first / name).read_bytes()
    assert math.isfinite(pd.read_csv(again / name)["rms_z1"].iloc[0])


def test_simulate_short_horizon_takes_the_studies_transient_and_says_so(tmp_path, capsys):
    """The example's T_tr (10 min) >= T = 0.2: NaN headline metrics before; now T/4, as ablate and tune."""
    out = tmp_path / "short"
    code, stdout, _ = _run(_simulate(out, "example2", "--T", T_SHORT), capsys)
    assert code == 0
    expected = study_transient(10.0, 0.2)
    assert expected == 0.05 and f"T_tr = {expected:g} = T/4" in stdout
    metrics = pd.read_csv(out / "example2_metrics.csv")
    assert math.isfinite(metrics["rms_z1"].iloc[0]) and math.isfinite(metrics["rms_obs_err_tr"].iloc[0])
    assert load_config(out / "config.toml")["run"]["transient"] == expected


@pytest.mark.parametrize("argv, needle", [
    (["--transient", T_SHORT], "--transient 0.2: expected a transient T_tr < T = 0.2"),
    (["--transient", "5"], "--transient 5"),
])
def test_simulate_refuses_a_transient_that_leaves_no_sample(tmp_path, capsys, no_work, argv, needle):
    out = tmp_path / "never"
    code, _, err = _run(_simulate(out, "example2", "--T", T_SHORT, *argv), capsys)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_recorded_transient_goes_with_its_horizon():
    config = {"run": {"T": 1.0}, "tune": {"transient": 0.25}}
    assert resolve_transient(config, 1.0, 10.0)[0] == 0.25  # tune's best.toml: the study's T_tr
    transient, note = resolve_transient(config, 0.2, 10.0)  # another horizon: the rule, and it says why
    assert transient == 0.05 and "recorded for T = 1" in note
    assert resolve_transient({"run": {"transient": 2.0}}, 40.0, 10.0)[0] == 2.0  # no T in the file: it applies
    assert resolve_transient({}, 40.0, 10.0, given=3.0) == (3.0, "T_tr = 3 (--transient)")
    with pytest.raises(ValueError, match="transient must be a finite number"):
        resolve_transient({"run": {"transient": -1.0}}, 40.0, 10.0)


def test_recorded_simulator_path():
    """fused and compiled differ in the last bits: a file's path is replayed (tune's files: the study's, fused)."""
    assert recorded_path({"run": {"path": "compiled"}, "tune": {"transient": 1.0}}) == "compiled"
    assert recorded_path({"ablation": {"path": "fused"}}) == "fused"
    assert recorded_path({"tune": {"candidate": 3, "transient": 0.25}}) == "fused"  # best.toml without [run] path
    assert recorded_path({"tune": {"samples": 8}}) is None and recorded_path({}) is None  # "auto"


def test_tune_best_toml_reproduces_the_candidates_score(tmp_path, capsys):
    tuned = tmp_path / "tuned"
    argv = ["tune", "example2", "--samples", "3", "--T", "1", "--dt", "0.01", "--executor", "serial",
            "--out", str(tuned)]
    assert main(argv) == 0
    ranked = read_csv_exact(tuned / "proposed" / "ranked.csv")
    score = float(ranked["score"].iloc[0])
    assert math.isfinite(score)
    written = load_config(tuned / "proposed" / "config.toml")["run"]  # tune's own config.toml: every number
    assert written == {"T": 1.0, "dt": 0.01, "record_every": 0.05, "transient": 0.25, "path": "fused"}
    best = tuned / "proposed" / "best.toml"
    # through the command line (metrics written with 10 digits) ...
    sim = tmp_path / "sim"
    assert main(_simulate(sim, "--config", str(best))) == 0
    assert pd.read_csv(sim / "example2_metrics.csv", dtype={"rms_z1": str})["rms_z1"].iloc[0] == f"{score:.10g}"
    # ... and bit for bit: the setup simulate resolves from best.toml gives the candidate's score exactly
    from torch_adaptive.commands.simulate import resolve_simulation
    from torch_adaptive.design._examples import build_example
    from torch_adaptive.sim._simulate import simulate

    args = argparse.Namespace(example=None, config=str(best), sets=[], variant=None, dt=None, T=None,
                              record_every=None, accuracy=None, plants=None, transient=None)
    setup, _ = resolve_simulation(args)
    loop = build_example(setup.example, setup.variant, batch=setup.plants, overrides=setup.params)
    result = simulate(loop, setup.T, setup.dt, record_every=None, transient=setup.transient, path="fused")
    assert float(result.metrics_frame()["rms_z1"].iloc[0]) == score


def test_study_transient_flag_and_config(tmp_path):
    from torch_adaptive.commands.tune import resolve_study

    def args(**values):
        base = dict(example="example2", config=None, sets=[], T=1.0, dt=0.01, record_every=None, accuracy=None,
                    transient=None)
        return argparse.Namespace(**{**base, **values})

    assert resolve_study(args()).run.transient == 0.25
    assert resolve_study(args(transient=0.5)).run.transient == 0.5
    config = tmp_path / "c.toml"
    config.write_text('example = "example2"\n[run]\nT = 1.0\ntransient = 0.3\npath = "fused"\n')
    assert resolve_study(args(example=None, config=str(config), T=None)).run.transient == 0.3
    with pytest.raises(ValueError, match="T_tr < T"):
        resolve_study(args(transient=1.0))


# ----------------------------------------------------------------------- item 7: --out before the work
def test_simulate_out_under_a_file_exits_2_before_any_work(tmp_path, capsys, no_work):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = _run(_simulate(blocker / "sub", "example2", "--T", T_SHORT), capsys)
    assert code == 2 and "--out" in err and "is a file" in err and len(err.strip().splitlines()) == 1, err


def test_simulate_late_validation_error_leaves_no_empty_folder(tmp_path, capsys):
    out = tmp_path / "never"
    code, _, err = _run(_simulate(out, "example2", "--T", T_SHORT, "--set", "tau=0.001"), capsys)  # tau < dt
    assert code == 2 and "tau" in err, err
    assert not out.exists()


def test_tune_out_under_a_file_exits_2_before_any_work(tmp_path, capsys, no_work):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    argv = ["tune", "example2", "--samples", "2", "--T", "1", "--executor", "serial", "--out", str(blocker / "sub")]
    code, _, err = _run(argv, capsys)
    assert code == 2 and "--out" in err and "is a file" in err and len(err.strip().splitlines()) == 1, err


# ------------------------------------------------------------- item 8: ablate's step against the delays
def test_plan_ablation_refuses_a_step_longer_than_a_delay(tmp_path):
    """Before: plants with tau < dt had their delay silently raised to dt (the population's floor)."""
    run = default_run("example2", t_end=1.0, dt=0.1)  # nominal tau = 0.18; two of 8 drawn delays are < 0.1
    delays = population_delays("example2", 8, 0)
    assert min(delays) < 0.1 <= delays[0]
    with pytest.raises(ValueError, match=r"--dt 0.1: longer than the delay of 2 of the 8 plants .*tau >= dt"):
        plan_ablation("example2", tmp_path / "never", variants=["proposed"], n_plants=8, run=run)
    with pytest.raises(ValueError, match="plant 0, the nominal plant"):
        check_delays([0.05, 0.2], 0.1)
    assert not (tmp_path / "never").exists()
    plan = plan_ablation("example2", tmp_path, variants=["proposed"], n_plants=8, run=default_run("example2", 1.0))
    assert plan.population["tau"].tolist() == delays  # every plant keeps its drawn delay


def test_ablate_step_longer_than_a_delay_exits_2_before_any_work(tmp_path, capsys, no_work):
    out = tmp_path / "never"
    argv = ["ablate", "example2", "--T", "1.2", "--dt", "0.1", "--plants", "8", "--variants", "proposed",
            "--executor", "serial", "--out", str(out)]
    code, _, err = _run(argv, capsys)
    assert code == 2 and "tau" in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
