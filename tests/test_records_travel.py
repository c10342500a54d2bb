"""Issue 17 item 7 (a): the typed parameter records travel from the command line to the modules.

``resolve_config`` builds the :class:`Parameters` once (the command line's boundary) and the commands pass them on:
``Parameters.from_spec`` runs once per run, and tau is checked for finiteness once on its way to the loop (its
value's check in ``from_spec``; ``ConstantDelay`` makes it the run's (B,) tensor).
"""

from __future__ import annotations

import importlib

import pytest

from torch_adaptive.cli import main
from torch_adaptive.design import _parameters
from torch_adaptive.design._examples import build_example, get_example, resolve_config
from torch_adaptive.design._parameters import Parameters


def test_resolve_config_returns_the_layered_records():
    config = {"parameters": {"K": 10.0, "sigma": 1.0, "tau": 0.3}}
    params = resolve_config("example2", config, {"K": 5.0, "nodes": 3})
    assert isinstance(params, Parameters)
    expected = dict(get_example("example2").defaults())  # by hand: defaults < [parameters] < --set
    expected.update(K=5.0, sigma=1.0, tau=0.3, nodes=3.0)
    assert params.to_spec() == expected
    assert params.gains.nussbaum_rate == 5.0 and params.actuator.delay == 0.3
    assert isinstance(params.networks.nodes, float)  # a flag's or a file's number is a float (nodes = 3 -> 3.0)


def test_a_file_value_replaced_by_set_is_still_refused():
    with pytest.raises(ValueError, match=r"^\[parameters\] K: expected > 0"):
        resolve_config("example2", {"parameters": {"K": -1.0}}, {"K": 5.0})


def _count_from_spec(monkeypatch) -> list:
    calls = []
    original = Parameters.from_spec.__func__

    def counting(cls, *args, **kwargs):
        calls.append(kwargs.get("example", ""))
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(Parameters, "from_spec", classmethod(counting))
    return calls


@pytest.mark.parametrize("extra", [[], ["--transient", "0.05"], ["--set", "tau=0.2", "K=5"]])
def test_simulate_builds_the_parameters_once(monkeypatch, tmp_path, extra):
    calls = _count_from_spec(monkeypatch)
    drawn = []  # the figures need the actuator's limits (the records); drawing them is not what is tested

    def figures(frame, out, example, *, u_min, u_max):
        drawn.append((u_min, u_max))
        return {}

    monkeypatch.setattr(importlib.import_module("torch_adaptive.studies._report"), "write_example_figures", figures)
    assert main(["simulate", "example2", "--T", "0.2", "--dt", "0.01", *extra, "--no-progress",
                 "--out", str(tmp_path / "out")]) == 0
    assert calls == ["example2"]  # resolve_config's, passed on to build_example and the figures
    assert drawn == [(0.0, 20.0)]


def test_check_builds_the_parameters_once(monkeypatch, capsys):
    calls = _count_from_spec(monkeypatch)
    assert main(["check", "example2", "--set", "K=50"]) in (0, 1)
    assert calls == ["example2"]


def test_tau_is_checked_once_on_its_way_to_the_loop(monkeypatch):
    checked, converted = [], []
    check_value, per_plant = _parameters.check_value, importlib.import_module("torch_adaptive.base._checks").per_plant

    def counting_check(name, *args, **kwargs):
        if name == "tau":
            checked.append(name)
        return check_value(name, *args, **kwargs)

    def counting_per_plant(value, batch, dtype, name, *args, **kwargs):
        if name.startswith("tau"):
            converted.append(name)
        return per_plant(value, batch, dtype, name, *args, **kwargs)

    monkeypatch.setattr(_parameters, "check_value", counting_check)
    monkeypatch.setattr(importlib.import_module("torch_adaptive.design._examples"), "check_value", counting_check)
    for module in ("torch_adaptive.design._examples", "torch_adaptive.systems._delays"):
        monkeypatch.setattr(importlib.import_module(module), "per_plant", counting_per_plant)
    params = resolve_config("example2", None, {"tau": 0.2})  # the command line's boundary
    loop = build_example("example2", "proposed", batch=2, overrides=params)  # passed on: not checked again
    assert checked == ["tau"]
    assert converted == ["tau (input delay)"]  # ConstantDelay's (B,) tensor of the run's dtype
    assert loop.delay.tau.tolist() == [0.2, 0.2]
    with pytest.raises(ValueError, match=r"^--set tau=nan: expected a finite number"):
        resolve_config("example2", None, {"tau": float("nan")})


