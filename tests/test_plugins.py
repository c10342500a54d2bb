"""User examples and designs wherever a built-in one goes (issue 15, item 1): registration through the API,
``MODULE:ATTR`` on the command line, entry points, designs and specs that hash, compare and pickle (a process
pool runs them), the error messages, and the chunk code identity that covers the user's module.

The numbers are checked against a second route to the same computation: a user Part that returns the z2sin
Nussbaum function must give the built-in ``N_z2sin`` variant's metrics bit for bit (and not ``proposed``'s), and
a run through ``python -m torch_adaptive simulate mod:SPEC`` the metrics of ``build_example(spec)`` in-process.
Horizons are 50-100 steps.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import pandas as pd
import pytest

import torch_adaptive as ta
from torch_adaptive.design import _registry
from torch_adaptive.design._variants import DESIGNS

REPO = Path(__file__).resolve().parents[1]
MODULE = "plugmod_user"  # the user's module, written into tmp_path

# An order-3 strict-feedback plant of a user's own, unknown control direction (sign of b), per-plant delay
USER_SOURCE = textwrap.dedent('''
    import torch
    from dataclasses import replace

    from torch_adaptive import (NUSSBAUM_FUNCTIONS, PROPOSED, ExampleSpec, Part, PopulationSpec,
                                StrictFeedbackPlant)


    class Arm(StrictFeedbackPlant):
        """x1' = x2 + 0.1 sin x1, x2' = x3 - c x2, x3' = b u(t - tau) - a x3, y = x1 (1)."""

        order = 3
        parameter_names = ("a", "b", "c")
        nominal = dict(a=0.5, b=1.0, c=0.2)
        parameter_bounds = {"b": ("!= 0", "the input gain must not vanish")}

        def rhs(self, t, x, u_delayed, t_hold=None):
            return torch.stack([x[:, 1] + 0.1 * torch.sin(x[:, 0]), x[:, 2] - self.c * x[:, 1],
                                self.b * u_delayed - self.a * x[:, 2]], dim=1)  # (B, 3)

        def ctrl_coeffs(self):
            return torch.stack([torch.ones_like(self.b), torch.ones_like(self.b), torch.sign(self.b)], dim=1)


    class Sine(torch.nn.Module):
        def forward(self, t):
            return 0.5 * torch.sin(0.5 * t), 0.25 * torch.cos(0.5 * t)


    PARAMS = dict(sigma_s1=None, W0=0.08, W_s1_0=0.1, W_1_0=0.13, W_f_0=0.13, W_S_0=0.0, W_H_0=0.3, zeta0=0.0,
                  u_pre=0.0, nodes=3, nodes_S=2, lo=-2.0, hi=2.0, width=2.0, K=2.0, K_2=2.0, sigma=0.5,
                  gamma_s1=0.05, gamma_S=0.02, gamma_H=0.02, beta=1.0, vartheta=0.5, tau=0.05, u_min=-20.0,
                  u_max=20.0, k_1=18.0, k_2=108.0, k_3=216.0, C_1=2.0, C_2=2.0, C_3=2.0, gamma_1=0.05,
                  gamma_2=0.05, gamma_3=0.05, pi_2=0.05, pi_3=0.05, x0_1=0.2, x0_2=0.0, x0_3=0.0, xhat0_1=0.0,
                  xhat0_2=0.0, xhat0_3=0.0)

    ARM = ExampleSpec(name="arm", order=3, plant=Arm, plant_params=dict(Arm.nominal), reference=Sine,
                      params=PARAMS, t_end=10.0, dt=1e-3, transient=2.0,
                      population=PopulationSpec(scaled=("a", "b", "c"), signed=("b",),
                                                initial_offset={"x0_1": 0.1}),
                      tuning_ranges={"K": (0.5, 20.0), "C_1": (0.5, 5.0), "C_3": (0.5, 5.0)})
    ARM_BARE = replace(ARM, name="arm_bare", population=None, tuning_ranges=None)
    ARM_NO_RANGES = replace(ARM, name="arm_no_ranges", tuning_ranges=None)


    def my_z2sin(ctx):
        return NUSSBAUM_FUNCTIONS["z2sin"]


    MY_PART = Part("nussbaum", "my_z2sin", my_z2sin, about="the user's copy of z^2 sin z")
    MY_DESIGN = replace(PROPOSED, nussbaum=MY_PART, name="my_z2sin")
    UNNAMED = replace(PROPOSED, nussbaum="expcos")  # keeps the name "proposed": taken as its attribute's name
    NOT_A_SPEC = 3
