"""The ``torch-adaptive`` command line (torch_adaptive.cli and torch_adaptive.commands), the experiment
scripts, and the reproduction report. Horizons are a few hundred steps at most."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from torch_adaptive import cli
from torch_adaptive.cli import available_commands, main

REPO = Path(__file__).resolve().parents[1]
T_SHORT = "0.2"  # Example 2: 100 steps of dt = 2e-3 min


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def nominal_run(tmp_path_factory):
    """Example 2, T = 0.2, with figures (the one run that draws them)."""
    out = tmp_path_factory.mktemp("sim") / "nominal"
    assert main(["simulate", "example2", "--T", T_SHORT, "--out", str(out)]) == 0
    return out


# ----------------------------------------------------------------------------------- the parser
def test_module_help_in_a_subprocess():
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "torch_adaptive", "--help"], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "simulate" in proc.stdout and "check" in proc.stdout


def test_command_modules_contract():
    assert cli.COMMAND_MODULES[:2] == ["torch_adaptive.commands.simulate", "torch_adaptive.commands.check"]
    for module in available_commands(cli.COMMAND_MODULES[:2]):
        assert callable(module.register) and callable(module.run)


def test_missing_command_module_is_skipped_but_broken_one_is_not(tmp_path, monkeypatch):
    (tmp_path / "cmd_with_missing_dependency.py").write_text("import no_such_dependency_for_this_test\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    found = available_commands(["torch_adaptive.commands.simulate",
                                "torch_adaptive.commands.no_such_command"])
    assert [m.__name__ for m in found] == ["torch_adaptive.commands.simulate"]
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_for_this_test"):
        available_commands(["cmd_with_missing_dependency"])


def test_value_error_in_run_exits_2_with_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "cmd_raising_value_error.py").write_text(textwrap.dedent("""
        def register(subparsers):
            parser = subparsers.add_parser("boom")
            parser.set_defaults(func=run)

        def run(args):
            raise ValueError("--thing 'xyz': not a thing\\n(second line)")
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "COMMAND_MODULES", [*cli.COMMAND_MODULES, "cmd_raising_value_error"])
    code, out, err = _run(["boom"], capsys)
    assert code == 2 and out == ""
    assert err == "torch-adaptive: error: --thing 'xyz': not a thing (second line)\n"


def test_no_command_and_help_exit_codes(capsys):
    assert _run([], capsys)[0] == 2
    code, out, _ = _run(["simulate", "--help"], capsys)
    assert code == 0 and "--plants" in out and "--set" in out and "--config" in out


# ----------------------------------------------------------------------------------- simulate
def test_simulate_writes_csv_metrics_manifest_figures(nominal_run):
    frame = pd.read_csv(nominal_run / "example2.csv")
    required = ["t", "y", "y_ref", "v", "u", "x1", "x2", "xhat1", "xhat2", "zeta", "nussbaum", "lambda"]
    assert set(required) <= set(frame.columns)
    assert np.allclose(np.diff(frame["t"]), 0.05) and frame["t"].iloc[0] == 0.0
    assert frame["t"].iloc[-1] == pytest.approx(0.2) and len(frame) == 5
    assert frame["y"].iloc[0] == pytest.approx(3.10) and frame["y_ref"].eq(1.15).all()
    assert (frame["u"] >= 0).all() and (frame["u"] <= 20).all()  # u = sat(v) in [0, 20]
    metrics = pd.read_csv(nominal_run / "example2_metrics.csv")
    assert len(metrics) == 1 and {"bounded", "rms_z1", "tv_u", "z1_final", "frac_sat"} <= set(metrics.columns)
    assert (nominal_run / "manifest.json").exists() and (nominal_run / "config.toml").exists()
    pngs = sorted(p.name for p in nominal_run.glob("*.png"))
    for fig in ("fig7_output", "fig8_CA1", "fig9_CA2", "fig10_control", "fig11_nussbaum"):
        assert f"example2_{fig}.png" in pngs
    assert all((nominal_run / name).stat().st_size > 5000 for name in pngs)


