"""The typed parameter model (design._parameters) and the designs' parts (design._variants).

Issue 9: one mapping to and from the spec's names, records validated once at the boundary, and a Design whose
parts declare what they read, integrate and provide. The declarations are checked against the modules the
parts build: a parameter a design declares it reads changes its trajectory, one it does not declare leaves the
trajectory bit for bit as it was (a perturbation test over a batch, one perturbed parameter a plant).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torch_adaptive.design._examples import EXAMPLE_RECORD, build_example, get_example, record_for, resolve_config
from torch_adaptive.design._parameters import PARAMETERS, Parameters, RunSettings, roles, spec_index
from torch_adaptive.design._variants import DESIGNS, PARTS, Design, design_of
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies._summary import not_applicable
from torch_adaptive.studies._tuning import design_parameters

EXAMPLES = ("example1", "example2", "chain2", "chain3", "chain4", "chain5")


# ------------------------------------------------------------------------------------------------ the mapping
@pytest.mark.parametrize("name", EXAMPLES)
def test_every_example_parameter_is_mapped_and_round_trips(name):
    spec = get_example(name)
    defaults = spec.defaults()
    mapped = set(spec_index(spec.order)) | set(spec.plant_params)
    assert set(defaults) == mapped, set(defaults) ^ mapped  # no unmapped name, no mapped name missing
    params = Parameters.from_spec(defaults, spec.order, spec.plant_params)
    assert params.to_spec() == defaults
    assert params.gains.surface == tuple(defaults[f"C_{i}"] for i in range(1, spec.order + 1))
    assert params.gains.filter_time == tuple(defaults[f"pi_{i}"] for i in range(2, spec.order + 1))
    assert params.observer.gains == tuple(defaults[f"k_{i}"] for i in range(1, spec.order + 1))
    assert params.actuator.delay == defaults["tau"] and params.networks.nodes_input == defaults["nodes_S"]


def test_records_are_frozen_and_replace_validates_again():
    params = get_example("example2").parameters()
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.gains.nussbaum_rate = 5.0  # type: ignore[misc]
    assert params.replace(K=5.0).gains.nussbaum_rate == 5.0 and params.gains.nussbaum_rate == 45.0
    with pytest.raises(ValueError, match=r"^C_1: expected > 0"):
        params.replace(C_1=-1.0)


def test_sigma_s1_follows_sigma_unless_set():
    params = get_example("example2").parameters()
    assert params.gains.leak_step1 is None and params.gains.leak_of_step1 == params.gains.leak == 6.8
    assert get_example("example2").parameters({"sigma_s1": 0.0}).gains.leak_of_step1 == 0.0


def test_the_role_table_names_every_parameter_once_with_its_equation():
    rows = roles(2)
    names = [row["name"] for row in rows]
    assert len(names) == len(set(names))
    assert {"C_1", "C_2", "pi_2", "K", "gamma_S", "tau"} <= set(names)
    assert all(row["where"] and row["symbol"] for row in rows)
    assert {info.record for info in PARAMETERS} == {"plant", "observer", "networks", "gains", "compensators",
                                                    "actuator", "delay_robust"}


@pytest.mark.parametrize("sets, match", [
    ({"C_1": -1.0}, r"^--set C_1=-1.0: expected > 0"),
    ({"nodes": 2.5}, r"^--set nodes=2.5: expected a whole number"),
    ({"K": "abc"}, r"^--set K=abc: expected a number"),
    ({"sigam": 1.0}, r"did you mean sigma\?"),
])
def test_the_command_line_boundary_names_the_flag(sets, match):
    with pytest.raises(ValueError, match=match):
        resolve_config("example2", None, sets)


def test_a_file_value_is_named_by_its_table():
    with pytest.raises(ValueError, match=r"^\[parameters\] gamma_S: expected >= 0"):
        resolve_config("example2", {"parameters": {"gamma_S": -0.1}}, {})


def test_build_example_takes_validated_parameters_as_they_are():
    params = get_example("example2").parameters({"K": 5.0})
    a = build_example("example2", overrides=params)
    b = build_example("example2", overrides={"K": 5.0})
    assert torch.equal(a.controller.nussbaum_rate, b.controller.nussbaum_rate)


@pytest.mark.parametrize("kwargs, match", [
    (dict(T=1.0, dt=0.3, transient=0.0, record_every=0.3), r"^T=1: expected a whole number of steps"),
    (dict(T=1.0, dt=0.1, transient=-1.0, record_every=0.1), r"^transient=-1.0"),
    (dict(T=1.0, dt=0.1, transient=0.0, record_every=0.15), r"^record_every=0.15: expected a positive multiple"),
    (dict(T=1.0, dt=0.1, transient=0.0, record_every=0.1, plants=0), r"^plants=0"),
    (dict(T=1.0, dt=0.1, transient=0.0, record_every=0.1, path="fast"), r"^path='fast'"),
])
def test_run_settings_are_checked_when_made(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RunSettings(**kwargs)


def test_run_settings_table_has_every_number_changing_key():
    run = RunSettings(T=2.0, dt=0.01, transient=0.5, record_every=0.05, plants=3, path="fused")
    assert run.steps == 200
    assert run.table() == dict(T=2.0, dt=0.01, transient=0.5, record_every=0.05, plants=3, path="fused")


# ------------------------------------------------------------------------------------------------ the parts
def test_a_design_holds_parts_and_names_are_resolved():
    design = Design(residual="exact")
    assert design.residual is PARTS["residual"]["exact"] and design.structure.name == "observer"
    multi = design_of("multi_nussbaum")
    assert multi.observer is None and multi.last_step is None and multi.sat_aux is None
    assert design_of("no_delay_comp").residual is None  # no integral compensator: no residual part
    with pytest.raises(ValueError, match=r"^nussbaum: unknown part 'zeta_cubed'"):
        Design(nussbaum="zeta_cubed")
    with pytest.raises(ValueError, match=r"^freeze: a Nussbaum tuning rule needs outer='delay_robust'"):
        Design(freeze="saturated")


@pytest.mark.parametrize("variant", list(DESIGNS))
def test_declared_states_signals_and_compilability_match_the_modules(variant):
    design = design_of(variant)
    loop = build_example("example2", variant, batch=1)
    states = {name for name, _ in loop.state_layout()}
    declared = set(design.states(2))
    assert declared <= states, declared - states
    assert ("x_hat" in design.signals) == ("x_hat" in states)
    assert ("lambda" in design.signals) == ("sat_aux" in states)
    assert ("zeta2" in design.signals) == bool({"zeta_last", "zetas"} & states)
    assert design.compilable == loop.compilable
    assert design.thread_safe == (variant != "no_dsc")


def test_not_applicable_and_the_record_follow_the_declared_signals():
    assert not_applicable("no_lambda") == {"n_sign_N2", "peak_zeta2", "peak_lam"}  # no lambda system: n/a, not 0
    assert not_applicable("multi_nussbaum") == {"peak_obs_err", "rms_obs_err_tr", "peak_lam"}
    assert record_for("proposed") == EXAMPLE_RECORD
    assert record_for("nussbaum_last_step")[-2:] == ("zeta2", "nussbaum2")


def _perturbed(name: str, value):
    """A clearly different value of a parameter (None: sigma_s1 following sigma)."""
    if value is None:
        return 1.0
    return value * 1.5 + 0.1


PER_PLANT = [name for name, (info, _) in spec_index(2).items()
             if not info.shared and info.record not in ("plant", "actuator")]


@pytest.mark.parametrize("variant", list(DESIGNS))
def test_a_design_reads_what_its_parts_declare_and_nothing_else(variant):
    """Plant 0 nominal, plant j with parameter j perturbed (Example 1, 2 s): it moves iff the design declares
    that it reads parameter j. "Moves": by more than 1e-7; a parameter no law reads leaves the plant within a
    few ulps of plant 0 (the rows of a batch may round differently in vectorised kernels, and Example 1 is
    chaotic, so exact equality is not the test; a read parameter moves the loop by 1e-3 or more)."""
    design = design_of(variant)
    defaults = get_example("example1").defaults()
    names = PER_PLANT
    overrides = {}
    for j, name in enumerate(names, start=1):
        column = [defaults[name]] * (len(names) + 1)
        if defaults[name] is None:  # sigma_s1: None follows sigma; give every plant its value explicitly
            column = [defaults["sigma"]] * (len(names) + 1)
        column[j] = _perturbed(name, defaults[name])
        overrides[name] = torch.tensor(column, dtype=torch.float64)
    loop = build_example("example1", variant, batch=len(names) + 1, overrides=overrides)
    result = simulate(loop, 2.0, 0.01, path="fused", record_every=0.01, record=("u", "y", "zeta"), progress=False)
    frame = result.to_frame(plant=None)
    nominal = frame[frame["plant"] == 0][["u", "y", "zeta"]].to_numpy()
    reads = set(design.reads(2))
    for j, name in enumerate(names, start=1):
        change = float(np.abs(frame[frame["plant"] == j][["u", "y", "zeta"]].to_numpy() - nominal).max())
        assert (change > 1e-7) == (name in reads), f"{variant}: {name} changes the loop by {change:.3g}"


@pytest.mark.parametrize("variant", list(DESIGNS))
def test_the_search_space_of_a_design_is_what_it_reads(variant):
    assert set(design_parameters(variant)) <= set(design_of(variant).reads(2))


# ------------------------------------------------------------------------------------------------ review findings
@pytest.mark.parametrize("table, match", [
    ({"width": [2.0]}, r"^\[parameters\] width: expected a number"),  # a TOML array: was a traceback
    ({"u_max": [20.0]}, r"^\[parameters\] u_max: expected a number"),  # was found after the whole run
    ({"C_1": [2.0, 3.0]}, r"^\[parameters\] C_1: expected a number"),  # per-plant values are the API's
    ({"K": 10**400}, r"^\[parameters\] K: expected a number"),  # OverflowError: was a traceback
])
def test_a_file_value_must_be_one_number(table, match):
    with pytest.raises(ValueError, match=match):
        resolve_config("example2", {"parameters": table}, {})


def test_the_api_takes_a_one_element_list_for_a_shared_parameter():
    loop = build_example("example2", overrides={"width": [6.0]})
    reference = build_example("example2")
    y = torch.tensor([[0.3]], dtype=torch.float64)
    assert torch.equal(loop.controller.step1_net.regressor.basis(y), reference.controller.step1_net.regressor.basis(y))


def test_a_design_gets_back_the_parts_its_structure_has():
    import dataclasses as dc

    design = dc.replace(design_of("multi_nussbaum"), structure="observer")
    assert design.residual is not None and design.ch_form is not None and design.observer is not None
    build_example("example2", design)  # builds: the compensator's parts are back
    with pytest.raises(ValueError, match=r"^residual: the design with delay_comp='none' has no residual part"):
        Design(delay_comp="none", residual="exact")
    with pytest.raises(ValueError, match=r"^freeze: the design with multi_nussbaum has no freeze part"):
        Design(structure="multi_nussbaum", freeze="saturated")


def test_parameters_of_another_example_are_refused_before_building():
    with pytest.raises(ValueError, match=r"^overrides: Parameters of order 3"):
        build_example("example1", overrides=get_example("chain3").parameters())
    with pytest.raises(ValueError, match=r"^overrides: Parameters of order 2 with plant parameters \['F1'"):
        build_example("example1", overrides=get_example("example2").parameters())


def test_the_design_tables_refuse_a_misspelt_spec_name():
    from torch_adaptive.design._design_checks import guideline_table

    table = dict(get_example("example2").defaults(), sigam=1.0)
    with pytest.raises(ValueError, match=r"^sigam: unknown parameter \(did you mean sigma\?\)"):
        guideline_table(2, table)


def test_the_delay_robust_experiment_draws_its_new_parameters():
    """experiments/delay_robust_example1.py compared a Part with a string and stopped drawing rho and kappa."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "delay_robust_example1.py"
    spec = importlib.util.spec_from_file_location("delay_robust_example1", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert design_of("delay_robust").outer.name == "delay_robust"
    frame, _ = module.search("delay_robust", 3, 0, 0.05)
    assert {"kappa", "rho"} <= set(frame.columns)
