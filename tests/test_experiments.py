"""The scripts in experiments/ run headless and write their files (python-control's run_examples.sh).

Each script's ``main(argv)`` is called on a tiny horizon into ``tmp_path``: Example 1 at T = 0.2 s,
Example 2 at T = 0.5 min, the margin map at T = 0.2 s with 2 plants on a 2 x 2 grid in this process
(``--workers 1``). The numbers are not checked here (the library's tests do that); what is checked is
that the scripts run, write what their docstrings promise, print the library's parameter values,
and restate none of them.
"""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path

import pandas as pd
import pytest

from torch_adaptive.design._examples import get_example

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
SCRIPTS = {"example1": "example1.py", "example2": "example2.py", "margins_example1": "margins_example1.py"}
EXAMPLE_OF = {"example1": "example1", "example2": "example2", "margins_example1": "example1"}


def load_script(name: str):
    """The script experiments/<name>.py as a module (experiments/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"experiments_{name}", EXPERIMENTS / SCRIPTS[name])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def printed_parameters(text: str) -> dict[str, str]:
    """``name -> value`` of the lines ``  name = value  meaning`` that the example scripts print."""
    found = {}
    for line in text.splitlines():
        match = re.match(r"^  (\w+)\s+= (\S+)", line)
        if match:
            found[match.group(1)] = match.group(2)
    return found


# ----------------------------------------------------------------------------------- the runs
@pytest.mark.parametrize("name, horizon, unit", [("example1", "0.2", "s"), ("example2", "0.5", "min")])
def test_example_script_runs_and_writes_its_files(name, horizon, unit, tmp_path, capsys):
    out = tmp_path / name
    assert load_script(name).main(["--out", str(out), "--T", horizon]) == 0
    text = capsys.readouterr().out
    figures = sorted(out.glob(f"{name}_*.png"))
    assert len(figures) >= 5, figures  # the figures like Figs 1-5 / 7-11
    signals = pd.read_csv(out / f"{name}.csv")
    assert len(signals) > 1 and signals["t"].iloc[-1] == pytest.approx(float(horizon))
    metrics = pd.read_csv(out / f"{name}_metrics.csv")
    assert len(metrics) == 1 and bool(metrics["bounded"].iloc[0])
    # the parameters are printed by role, every one of them, with the library's value
    for role in ("Observer (16)", "Controller (26)", "adaptation laws", "auxiliary system (63)",
                 "Delay compensation", "Actuator and delay", "RBF networks (8)", "Plant ("):
        assert role in text
    defaults = get_example(name).defaults()
    printed = printed_parameters(text)
    assert set(printed) == set(defaults)
    for key, value in defaults.items():
        assert printed[key] == str(value), key
    assert f"wrote {len(figures)} figures and 2 CSV files" in text


def test_example_script_marks_an_override(capsys):
    module = load_script("example1")
    params = dict(get_example("example1").defaults(), K=5.0)
    module.print_parameters(params, {"K": 5.0})
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("  K "))
    assert "5.0" in line and "override; default 4.0" in line


def test_margins_script_runs_and_writes_the_map(tmp_path, capsys):
    out = tmp_path / "margins"
    argv = ["--out", str(out), "--T", "0.2", "--plants", "2", "--tau-scale", "0.5:1:2", "--u-max", "10:20:2",
            "--workers", "1"]
    module = load_script("margins_example1")
    assert module.main(argv) == 0
    text = capsys.readouterr().out
    for file in ("margins.md", "margins.png", "cells.csv", "per_plant.csv", "plan.json"):
        assert (out / file).is_file(), file
    cells = pd.read_csv(out / "cells.csv")
    variants = list(dict.fromkeys(cells["variant"]))
    assert variants[0] == "proposed"
    assert len(cells) == 4 * len(variants) and set(cells["plants"]) == {2}
    assert sorted(set(cells["tau_scale"])) == [0.5, 1.0] and sorted(set(cells["u_limit"])) == [10.0, 20.0]
    assert len(pd.read_csv(out / "per_plant.csv")) == 8 * len(variants)
    assert "How to read the map" in text and "the paper's operating point (s = 1, u = 10)" in text
    assert "median_rms_z1_late" in text  # the cells table
    # a rerun into the same folder reuses every chunk
    assert module.main(argv) == 0
    assert "0 chunks computed" in capsys.readouterr().out


# ------------------------------------------------------------------ no restated parameter tables
def restated_parameters(source: str, names) -> list[str]:
    """Code (not comments or docstrings) that writes a parameter value by spec name as a literal:
    ``dict(K=4.0)``, ``{"K": 4.0}`` or ``K = 4.0``, with ``names`` the example's parameter names."""

    def literal(node) -> bool:
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            node = node.operand
        return isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and \
            not isinstance(node.value, bool)

    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call):
            found += [f"{k.arg}= (line {node.lineno})" for k in node.keywords if k.arg in names and literal(k.value)]
        elif isinstance(node, ast.Dict):
            found += [f"{k.value!r}: (line {node.lineno})" for k, v in zip(node.keys, node.values)
                      if isinstance(k, ast.Constant) and k.value in names and literal(v)]
        elif isinstance(node, ast.Assign) and literal(node.value):
            found += [f"{t.id} = (line {node.lineno})" for t in node.targets
                      if isinstance(t, ast.Name) and t.id in names]
    return found


