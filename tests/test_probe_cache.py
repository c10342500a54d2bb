"""The accuracy probe's on-disk cache (studies/_accuracy.py) and when a study probes at all (commands/_common.py).

A probe run is stored under a key of everything its metrics depend on; identical inputs read it back (no
simulation, the same numbers), any changed input is another key. A study with a given step (``--dt``) probes
only when asked (``--estimate-error`` or an explicit ``--accuracy``).
"""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import pytest
import torch

from torch_adaptive.studies import _accuracy as accuracy

T, T_TR, DT = 0.2, 0.05, 0.01  # a short Example 2 run: 20 steps at dt, 40 at dt/2


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture
def simulations(monkeypatch):
    """The number of simulate() calls the probe makes."""
    from torch_adaptive.sim import _simulate

    calls = []
    real = _simulate.simulate

    def counting(*args, **kwargs):
        calls.append(args[2])
        return real(*args, **kwargs)

    monkeypatch.setattr(_simulate, "simulate", counting)
    return calls


def _prober(**changes):
    values = dict(example="example2", variant="proposed", overrides={}, t_end=T, transient=T_TR, probe_plants=2,
                  seed=0, path="fused")
    values.update(changes)
    return accuracy._Prober(values["example"], values["variant"], values["overrides"], values["t_end"],
                            values["transient"], values["probe_plants"], values["seed"], values["path"])


def test_identical_inputs_read_the_stored_runs(cache, simulations):
    first = accuracy.estimate_error("example2", "proposed", {}, T, T_TR, DT, probe_plants=2, path="fused")
    assert sorted(simulations) == [DT / 2, DT] and len(list((cache / "probe").glob("*.json"))) == 2
    second = accuracy.estimate_error("example2", "proposed", {}, T, T_TR, DT, probe_plants=2, path="fused")
    assert len(simulations) == 2  # nothing simulated again
    assert second == first  # bit for bit: every per-metric bound, the error, the mismatches


def test_cached_metrics_equal_a_fresh_run(cache, monkeypatch):
    cached = _prober()
    cached.metrics(DT)  # stored
    stored = _prober().metrics(DT)  # read back
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", "off")
    fresh = _prober().metrics(DT)
    assert json.dumps(stored) == json.dumps(fresh)  # floats through JSON exact (repr round trip), NaN, bools kept
    assert set(stored) >= set(accuracy.PROBED_METRICS) and len(stored["rms_z1"]) == 3
    assert _prober().cached == 0 and accuracy.probe_cache_path(_prober().run_key(DT)) is None


def test_choose_step_counts_cached_runs(cache, simulations):
    kwargs = dict(probe_plants=2, candidates=(0.02, 0.01), path="fused", rel=0.5)
    first = accuracy.choose_step("example2", "proposed", {}, T, T_TR, **kwargs)
    runs = len(simulations)
    again = accuracy.choose_step("example2", "proposed", {}, T, T_TR, **kwargs)
    assert len(simulations) == runs and again.probe_cached == runs and first.probe_cached == 0
    assert (again.dt, again.error, again.probed) == (first.dt, first.error, first.probed)
    assert again.describe()["probe_cached"] == runs


@pytest.mark.parametrize("change", [
    dict(example="example1"), dict(variant="no_dsc"), dict(overrides={"k_1": 10.0}), dict(t_end=0.4),
    dict(transient=0.1), dict(seed=1), dict(probe_plants=3), dict(path="compiled"), "dt", "dtype", "code",
])
def test_each_changed_input_is_another_key(cache, monkeypatch, change):
    base = accuracy.probe_cache_path(_prober().run_key(DT))
    if change == "dt":
        other = accuracy.probe_cache_path(_prober().run_key(DT / 2))
    elif change == "dtype":
        previous = torch.get_default_dtype()
        torch.set_default_dtype(torch.float32 if previous == torch.float64 else torch.float64)
        try:
            other = accuracy.probe_cache_path(_prober().run_key(DT))
        finally:
            torch.set_default_dtype(previous)
    elif change == "code":
        from torch_adaptive.studies import _sweep

        monkeypatch.setattr(_sweep, "code_identity", lambda: "torch_adaptive 0.1.0 source edited")
        other = accuracy.probe_cache_path(_prober().run_key(DT))
    else:
        other = accuracy.probe_cache_path(_prober(**change).run_key(DT))
    assert base.parent == other.parent == cache / "probe"
    assert other != base