def test_simulate_plants_3_identical_rows(tmp_path):
    out = tmp_path / "batch"
    argv = ["simulate", "example2", "--T", T_SHORT, "--plants", "3", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    metrics = pd.read_csv(out / "example2_metrics.csv")
    assert len(metrics) == 3 and list(metrics["plant"]) == [0, 1, 2]
    values = metrics.drop(columns=["plant"])
    for b in (1, 2):
        pd.testing.assert_series_equal(values.iloc[b], values.iloc[0], check_names=False)


def test_simulate_set_changes_the_result(tmp_path, nominal_run):
    out = tmp_path / "k5"
    argv = ["simulate", "example2", "--T", T_SHORT, "--set", "K=5", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    nominal = pd.read_csv(nominal_run / "example2.csv")
    changed = pd.read_csv(out / "example2.csv")
    assert not np.allclose(nominal["zeta"], changed["zeta"])  # zetadot = z_1 beta_1 / K
    assert changed["zeta"].iloc[-1] == pytest.approx(9 * nominal["zeta"].iloc[-1], rel=0.2)
    assert "K = 5.0" in (out / "config.toml").read_text()


def test_simulate_config_round_trip_reproduces_the_run(tmp_path, nominal_run):
    out = tmp_path / "again"
    config = nominal_run / "config.toml"
    assert main(["simulate", "--config", str(config), "--no-figures", "--out", str(out)]) == 0
    again = pd.read_csv(out / "example2.csv")
    pd.testing.assert_frame_equal(again, pd.read_csv(nominal_run / "example2.csv"))


def test_simulate_config_file_layout(tmp_path):
    config = tmp_path / "run.toml"
    config.write_text('example = "example2"\nvariant = "proposed"\n'
                      "[run]\nT = 0.1\ndt = 0.002\nrecord_every = 0.05\nplants = 2\n"
                      "[parameters]\nK = 5.0\n"
                      "[search]\ncandidate = 3\nscore_rms_z1 = 0.1\n")  # tune's best.toml adds [search]
    out = tmp_path / "cfg"
    assert main(["simulate", "example2", "--config", str(config), "--no-figures", "--out", str(out)]) == 0
    assert len(pd.read_csv(out / "example2_metrics.csv")) == 2
    assert len(pd.read_csv(out / "example2.csv")) == 3


@pytest.mark.parametrize("argv, needle", [
    (["--variant", "bogus_variant"], "bogus_variant"),
    (["--plants", "0"], "'0'"),
    (["--set", "K5"], "K5"),
    (["--set", "no_such_param=1"], "no_such_param"),
    (["--set", "K=abc"], "K=abc"),
    (["--config", "/no/such/config.toml"], "/no/such/config.toml"),
    (["--T", "0.2001"], "0.2001"),
    (["--dt", "-1"], "'-1'"),
])
def test_simulate_bad_values_exit_2_before_work(tmp_path, capsys, argv, needle):
    out = tmp_path / "never"
    horizon = [] if "--T" in argv else ["--T", "0.2"]
    code, stdout, err = _run(["simulate", "example2", *argv, *horizon, "--out", str(out)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and err.endswith("\n"), err  # one line
    assert needle in err and "error" in err
    assert not out.exists()  # nothing was done


def test_unknown_example_and_bad_toml_exit_2(tmp_path, capsys):
    code, _, err = _run(["simulate", "example3", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "example3" in err and err.count("\n") == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml\n")
    code, _, err = _run(["check", "--config", str(bad)], capsys)
    assert code == 2 and str(bad) in err and err.count("\n") == 1


# ----------------------------------------------------------------------------------- check
def test_check_example2_facts(capsys):
    code, out, _ = _run(["check", "example2"], capsys)
    assert code == 0
    assert "Hurwitz: yes" in out
    row = next(line for line in out.splitlines() if "sigma/gamma_H" in line)
    assert "453.3" in row and "648" in row and "FAIL" in row
    assert "sigma/gamma_1 >= (5/2) r_1" in out and "no P > 0 satisfies (76)" in out
    assert "bounded-real" in out  # the method is named
    assert "C_Ai = 9.57" in out


def test_check_example1_facts(capsys):
    code, out, _ = _run(["check", "example1"], capsys)
    assert code == 0 and "Hurwitz: yes" in out
    row = next(line for line in out.splitlines() if "sigma/gamma_1" in line)
    assert "2.333" in row and "40" in row and "FAIL" in row
    assert "16.1" in out  # the input exact tracking needs (R19)


def test_check_reports_non_hurwitz_gains(capsys):
    code, out, _ = _run(["check", "example2", "--set", "k_1=-1", "--strict"], capsys)
    assert code == 1 and "Hurwitz: no" in out and "A is not Hurwitz" in out


def test_check_prints_p_when_feasible(capsys):
    argv = ["check", "example2", "--set", "u_min=0", "u_max=0.1", "--g-bar", "0.1", "--Q", "0.05"]
    code, out, _ = _run(argv, capsys)
    assert code == 0 and "P = [" in out and "eig(P) =" in out


# ----------------------------------------------------------------------------------- experiments
@pytest.mark.parametrize("script, horizon", [("example1.py", "0.1"), ("example2.py", T_SHORT)])
def test_experiment_scripts_run_headless(tmp_path, script, horizon):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(REPO / "experiments" / script), "--out", str(tmp_path),
                           "--T", horizon], capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    stem = script.removesuffix(".py")
    assert (tmp_path / f"{stem}.csv").exists() and (tmp_path / f"{stem}_metrics.csv").exists()
    assert len(list(tmp_path.glob("*.png"))) >= 5
    assert "bounded = True" in proc.stdout


# ----------------------------------------------------------------------------------- reproduction
def test_reproduction_report_quick(tmp_path, monkeypatch):
    """The report's structure, with the horizons cut further (the quick mode itself takes ~20 s)."""
    from torch_adaptive.studies import _reproduction as reproduction

    runs = {}
    for name in ("run_example2_study", "run_example1"):
        original = getattr(reproduction, name)

        def shortened(*, T, dt, transient, progress, _original=original, _name=name):
            runs[_name] = T
            return _original(T=0.1, dt=dt, transient=0.05, progress=False)

        monkeypatch.setattr(reproduction, name, shortened)
    path = reproduction.write_reproduction_report(tmp_path, quick=True, progress=False)
    assert runs == {"run_example2_study": 4.0, "run_example1": 0.5}  # the quick studies' horizons
    text = path.read_text()
    for needle in ("Quick mode", "What the paper claims", "tracked quite well", "K = 5", "R19", "R27",
                   "Honest assessment", "bounded but tracks poorly", "not reproduced", "16.1"):
        assert needle in text, needle
    for link in [line.split("](")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]:
        assert (tmp_path / link).exists(), link
    assert (tmp_path / "tables" / "example2_offset.tex").exists()