def default_literals(example: str) -> list[str]:
    """The spellings of the example's default values a restated table would use: ``K=4.0``, ``K=4``,
    ``"K": 4.0`` (e.g. ``gamma_s1=0.09``)."""
    out = []
    for name, value in get_example(example).defaults().items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            out += [f"{name}={value!r}", f"{name}={value:g}", f'"{name}": {value!r}', f'"{name}": {value:g}']
    return list(dict.fromkeys(out))


def literals_in(source: str, example: str) -> list[str]:
    """The :func:`default_literals` that occur in ``source`` as a whole number (``"u_max": 10`` is not
    found in ``"u_max": 1000.0``), anywhere, comments and docstrings included."""
    return [text for text in default_literals(example) if re.search(r"(?<!\w)" + re.escape(text) + r"(?![\w.])",
                                                                    source)]


def test_the_detector_flags_a_restated_table():
    """The old form of the scripts (a dict(...) per role, values typed in) is what the checks refuse."""
    old = ('controller = dict(K=4.0,  # Nussbaum tuning rate\n'
           '                  C_1=2.4, C_2=3.0, gamma_s1=0.09, beta=0.55)\n'
           'actuator = dict(u_min=-10.0, u_max=10.0, tau=0.35)\n'
           'plant = {"g1": 0.3}\n'
           'sigma = 0.14\n')
    names = set(get_example("example1").defaults())
    assert len(restated_parameters(old, names)) == 10
    assert "gamma_s1=0.09" in default_literals("example1") and "K=4.0" in default_literals("example1")
    assert "K=4.0" in literals_in(old, "example1") and "gamma_s1=0.09" in literals_in(old, "example1")
    assert literals_in('{"u_max": 1000.0, "K": 40}', "example1") == []
    # a comment or docstring may quote the paper (its equations, an example override); code may not
    assert restated_parameters('"""tau = 0.35 s"""\n# e.g. overrides = {"K": 5.0}\noverrides = {}\n', names) == []


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_scripts_restate_no_parameter_values(name):
    source = (EXPERIMENTS / SCRIPTS[name]).read_text()
    example = EXAMPLE_OF[name]
    assert restated_parameters(source, set(get_example(example).defaults())) == []
    assert literals_in(source, example) == []
    tree = ast.parse(source)  # the user's entry point: an overrides dict, empty by default
    overrides = [node.value for node in ast.walk(tree) if isinstance(node, ast.AnnAssign | ast.Assign)
                 and any(isinstance(t, ast.Name) and t.id == "overrides"
                         for t in (node.targets if isinstance(node, ast.Assign) else [node.target]))]
    assert len(overrides) == 1 and isinstance(overrides[0], ast.Dict) and not overrides[0].keys