def test_a_changed_input_simulates_again(cache, simulations):
    accuracy.estimate_error("example2", "proposed", {}, T, T_TR, DT, probe_plants=2, path="fused")
    accuracy.estimate_error("example2", "proposed", {"k_1": 10.0}, T, T_TR, DT, probe_plants=2, path="fused")
    assert len(simulations) == 4


def test_a_corrupt_entry_is_simulated_again(cache, simulations):
    prober = _prober()
    prober.metrics(DT)
    path = accuracy.probe_cache_path(prober.run_key(DT))
    path.write_text("{not json")
    assert json.dumps(_prober().metrics(DT)) == json.dumps(prober.metrics(DT)) and len(simulations) == 2


def _args(**values):
    return argparse.Namespace(**{"estimate_error": False, "accuracy": None, **values})


class _Setup(SimpleNamespace):
    def choose_step(self, variant, overrides, delays=()):
        self.probed.append(variant)
        return SimpleNamespace(dt=0.02)

    def run_at(self, step):
        return ("run at", step.dt)


@pytest.mark.parametrize("args, config, dt_given, probes", [
    (_args(), {}, None, True),  # the step is chosen: always probed
    (_args(), {}, 0.01, False),  # --dt: the default REL alone does not probe
    (_args(estimate_error=True), {}, 0.01, True),
    (_args(accuracy=1e-3), {}, 0.01, True),  # an explicit --accuracy estimates the given step's error
    (_args(), {"accuracy": {"rel": 1e-3}}, 0.01, True),  # a replayed config.toml asks for it too
])
def test_a_given_step_is_probed_only_when_asked(args, config, dt_given, probes):
    from torch_adaptive.commands._common import probe_wanted, study_step

    assert probe_wanted(args, config, dt_given) is probes
    setup = _Setup(config=config, dt_given=dt_given, run=SimpleNamespace(dt=0.01), probed=[])
    step, run = study_step(setup, args, "proposed", {})
    assert (setup.probed == ["proposed"]) is probes
    # unprobed: the run at the given step, as run_at builds it for a probe's choice of that step
    assert (step, run) == ((SimpleNamespace(dt=0.02), ("run at", 0.02)) if probes else (None, ("run at", 0.01)))


@pytest.mark.parametrize("command", ["simulate", "ablate", "margins", "tune"])
def test_every_probing_command_has_estimate_error(command):
    from torch_adaptive.cli import build_parser

    parser = build_parser(commands=[command])
    args = parser.parse_args([command, "example2", "--out", "x", "--estimate-error"])
    assert args.estimate_error is True
    assert parser.parse_args([command, "example2", "--out", "x"]).estimate_error is False


def test_simulate_estimate_error_estimates_the_run_step(cache):
    from torch_adaptive.commands.simulate import resolve_simulation

    args = argparse.Namespace(example="example2", config=None, sets=[], variant=None, dt=0.01, T=1.0,
                              record_every=None, accuracy=None, plants=None, transient=None, estimate_error=True)
    setup, _ = resolve_simulation(args)
    assert setup.accuracy == accuracy.DEFAULT_REL and setup.dt_given and setup.dt == 0.01
    args.estimate_error = False
    assert resolve_simulation(args)[0].accuracy is None  # without it: no probe


def test_the_cache_lives_in_the_user_cache_dir(monkeypatch, tmp_path):
    from torch_adaptive.base._provenance import PACKAGE_ROOT
    from torch_adaptive.base._user_cache import cache_dir

    monkeypatch.delenv("TORCH_ADAPTIVE_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "torch_adaptive"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "torch_adaptive"
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", "off")
    assert cache_dir() is None
    monkeypatch.delenv("TORCH_ADAPTIVE_CACHE")
    assert PACKAGE_ROOT.parent not in cache_dir().parents  # never inside the repository