# ------------------------------------------------------------------------------------------------ one run record
def test_one_run_settings_record():
    """Issue 17 item 7 (c): the run's settings are one record, RunSettings; StudyRun is its alias, and the command's
    RunSetup and the studies' StudySetup hold an instance of it instead of fields of their own."""
    import argparse
    import dataclasses

    from torch_adaptive.commands import RunSetup, resolve_run
    from torch_adaptive.design._parameters import RunSettings
    from torch_adaptive.studies._pipeline import StudySetup
    from torch_adaptive.studies._sweep import StudyRun, default_run

    assert StudyRun is RunSettings
    run_names = {f.name for f in dataclasses.fields(RunSettings)}
    assert run_names == {"T", "dt", "transient", "record_every", "plants", "path", "dtype"}
    former = {"T", "t_end", "dt", "transient", "record_every", "steps", "plants", "path", "dtype"}
    for holder in (RunSetup, StudySetup):
        names = {f.name: f for f in dataclasses.fields(holder)}
        assert names["run"].type == "RunSettings", holder
        assert not former & set(names), (holder, former & set(names))  # no second copy of the fields

    args = argparse.Namespace(example="example2", config=None, sets=None, variant=None, T=4.0, dt=0.04,
                              record_every=None, plants=3, transient=None, accuracy=None)
    setup = resolve_run(args)
    assert isinstance(setup.run, RunSettings)
    assert (setup.T, setup.dt, setup.steps, setup.plants, setup.record_every) == (4.0, 0.04, 100, 3, 0.08)
    assert setup.transient == get_example("example2").transient  # the example's T_tr (the CLI's T/4 rule is later)
    assert setup.with_run(transient=1.0).run == dataclasses.replace(setup.run, transient=1.0)
    study_run = default_run("example2", t_end=4.0, dt=0.04)
    assert isinstance(study_run, RunSettings) and study_run.t_end == study_run.T == 4.0


def test_the_chunk_key_hashes_the_former_study_run_fields():
    """The chunk key hashes the run as the former StudyRun did (its six fields, T as ``t_end``, no B), so that
    chunk caches written before the records were merged stay valid."""
    import dataclasses

    from torch_adaptive.studies._sweep import default_run

    run = default_run("example2", t_end=4.0, dt=0.04)
    assert run.chunk_fields() == {"t_end": 4.0, "dt": 0.04, "transient": 1.0, "record_every": 0.08,
                                  "path": "fused", "dtype": "float64"}
    assert dataclasses.replace(run, plants=7).chunk_fields() == run.chunk_fields()  # B is the chunk's own


def test_a_provisional_step_is_a_valid_run():
    """Before an accuracy probe the run holds the example's dt (example 2: 0.002) where it divides T and a given
    recording interval; where it does not (record_every 0.0025), the largest ladder step that does (0.0025), so that
    the one record is valid; the probe's choice replaces it."""
    import argparse

    from torch_adaptive.base._grid import is_multiple
    from torch_adaptive.commands import resolve_run

    args = argparse.Namespace(example="example2", config=None, sets=None, variant=None, T=12.0, dt=None,
                              record_every=None, plants=2, transient=0.0, accuracy=1e-3)
    assert resolve_run(args).run.dt == get_example("example2").dt == 0.002
    run = resolve_run(argparse.Namespace(**{**vars(args), "record_every": 0.0025})).run
    assert (run.dt, run.record_every, run.steps) == (0.0025, 0.0025, 4800)
    assert is_multiple(run.record_every, run.dt) and is_multiple(run.T, run.dt)
