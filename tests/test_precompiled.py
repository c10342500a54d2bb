"""Precompiled steps on disk (torch_adaptive.sim._precompiled): a later process loads the step saved by an earlier
one, and the loaded step gives bit for bit what the ordinary ``torch.compile`` path gives, for the parameters of
the current system (never those it was saved with).

The reference is the ordinary compiled path (``$TORCH_ADAPTIVE_PRECOMPILED=off``), itself checked against the
eager paths by tests/test_compiled.py and the simulator's tests; here the comparison is exact (torch.equal).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torch_adaptive.sim import _precompiled as P

REPO = Path(__file__).resolve().parents[1]

# One process of the cross-process test: each job ("A": seed 1, "B": seed 2, "C": seed 1 under N_expcos; tau at
# its nominal value so that all three have the same queue length, hence the same shapes and the same file) runs
# 60 steps of Example 2 for 2 plants on the compiled path, the precompiled cache on or off, and saves the metrics,
# the final state and the recorded series, with where the step came from.
SCRIPT = r"""
import json, logging, os, sys, torch
logging.basicConfig(level=logging.WARNING)
import torch_adaptive as ta
from torch_adaptive.sim._precompiled import Precompiled
out, jobs = sys.argv[1], json.loads(sys.argv[2])
nominal = ta.get_example("example2").defaults()
sources, results = {}, {}
for name, seed, variant, off in jobs:
    pop = ta.sample_population("example2", 2, seed, nominal, dt=0.0)
    over = {c: torch.tensor(pop[c].to_numpy()) for c in pop.columns if c not in ("plant", "tau")}
    system = ta.build_example("example2", variant, batch=2, overrides=over)
    os.environ["TORCH_ADAPTIVE_PRECOMPILED"] = "off" if off else ""
    r = ta.simulate(system, 0.06, 1e-3, path="compiled", progress=False)
    (run,) = system.__dict__["_compiled_chunks"].values()
    step = [c.cell_contents for c in run.__closure__ if isinstance(c.cell_contents, Precompiled)]
    sources[name] = step[0].source if step else None
    results[name] = {"metrics": r.metrics, "final": r.final_state, "series": r.series}