''')


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """The user's module in tmp_path (imported from there), with the registry restored afterwards."""
    path = tmp_path / f"{MODULE}.py"
    path.write_text(USER_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    saved = (dict(_registry._REGISTRY.examples), set(_registry._REGISTRY.user_designs),
             dict(_registry._REGISTRY.origins), dict(_registry._REGISTRY.texts), dict(DESIGNS))
    _registry.reset_entry_points()
    yield path
    sys.modules.pop(MODULE, None)
    reg = _registry._REGISTRY
    reg.examples, reg.user_designs, reg.origins, reg.texts = (saved[0], saved[1], saved[2], saved[3])
    DESIGNS.clear()
    DESIGNS.update(saved[4])
    _registry.reset_entry_points()


def _short_metrics(example, variant, batch=2, t_end=0.05, dt=1e-3):
    loop = ta.build_example(example, variant, batch=batch)
    return ta.simulate(loop, t_end, dt, transient=0.0).metrics_frame()


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                MPLBACKEND="Agg", OMP_NUM_THREADS="1")


# ------------------------------------------------------------------------------------------------ the API
def test_public_names():
    for name in ("register_example", "register_design", "resolve_example", "resolve_design", "Design", "Part",
                 "ExampleSpec", "PopulationSpec", "PROPOSED", "VARIANTS", "EXTENSIONS", "DESIGNS"):
        assert name in ta.__all__ and getattr(ta, name) is not None
    assert ta.PROPOSED is ta.VARIANTS["proposed"] and ta.PROPOSED.name == "proposed"


def test_register_through_the_api(user_module):
    mod = __import__(MODULE)
    spec = ta.register_example(mod.ARM)
    assert ta.get_example("arm") is spec
    design = ta.register_design("mine", mod.MY_DESIGN)
    assert design.name == "mine" and ta.DESIGNS["mine"] == mod.MY_DESIGN
    # the user Part is what runs: the metrics of z2sin exactly, not proposed's z2cos
    mine = _short_metrics("arm", "mine")
    builtin = _short_metrics("arm", "N_z2sin")
    proposed = _short_metrics("arm", "proposed")
    pd.testing.assert_frame_equal(mine, builtin)
    assert not mine.equals(proposed)
    ta.register_example(mod.ARM)  # the same spec again: allowed
    with pytest.raises(ValueError, match="the name 'example1' is taken by a built-in example"):
        ta.register_example(replace(mod.ARM, name="example1"))
    with pytest.raises(ValueError, match="the name 'proposed' is taken by a built-in design"):
        ta.register_design("proposed", mod.MY_DESIGN)
    with pytest.raises(ValueError, match="^design: expected a Design, got ExampleSpec"):
        ta.register_design("x", mod.ARM)


def test_with_part_and_replace():
    swapped = ta.PROPOSED.with_part("nussbaum", "z2sin")
    assert swapped == ta.VARIANTS["N_z2sin"] and swapped.name == "proposed+nussbaum=z2sin"
    assert ta.PROPOSED.with_part("sat_aux", "none", name="mine").name == "mine"
    assert replace(ta.PROPOSED, dsc_filter="exact") == ta.VARIANTS["no_dsc"]
    with pytest.raises(ValueError, match="^role: unknown role 'nussbaun'"):
        ta.PROPOSED.with_part("nussbaun", "z2sin")


def test_designs_and_specs_hash_compare_and_pickle(user_module):
    mod = __import__(MODULE)
    designs = list(ta.DESIGNS.values()) + [mod.MY_DESIGN]
    assert len({hash(d) for d in designs}) == len(designs)  # every design distinct, hashable
    for design in designs:
        back = pickle.loads(pickle.dumps(design))
        assert back == design and hash(back) == hash(design) and back.name == design.name
    assert hash(ta.VARIANTS["no_sigma"]) == hash(replace(ta.PROPOSED, forced={"sigma_s1": 0.0, "sigma": 0.0}))
    assert ta.Design() == ta.PROPOSED  # the name is a label, not part of equality
    specs = [ta.EXAMPLE1, ta.EXAMPLE2, ta.get_example("chain3"), mod.ARM]
    for spec in specs:
        back = pickle.loads(pickle.dumps(spec))
        assert back == spec and hash(back) == hash(spec)
    assert ta.get_example("chain3") == ta.get_example("chain3") and ta.get_example("chain3") != mod.ARM
    assert len(set(specs)) == 4


def test_plan_ablation_takes_design_and_spec_objects(user_module, tmp_path):
    from torch_adaptive.studies._ablation import plan_ablation
    from torch_adaptive.studies._sweep import StudyRun

    mod = __import__(MODULE)
    run = StudyRun(T=0.05, dt=1e-3, transient=0.0)
    plan = plan_ablation(mod.ARM, tmp_path / "abl", variants=[ta.PROPOSED, mod.MY_DESIGN], n_plants=3, run=run)
    assert plan.example == "arm" and plan.variants == ["proposed", "my_z2sin"]
    task = plan.tasks["my_z2sin"][0]
    assert task.design == mod.MY_DESIGN and task.example_spec == mod.ARM and task.user_code
    assert Path(task.chunk_dir).name == "my_z2sin"
    with pytest.raises(ValueError, match="unnamed Design"):
        plan_ablation(mod.ARM, tmp_path / "x", variants=[ta.Design(nussbaum="expcos")], n_plants=2, run=run)


def test_a_pickled_design_runs_in_a_process_pool(user_module, tmp_path):
    """A chunk of the user's example and Part, run in a spawned worker, equals the same chunk run here."""
    from torch_adaptive.studies._sweep import ChunkTask, StudyRun, simulate_chunk

    mod = __import__(MODULE)
    ta.register_example(mod.ARM)
    ta.register_design("my_z2sin", mod.MY_DESIGN)
    task = ChunkTask(study="test", example="arm", variant="my_z2sin", index_name="plant", start=0, stop=2,
                     run=StudyRun(T=0.05, dt=1e-3, transient=0.0), base={"b": -1.0}, chunk_dir=str(tmp_path))
    here, _ = simulate_chunk(task)
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        there, _ = pool.submit(simulate_chunk, task).result(timeout=300)
    pd.testing.assert_frame_equal(here, there)
    assert (here["variant"] == "my_z2sin").all()


# ------------------------------------------------------------------------------------------------ code identity
def test_editing_the_user_module_changes_the_chunk_key(user_module, tmp_path):
    from torch_adaptive.studies._sweep import ChunkTask, StudyRun

    mod = __import__(MODULE)
    ta.register_example(mod.ARM)

    def key():
        return ChunkTask(study="t", example="arm", variant="proposed", index_name="plant", start=0, stop=1,
                         run=StudyRun(T=1.0, dt=1e-3, transient=0.0), chunk_dir=str(tmp_path)).key

    before = key()
    assert key() == before
    user_module.write_text(USER_SOURCE.replace("0.1 * torch.sin(x[:, 0])", "0.2 * torch.sin(x[:, 0])"))
    assert key() != before
    builtin = ChunkTask(study="t", example="example2", variant="proposed", index_name="plant", start=0, stop=1,
                        run=StudyRun(T=1.0, dt=1e-3, transient=0.0))
    assert builtin.user_code == "" and builtin.example_spec is None and builtin.design is None
    # a spec registered from a script (library plant, no user module): its declared values are in the key
    keys = []
    for sigma in (6.8, 6.9):
        _registry._REGISTRY.examples.pop("ex2_mine", None)
        ta.register_example(replace(ta.EXAMPLE2, name="ex2_mine", params={**ta.EXAMPLE2.params, "sigma": sigma}))
        keys.append(ChunkTask(study="t", example="ex2_mine", variant="proposed", index_name="plant", start=0,
                              stop=1, run=StudyRun(T=1.0, dt=1e-3, transient=0.0)).key)
    assert keys[0] != keys[1]


# ------------------------------------------------------------------------------------------------ entry points
def test_entry_points_are_read_when_a_name_is_looked_up(user_module, tmp_path, monkeypatch):
    site = tmp_path / "site"
    info = site / "plugdist-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: plugdist\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[torch_adaptive.examples]\narm_ep = {MODULE}:ARM\n\n"
                                           f"[torch_adaptive.designs]\nep_design = {MODULE}:MY_DESIGN\n")
    monkeypatch.syspath_prepend(str(site))
    _registry.reset_entry_points()
    assert MODULE not in sys.modules  # nothing imported before a look-up
    spec = ta.get_example("arm_ep")
    assert spec.name == "arm_ep" and spec.order == 3
    design = ta.resolve_design("ep_design")
    assert design.name == "ep_design" and design.nussbaum.name == "my_z2sin"
    assert "ep_design" in ta.DESIGNS
    with pytest.raises(ValueError, match="unknown example 'nope'.*'arm_ep'"):
        ta.get_example("nope")


# ------------------------------------------------------------------------------------------------ MODULE:ATTR
def test_resolve_errors_name_what_was_expected(user_module):
    cases = [
        (ta.resolve_example, "no_such_module_x:ARM", r"cannot import 'no_such_module_x': ModuleNotFoundError"),
        (ta.resolve_example, f"{MODULE}:MISSING", rf"module '{MODULE}' has no attribute 'MISSING'"),
        (ta.resolve_example, f"{MODULE}:NOT_A_SPEC", "expected an ExampleSpec, got int"),
        (ta.resolve_design, f"{MODULE}:ARM", "expected a Design, got ExampleSpec"),
        (ta.resolve_example, f"{MODULE}:", "expected MODULE:ATTR"),
        (ta.resolve_design, "no_such_variant", "unknown variant 'no_such_variant'"),
    ]
    for resolve, text, message in cases:
        with pytest.raises(ValueError, match=message):
            resolve(text)
    (user_module.parent / "plugmod_broken.py").write_text("raise ImportError('needs the lab driver')\n")
    with pytest.raises(ValueError, match="ImportError: needs the lab driver"):
        ta.resolve_example("plugmod_broken:X")
    sys.modules.pop("plugmod_broken", None)
    assert ta.resolve_design(f"{MODULE}:UNNAMED").name == "UNNAMED"  # a derived name would shadow "proposed"
    assert ta.resolve_example(f"{MODULE}:ARM").name == "arm"


def _cli(args, cwd):
    return subprocess.run([sys.executable, "-m", "torch_adaptive", *args], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=600)


def test_cli_simulate_with_module_attr(user_module, tmp_path):
    proc = _cli(["simulate", f"{MODULE}:ARM", "--variant", f"{MODULE}:MY_DESIGN", "--T", "0.05", "--dt", "1e-3",
                 "--plants", "2", "--transient", "0", "--out", "out"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    written = pd.read_csv(tmp_path / "out" / "arm_metrics.csv")
    mod = __import__(MODULE)
    expected = _short_metrics(mod.ARM, mod.MY_DESIGN)
    for column in ("rms_z1", "peak_zeta", "tv_u"):
        assert written[column].tolist() == pytest.approx(expected[column].tolist(), rel=1e-8)  # CSV: 10 digits
    config = (tmp_path / "out" / "config.toml").read_text()
    assert f'example = "{MODULE}:ARM"' in config and f'variant = "{MODULE}:MY_DESIGN"' in config


def test_cli_ablate_with_module_attr_variants(user_module, tmp_path):
    proc = _cli(["ablate", f"{MODULE}:ARM", "--variants", "proposed", f"{MODULE}:MY_DESIGN", "N_z2sin",
                 "--plants", "3", "--T", "0.08", "--dt", "1e-3", "--executor", "process", "--workers", "1",
                 "--out", "out"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    per_plant = pd.read_csv(tmp_path / "out" / "per_plant.csv")
    assert set(per_plant["variant"]) == {"proposed", "my_z2sin", "N_z2sin"}
    mine = per_plant[per_plant["variant"] == "my_z2sin"].reset_index(drop=True)
    builtin = per_plant[per_plant["variant"] == "N_z2sin"].reset_index(drop=True)
    assert mine["rms_z1"].tolist() == builtin["rms_z1"].tolist()  # the user's Part, run in a worker process
    assert "my_z2sin" in (tmp_path / "out" / "summary.md").read_text()


def test_cli_errors_are_one_line_and_exit_2(user_module, tmp_path, capsys):
    from torch_adaptive.cli import main

    cases = [
        (["simulate", f"{MODULE}:MISSING", "--out", "o"], "has no attribute 'MISSING'"),
        (["check", f"{MODULE}:NOT_A_SPEC"], "expected an ExampleSpec, got int"),
        (["simulate", "example2", "--variant", f"{MODULE}:ARM", "--out", "o"], "expected a Design, got ExampleSpec"),
        (["ablate", f"{MODULE}:ARM_BARE", "--plants", "2", "--out", "o"], "add ExampleSpec.population"),
        (["tune", f"{MODULE}:ARM_BARE", "--samples", "2", "--out", "o"], "add ExampleSpec.population"),
        (["tune", f"{MODULE}:ARM_NO_RANGES", "--samples", "2", "--out", "o"], "add ExampleSpec.tuning_ranges"),
        (["margins", f"{MODULE}:ARM", "--out", "o"], "add ExampleSpec.margin_grid"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, (argv, err)
        assert not (tmp_path / "o").exists()


def test_check_reads_the_user_example(user_module, capsys):
    from torch_adaptive.cli import main

    assert main(["check", f"{MODULE}:ARM"]) in (0, 1)
    out = capsys.readouterr().out
    assert "arm" in out and "(76)" in out


def test_tune_reads_the_declared_ranges(user_module, tmp_path):
    from torch_adaptive.studies._sweep import StudyRun
    from torch_adaptive.studies._tuning import plan_tuning

    mod = __import__(MODULE)
    plan = plan_tuning(mod.ARM, "proposed", 5, tmp_path, run=StudyRun(T=0.05, dt=1e-3, transient=0.0))
    assert plan.parameters == ("K", "C_1", "C_3")
    drawn = plan.candidates.iloc[1:]
    for name, (lo, hi) in mod.ARM.tuning_ranges.items():
        assert ((drawn[name] >= lo) & (drawn[name] <= hi)).all()
    assert plan.candidates.iloc[0]["C_3"] == mod.PARAMS["C_3"]
    with pytest.raises(ValueError, match="add ExampleSpec.tuning_ranges"):
        plan_tuning(mod.ARM_BARE, "proposed", 5, tmp_path)


def test_not_applicable_reads_the_user_design(user_module):
    from torch_adaptive.studies._summary import not_applicable

    mod = __import__(MODULE)
    multi = ta.register_design("my_multi", replace(mod.MY_DESIGN, structure="multi_nussbaum"))
    assert not_applicable("my_multi") == not_applicable("multi_nussbaum") and multi.name == "my_multi"
    assert not_applicable(mod.MY_DESIGN) == not_applicable("proposed")
