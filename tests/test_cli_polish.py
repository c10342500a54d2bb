"""CLI polish (issue 9, items 12 and 7 for bench): help for people, a light start-up, quiet pipes.

The start-up tests run the CLI in a subprocess with the package's ``__init__`` bypassed (it imports the
public API, torch included), so they measure what building the parsers imports; a last test checks the
real entry point.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from torch_adaptive import cli
from torch_adaptive.cli import CommandLineParser, build_parser, command_name, main, plain_text
from torch_adaptive.commands import required_unless

REPO = Path(__file__).resolve().parents[1]
RST = re.compile(r"``|:(?:[a-z]+:)?[a-z]+:`")  # ``literal``, :func:`x`, :py:mod:`x`

# runs main(argv) with the package's __init__ bypassed; prints the heavy modules it imported to stderr
LIGHT_MAIN = textwrap.dedent("""
    import sys, types
    package = types.ModuleType("torch_adaptive")
    package.__path__ = [{package!r}]
    sys.modules["torch_adaptive"] = package
    from torch_adaptive.cli import main
    code = main(sys.argv[1:])
    heavy = [name for name in ("torch", "numpy", "pandas") if name in sys.modules]
    print("HEAVY=" + ",".join(heavy), file=sys.stderr)
    raise SystemExit(code)
""").format(package=str(REPO / "torch_adaptive"))


def _light(argv, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LIGHT_MAIN, *argv], capture_output=True, text=True, cwd=REPO,
                          timeout=120, **kwargs)


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    """Every command's --help, unwrapped (one space between words)."""
    parsers = _subparsers(build_parser())
    return {name: " ".join(parser.format_help().split()) for name, parser in parsers.items()}


# ----------------------------------------------------------------------------------- help text
def test_plain_text_strips_rest_markup():
    text = ("``torch-adaptive bench``: see :func:`~torch_adaptive.benchmarks._bench.run_benchmarks`, "
            ":mod:`torch_adaptive.studies._accuracy`, :py:class:`x.Y` and :ref:`the spec <spec-7>`; ``<out>/b.md``")
    assert plain_text(text) == ("torch-adaptive bench: see run_benchmarks, torch_adaptive.studies._accuracy, x.Y "
                                "and the spec; <out>/b.md")
    assert plain_text("spec §8 (a), T/4, 'proposed'") == "spec §8 (a), T/4, 'proposed'"


def test_no_rest_markup_in_any_help(helps):
    top = build_parser().format_help()
    assert not RST.search(top)
    for name, text in helps.items():
        assert not RST.search(text), (name, RST.search(text).group(0))


def test_variant_help_lists_the_registry(helps):
    from torch_adaptive.design._variants import VARIANTS

    for name in VARIANTS:
        assert re.search(rf"\b{re.escape(name)}\b", helps["simulate"]), name


@pytest.mark.parametrize("command", ["simulate", "check", "tune", "ablate"])
def test_set_help_lists_the_parameter_names(helps, command):
    from torch_adaptive.design._examples import get_example

    words = set(re.split(r"[\s;,:]+", helps[command]))
    for example in ("example1", "example2"):
        missing = [name for name in get_example(example).defaults() if name not in words]
        assert not missing, (command, example, missing)


def test_building_the_parser_imports_no_registry_until_help_is_shown():
    """The names are read when the help is formatted: the parser itself keeps only a callable."""
    parser = _subparsers(build_parser(commands=["simulate"]))["simulate"]
    variant = next(a for a in parser._actions if "--variant" in a.option_strings)
    assert callable(variant.help_names) and "no_dsc" not in variant.help
    assert "no_dsc" in parser.format_help()


def test_bench_has_a_description(helps):
    assert "Work-precision diagrams of both examples" in helps["bench"]
    assert "throughput" in helps["bench"]


def test_required_options_are_listed_as_required():
    parser = _subparsers(build_parser(commands=["simulate"]))["simulate"]
    text = parser.format_help()
    required = text.split("required options:")[1].split("options:")[0]
    assert "--out DIR" in required
    assert "--variant" not in required


def test_required_unless_shows_an_option_as_required_but_lets_a_config_give_it():
    parser = CommandLineParser(prog="demo")
    required_unless(parser.add_argument("--samples", type=int, metavar="N", help="candidates"),
                    "[tune] samples in --config")
    parser.add_argument("--seed", type=int)
    usage = parser.format_usage()
    assert "--samples N" in usage and "[--samples N]" not in usage and "[--seed SEED]" in usage
    text = parser.format_help()
    assert "--samples N" in text.split("required options:")[1].split("options:")[0]
    assert parser.parse_args([]).samples is None  # the command's run checks the config instead
    assert parser.format_usage() == usage  # formatting leaves the action as it was


def test_every_command_module_provides_the_command_it_is_named_after():
    """The convention that lets the CLI build only the chosen command's parser."""
    names = [command_name(m) for m in cli.COMMAND_MODULES]
    assert all(names)
    assert list(_subparsers(build_parser())) == names
    assert command_name("cmd_elsewhere") is None


# ----------------------------------------------------------------------------------- start-up without torch
def _heavy(proc: subprocess.CompletedProcess) -> str:
    return proc.stderr.rsplit("HEAVY=", 1)[1].strip()