torch.save(results, out + ".pt")
json.dump(sources, open(out + ".json", "w"))
"""


def _run(tmp_path: Path, tag: str, jobs: list) -> tuple[dict, dict, str]:
    env = dict(os.environ, TORCH_ADAPTIVE_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out = tmp_path / tag
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out), json.dumps(jobs)], env=env, capture_output=True,
                          text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return torch.load(f"{out}.pt"), json.loads(Path(f"{out}.json").read_text()), proc.stderr


def _same(a: dict, b: dict) -> bool:
    """Bit for bit: final state, every metric (NaN where the other has NaN), every recorded series."""
    def equal(x, y):
        return x.shape == y.shape and bool(((x == y) | (x.isnan() & y.isnan())).all())

    return (equal(a["final"], b["final"]) and a["metrics"].keys() == b["metrics"].keys()
            and all(equal(a["metrics"][k], b["metrics"][k]) for k in a["metrics"])
            and all(equal(a["series"][k], b["series"][k]) for k in a["series"]))


def test_saved_step_loads_in_a_new_process_bit_identical_for_other_parameters(tmp_path):
    # process 1: save A's step, then the ordinary path's A, B and C (the references)
    ref, src1, log = _run(tmp_path, "first", [["A", 1, "proposed", False], ["refA", 1, "proposed", True],
                                            ["refB", 2, "proposed", True], ["refC", 1, "N_expcos", True]])
    assert src1 == {"A": "saved", "refA": None, "refB": None, "refC": None}, log[-3000:]
    assert len(list((tmp_path / "cache" / "precompiled").glob("*.pt2"))) == 1
    # process 2: A and B load A's file (B: other parameter values, same shapes); C's Nussbaum function differs
    # (a guard aot_compile cannot save, checked by its recorded identity): not loaded, compiled and saved again
    new, src2, log = _run(tmp_path, "second", [["A", 1, "proposed", False], ["B", 2, "proposed", False],
                                               ["C", 1, "N_expcos", False]])
    assert src2 == {"A": "loaded", "B": "loaded", "C": "saved"}, log[-3000:]
    assert "_nussbaum._expcos" in log  # the warning names the differing function
    assert _same(ref["A"], ref["refA"])  # saving process: the aot_compile'd step is the ordinary one
    assert _same(new["A"], ref["refA"])
    assert _same(new["B"], ref["refB"])
    assert _same(new["C"], ref["refC"])
    # the three runs differ (else the comparisons above could not fail on stale parameters or functions)
    assert not torch.equal(ref["refA"]["final"], ref["refB"]["final"])
    assert not torch.equal(ref["refA"]["final"], ref["refC"]["final"])


# ------------------------------------------------------------------------------------- small, in-process
class _Gain(torch.nn.Module):
    def __init__(self, k: torch.Tensor, shape) -> None:
        super().__init__()
        self.register_buffer("k", k)
        self.shape = shape


def _tanh(x):
    return torch.tanh(x)


def _sin(x):
    return torch.sin(x)


def _step_of(gain: _Gain):
    def step(x):
        return gain.shape(gain.k * x) + 1.0  # (B,)

    def one(x):
        return (step(x),)

    return one


def _precompiled_of(gain, cache: Path, monkeypatch):
    """A new precompiled step (nothing built yet: as a new process sees it) and the ordinary compiled step."""
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", str(cache))
    one = _step_of(gain)

    def ordinary():
        return torch.compile(one, fullgraph=True, dynamic=False)

    step = P.precompiled(one, ordinary, gain, ("test",), {})
    step.begin()
    return step, ordinary()


def test_small_step_other_buffer_values_other_function_broken_file_and_off(tmp_path, monkeypatch, caplog):
    x = torch.linspace(-1.0, 1.0, 5, dtype=torch.float64)  # (B,)
    two = torch.full((5,), 2.0, dtype=torch.float64)
    first, reference = _precompiled_of(_Gain(two, _tanh), tmp_path, monkeypatch)
    (y,) = first(x)
    assert first.source == "saved"
    assert torch.equal(y, reference(x)[0])
    torch.testing.assert_close(y, torch.tanh(2.0 * x) + 1.0, rtol=1e-15, atol=1e-15)
    # another buffer value (a new system, same structure): loaded, and it reads the new buffer
    k = torch.arange(5, dtype=torch.float64)
    other, reference = _precompiled_of(_Gain(k, _tanh), tmp_path, monkeypatch)
    (y,) = other(x)
    assert other.source == "loaded"
    assert torch.equal(y, reference(x)[0])
    torch.testing.assert_close(y, torch.tanh(k * x) + 1.0, rtol=1e-15, atol=1e-15)
    # another function in the closure: same key, refused by its identity, compiled (and saved) again
    with caplog.at_level(logging.WARNING, logger=P.__name__):
        sin, reference = _precompiled_of(_Gain(k, _sin), tmp_path, monkeypatch)
        (y,) = sin(x)
    assert sin.source == "saved" and "test_precompiled._sin" in caplog.text
    assert torch.equal(y, reference(x)[0])
    torch.testing.assert_close(y, torch.sin(k * x) + 1.0, rtol=1e-15, atol=1e-15)
    # a broken file: a warning and the step compiled again, never an error
    (path,) = (tmp_path / "precompiled").glob("*.pt2")
    path.write_bytes(b"not a pickle")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=P.__name__):
        broken, reference = _precompiled_of(_Gain(k, _sin), tmp_path, monkeypatch)
        (y,) = broken(x)
    assert broken.source == "saved" and "not loading" in caplog.text
    assert torch.equal(y, reference(x)[0])
    # arguments the saved guards refuse (a later run of the same step, begin() checks again): torch.compile
    caplog.clear()
    x32 = x.to(torch.float32)
    with caplog.at_level(logging.WARNING, logger=P.__name__):
        broken.begin()
        (y,) = broken(x32)
    assert broken.source == "fallback" and "guards fail" in caplog.text
    assert torch.equal(y, reference(x32)[0])
    # off: no precompiled step
    for value in ("off", "0"):
        monkeypatch.setenv("TORCH_ADAPTIVE_PRECOMPILED", value)
        assert P.precompiled(_step_of(_Gain(k, _sin)), None, None, (), {}) is None
    monkeypatch.delenv("TORCH_ADAPTIVE_PRECOMPILED")
    monkeypatch.setenv("TORCH_ADAPTIVE_CACHE", "off")
    assert P.precompiled(_step_of(_Gain(k, _sin)), None, None, (), {}) is None


def test_key_follows_a_users_class_source_and_refuses_a_class_without_one(tmp_path, monkeypatch):
    plant = tmp_path / "my_plant_for_precompiled.py"
    plant.write_text("import torch\nclass Plant(torch.nn.Module):\n    gain = 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    module = importlib.import_module("my_plant_for_precompiled")
    args = (torch.zeros(3),)
    before = P.artifact_key(module.Plant(), ("k",), args)
    assert P.artifact_key(module.Plant(), ("k",), args) == before  # deterministic
    assert P.artifact_key(module.Plant(), ("other",), args) != before
    assert P.artifact_key(module.Plant(), ("k",), (torch.zeros(4),)) != before  # the arguments' shapes
    import torch._inductor.config as inductor_config

    with inductor_config.patch({"cpp.cxx": ("/nonexistent/c++",)}):  # another compiler: another file
        assert P.artifact_key(module.Plant(), ("k",), args) != before
    plant.write_text("import torch\nclass Plant(torch.nn.Module):\n    gain = 2.0\n")  # the user edits the plant
    module = importlib.reload(module)
    assert P.artifact_key(module.Plant(), ("k",), args) != before
    nowhere = type("Nowhere", (torch.nn.Module,), {"__module__": "no_such_module_anywhere"})
    with pytest.raises(ValueError, match="no source file for no_such_module_anywhere.Nowhere"):
        P.artifact_key(nowhere(), ("k",), args)