@pytest.mark.parametrize("argv, code, needle", [
    (["--version"], 0, "torch-adaptive 0.1.0"),
    ([], 2, "required: COMMAND"),
    (["simulat"], 2, "invalid choice: 'simulat'"),
    (["simulate", "example2"], 2, "required: --out"),
    (["check", "example2", "--bogus"], 2, "--bogus"),
    (["simulate", "example2", "--plants", "zero", "--out", "never"], 2, "--plants"),
])
def test_usage_errors_and_version_import_no_torch(argv, code, needle):
    proc = _light(argv)
    assert proc.returncode == code, proc.stderr
    assert needle in proc.stdout + proc.stderr
    assert _heavy(proc) == "", proc.stderr


def test_bench_out_file_is_refused_before_importing_torch(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("x")
    proc = _light(["bench", "--out", str(target)])
    assert proc.returncode == 2 and f"--out {target}: exists and is not a folder" in proc.stderr, proc.stderr
    assert _heavy(proc) == "", proc.stderr


def test_version_through_the_real_entry_point_imports_no_torch():
    script = "import sys; from torch_adaptive.cli import main; code = main(['--version']); " \
             "assert 'torch' not in sys.modules, 'torch imported'; raise SystemExit(code)"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr


# ----------------------------------------------------------------------------------- pipes
def test_closed_pipe_ends_quietly(tmp_path):
    """`torch-adaptive ... | head`: no BrokenPipeError traceback (nor one at exit), status 141 (128 + SIGPIPE)."""
    (tmp_path / "cmd_prints_lines.py").write_text(textwrap.dedent("""
        import time

        def register(subparsers):
            subparsers.add_parser("lines").set_defaults(func=run)

        def run(args):
            time.sleep(0.2)  # the reader is gone by now
            for i in range(100_000):
                print(f"line {i}")
            return 0
    """))
    script = LIGHT_MAIN.replace("from torch_adaptive.cli import main",
                                "from torch_adaptive import cli\ncli.COMMAND_MODULES.append('cmd_prints_lines')\n"
                                "from torch_adaptive.cli import main")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", script, "lines"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=REPO, text=True, env=env)
    proc.stdout.close()
    err = proc.stderr.read()
    proc.stderr.close()
    assert proc.wait(timeout=120) == cli.EXIT_BROKEN_PIPE, err
    assert "BrokenPipe" not in err and "Traceback" not in err and "Exception ignored" not in err, err


def test_broken_pipe_in_a_command_is_quiet(monkeypatch, capsys):
    def register(subparsers):
        subparsers.add_parser("pipe").set_defaults(func=run)

    def run(args):
        raise BrokenPipeError(32, "Broken pipe")

    module = type(sys)("cmd_pipe_for_this_test")
    module.register, module.run = register, run
    monkeypatch.setitem(sys.modules, "cmd_pipe_for_this_test", module)
    monkeypatch.setattr(cli, "COMMAND_MODULES", [*cli.COMMAND_MODULES, "cmd_pipe_for_this_test"])
    code, out, err = _run(["pipe"], capsys)
    assert code == cli.EXIT_BROKEN_PIPE and err == ""


# ----------------------------------------------------------------------------------- messages and checks
def test_delay_errors_name_tau(tmp_path, capsys):
    code, _, err = _run(["simulate", "example2", "--set", "tau=-1", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and err.startswith("torch-adaptive: error: tau "), err


@pytest.mark.parametrize("sets, needle", [
    (["u_min=5", "u_max=5"], "u_min"),
    (["u_min=6", "u_max=5"], "u_min"),
    (["tau=0"], "tau"),
])
def test_check_refuses_what_simulate_refuses(capsys, sets, needle):
    code, out, err = _run(["check", "example2", "--set", *sets], capsys)
    assert code == 2 and out == "" and needle in err and err.count("\n") == 1, err


def test_check_still_reports_a_bad_design(capsys):
    """What the checks judge (here the observer gains) is reported, not refused."""
    code, out, _ = _run(["check", "example2", "--set", "k_1=-1"], capsys)
    assert code == 0 and "Hurwitz: no" in out


@pytest.mark.parametrize("layout", ["file", "under_a_file"])
def test_bench_out_problems_before_any_work(tmp_path, capsys, monkeypatch, layout):
    import torch_adaptive.benchmarks._bench as bench

    monkeypatch.setattr(bench, "run_benchmarks", lambda *a, **k: pytest.fail("the benchmarks started"))
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "a_file" if layout == "file" else tmp_path / "a_file" / "reports"
    code, _, err = _run(["bench", "--out", str(out)], capsys)
    assert code == 2 and f"--out {out}" in err and err.count("\n") == 1, err


def test_bench_checks_out_without_creating_it(tmp_path, capsys, monkeypatch):
    """The check creates nothing: a run refused later leaves no empty folder behind."""
    import torch_adaptive.benchmarks._bench as bench

    def refuse(out_dir, **kwargs):
        raise ValueError("refused by the test")

    monkeypatch.setattr(bench, "run_benchmarks", refuse)
    out = tmp_path / "new" / "reports"
    code, _, err = _run(["bench", "--out", str(out)], capsys)
    assert code == 2 and "refused by the test" in err
    assert not (tmp_path / "new").exists()


def test_module_entry_point_help_still_works():
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "torch_adaptive", "tune", "--help"], capture_output=True,
                          text=True, cwd=REPO, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "--samples" in proc.stdout and "``" not in proc.stdout
