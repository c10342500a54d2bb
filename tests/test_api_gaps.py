"""API gaps (issue 9, item 11): bad arguments are a TypeError (wrong kind) or a ValueError (wrong value) that
names the argument and what was expected, raised where the value enters, before any work. Valid input of every
accepted kind is still accepted, with the same values."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from torch_adaptive.control._actuator import Saturation
from torch_adaptive.control._closed_loop import ClosedLoop
from torch_adaptive.control._rbf import GridRBF
from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._history import DelayLine, check_delay_on_grid
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.systems._dde import LinearDDE
from torch_adaptive.systems._delays import ConstantDelay
from torch_adaptive.systems._plants import ChainBenchmarkPlant, CSTRPlant, Example1Plant

F64 = torch.float64


def build(example="example2", variant="proposed", batch=1, **overrides):
    return build_example(example, variant, batch=batch, overrides=overrides)


# ------------------------------------------------------------------------------------------------ build_example
@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(u_pre=math.nan), ValueError, r"^u_pre: expected a finite"),
    (dict(u_pre=math.inf), ValueError, r"^u_pre: expected a finite"),
    (dict(nodes=2.7), ValueError, r"^nodes: expected a whole number"),  # was truncated to 2
    (dict(nodes_S=3.5), ValueError, r"^nodes_S: expected a whole number"),
    (dict(nodes=0), ValueError, r"^nodes: expected a whole number .* >= 1"),
    (dict(nodes=True), TypeError, r"^nodes: expected a number"),
    (dict(C_1=-1.0), ValueError, r"^C_1: expected > 0"),
    (dict(C_2=0.0), ValueError, r"^C_2: expected > 0"),
    (dict(batch=2, C_1=torch.tensor([2.0, -2.0], dtype=F64)), ValueError, r"^C_1: expected > 0"),
    (dict(K="5"), TypeError, r"^K: expected a number or a \(B,\) tensor, got '5' \(str\)"),
    (dict(sigma=None), TypeError, r"^sigma: expected a number"),
    (dict(x0_1="1.5"), TypeError, r"^x0_1: expected a number"),
    (dict(tau=-0.1), ValueError, r"^tau \(input delay\): expected delays tau > 0"),
    (dict(V1=-25.0), ValueError, r"^V1: expected > 0 \(a reactor volume\)"),  # was simulated, "bounded"
    (dict(V2=0.0), ValueError, r"^V2: expected > 0"),
    (dict(Fi=-10.0), ValueError, r"^Fi: expected > 0"),
    (dict(kr2=-0.1), ValueError, r"^kr2: expected >= 0"),
])
def test_build_example_rejects(kwargs, exc, match):
    batch = kwargs.pop("batch", 1)
    with pytest.raises(exc, match=match):
        build(batch=batch, **kwargs)


def test_example1_plant_parameters_through_build_example():
    with pytest.raises(ValueError, match=r"^a2: expected >= 1"):
        build("example1", a2=0.5)  # a2 + tanh(1 + x1) would vanish
    with pytest.raises(ValueError, match=r"^b2: expected != 0"):
        build("example1", b2=0.0)
    build("example1", g1=-0.3, b2=-7.0)  # unknown control directions stay valid


@pytest.mark.parametrize("batch", [True, 2.0, "2", None])
def test_batch_must_be_an_integer(batch):
    with pytest.raises(TypeError, match=rf"^batch: expected an integer >= 1, got {re.escape(repr(batch))}"):
        build_example("example2", batch=batch)


def test_batch_must_be_positive():
    with pytest.raises(ValueError, match=r"^batch: expected an integer >= 1, got 0"):
        build_example("example2", batch=0)


@pytest.mark.parametrize("example", [None, 3, ["example1"]])
def test_example_must_be_a_name(example):
    with pytest.raises(TypeError, match=r"^example: expected a name such as 'example1'"):
        build_example(example)


def test_unknown_example_is_still_a_value_error():
    with pytest.raises(ValueError, match=r"^example: unknown example 'example3'"):
        build_example("example3")


def test_overrides_must_be_a_dict():
    with pytest.raises(TypeError, match=r"^overrides: expected a dict"):
        build_example("example2", overrides=[("K", 5.0)])


@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.bool, torch.complex128, "float64", np.float64])
def test_dtype_must_be_a_floating_torch_dtype(dtype):
    with pytest.raises(TypeError, match=r"^dtype: expected a floating-point torch.dtype"):
        build_example("example2", dtype=dtype)


def test_valid_kinds_are_accepted_with_the_same_values():
    """numpy scalars, 0-d tensors, lists one a plant and whole floats for the node counts build the same loop."""
    reference = build("example2", batch=2)
    same = build_example("example2", batch=np.int64(2), overrides=dict(
        K=np.float64(45.0), C_1=torch.tensor(7.0, dtype=F64), sigma=[6.8, 6.8], nodes=4.0, nodes_S=np.int64(4),
        u_pre=0.0))
    for (name, a), (_, b) in zip(reference.state_dict().items(), same.state_dict().items(), strict=True):
        assert torch.equal(a, b) or (a.isnan().all() and b.isnan().all()), name  # input_dt: NaN until a run


# ------------------------------------------------------------------------------------------------ plants
@pytest.mark.parametrize("plant, given, missing", [
    (CSTRPlant, {}, "V1"),
    (CSTRPlant, {k: v for k, v in CSTRPlant.nominal.items() if k != "kr2"}, "kr2"),
    (Example1Plant, dict(g1=0.3), "b2"),
])
def test_plant_missing_parameter_names_it_and_the_expected_names(plant, given, missing):
    with pytest.raises(TypeError) as err:
        plant(1, [1.0, 2.0], **given)
    message = str(err.value)
    assert message.startswith(f"{plant.__name__}: missing parameter(s) [") and f"'{missing}'" in message
    assert str(list(plant.parameter_names)) in message  # the expected names
    assert f"{plant.__name__}.nominal" in message


def test_chain_plant_missing_parameters():
    with pytest.raises(TypeError, match=r"^ChainBenchmarkPlant: missing parameter\(s\) \['g', 'b', 'a', 'dist'\]"):
        ChainBenchmarkPlant(2, 1)


@pytest.mark.parametrize("plant, changes, match", [
    (CSTRPlant, dict(V1=-25.0), r"^V1: expected > 0"),
    (CSTRPlant, dict(V2=torch.tensor([25.0, -1.0], dtype=F64)), r"^V2: expected > 0"),
    (CSTRPlant, dict(F1=0.0), r"^F1: expected > 0"),
    (CSTRPlant, dict(F2=-1.0), r"^F2: expected >= 0"),
    (CSTRPlant, dict(kr1=-0.4), r"^kr1: expected >= 0"),
    (Example1Plant, dict(g1=0.0), r"^g1: expected != 0"),
    (Example1Plant, dict(a2=-15.0), r"^a2: expected >= 1"),
])
def test_plant_parameter_bounds(plant, changes, match):
    with pytest.raises(ValueError, match=match):
        plant(2, [1.0, 2.0], **{**plant.nominal, **changes})


def test_chain_plant_bounds():
    with pytest.raises(ValueError, match=r"^b: expected != 0"):
        ChainBenchmarkPlant(3, 1, g=1.0, b=0.0, a=0.5, dist=0.0)
    ChainBenchmarkPlant(3, 1, g=-2.0, b=-1.0, a=-0.5, dist=0.0)  # signs are free


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(batch=True), TypeError, r"^batch: expected an integer >= 1, got True"),
    (dict(batch=1.5), TypeError, r"^batch: expected an integer"),
    (dict(batch=0), ValueError, r"^batch: expected an integer >= 1"),
    (dict(dtype=torch.int64), TypeError, r"^dtype: expected a floating-point"),
    (dict(kr1="0.4"), TypeError, r"^kr1: expected a number"),
    (dict(kr1=True), TypeError, r"^kr1: expected a number"),
    (dict(x0=[math.nan, 1.0]), ValueError, r"^x0: expected finite"),
    (dict(x0=None), TypeError, r"^x0: expected"),
])
def test_plant_constructor_arguments(kwargs, exc, match):
    args = dict(batch=1, x0=[1.0, 2.0], dtype=F64)
    params = dict(CSTRPlant.nominal)
    for key, value in kwargs.items():
        (args if key in args else params)[key] = value
    with pytest.raises(exc, match=match):
        CSTRPlant(args["batch"], args["x0"], args["dtype"], **params)


# ------------------------------------------------------------------------------------------------ delay line, DDE
@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(history=torch.ones(3, dtype=F64)), ValueError, r"^history \(u_pre\): expected a scalar or a \(2,\) tensor, "
                                                         r"got shape \(3,\)"),
    (dict(history=torch.ones(2, 2, dtype=F64)), ValueError, r"^history \(u_pre\): expected a scalar"),
    (dict(history=math.nan), ValueError, r"^history \(u_pre\): expected finite"),
    (dict(history="0"), TypeError, r"^history \(u_pre\): expected a number"),
    (dict(batch=True), TypeError, r"^batch: expected an integer"),
    (dict(batch=2.5), TypeError, r"^batch: expected an integer"),
    (dict(batch=0), ValueError, r"^batch: expected an integer >= 1"),
    (dict(dtype=torch.int64), TypeError, r"^dtype: expected a floating-point"),
    (dict(capacity=256.5), TypeError, r"^capacity: expected an integer"),
])
def test_delay_line_arguments(kwargs, exc, match):
    args = dict(batch=2, dt=0.01, max_delay=0.1, history=0.0, dtype=F64)
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        DelayLine(**args)


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(a=torch.ones(3, dtype=F64)), ValueError, r"^a: expected a scalar or a \(2,\) tensor, got shape \(3,\)"),
    (dict(b=torch.ones(2, 2, dtype=F64)), ValueError, r"^b: expected a scalar or a \(2,\) tensor, got shape \(2, 2\)"),
    (dict(a=math.nan), ValueError, r"^a: expected finite"),
    (dict(b="1"), TypeError, r"^b: expected a number"),
    (dict(history=torch.ones(2, dtype=F64)), TypeError, r"^history: expected one number"),
    (dict(history=math.inf), ValueError, r"^history: expected a finite"),
    (dict(history=None), TypeError, r"^history: expected one number"),
    (dict(delay=torch.ones(3, dtype=F64)), ValueError, r"^tau \(input delay\): expected a scalar or a \(2,\) tensor"),
    (dict(batch=True), TypeError, r"^batch: expected an integer"),
    (dict(batch=0), ValueError, r"^batch: expected an integer >= 1"),
    (dict(dtype=torch.int64), TypeError, r"^dtype: expected a floating-point"),
])
def test_linear_dde_arguments(kwargs, exc, match):
    args = dict(a=0.0, b=-1.0, delay=1.0, history=1.0, batch=2)
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        LinearDDE(**args)


def test_linear_dde_accepts_a_one_element_history():
    assert LinearDDE(history=torch.tensor(2.0), batch=2).history == 2.0


@pytest.mark.parametrize("delay, match", [
    (-0.1, r"^tau \(input delay\): expected delays tau > 0"),
    (math.nan, r"^tau \(input delay\): expected finite"),
    ("0.1", r"^tau \(input delay\): expected a number"),
])
def test_constant_delay_names_tau(delay, match):
    with pytest.raises((ValueError, TypeError), match=match):
        ConstantDelay(delay, 2)
    with pytest.raises(TypeError, match=r"^dtype: expected a floating-point"):
        ConstantDelay(0.1, 2, torch.int64)


def test_delay_below_the_step_names_tau():
    dde = LinearDDE(delay=0.005)
    with pytest.raises(ValueError, match=r"^tau \(input delay\): expected tau\(t\) >= dt = 0.01"):
        simulate(dde, 0.1, 0.01)
    with pytest.raises(ValueError, match=r"^tau \(input delay\)"):
        check_delay_on_grid(ConstantDelay(0.5, 1), torch.zeros(1, dtype=F64), 0.01, capacity=10)


# ------------------------------------------------------------------------------------------------ other constructors
def test_saturation_arguments():
    with pytest.raises(TypeError, match=r"^u_min: expected a number"):
        Saturation("0", 20.0, 1)
    with pytest.raises(TypeError, match=r"^dtype: expected a floating-point"):
        Saturation(0.0, 20.0, 1, torch.int64)
    with pytest.raises(TypeError, match=r"^batch: expected an integer"):
        Saturation(0.0, 20.0, True)


def test_closed_loop_history_must_be_finite():
    loop = build()
    with pytest.raises(ValueError, match=r"^history \(u_pre\): expected a finite"):
        ClosedLoop(loop.plant, loop.controller, loop.reference, loop.delay, history=math.nan)


@pytest.mark.parametrize("nodes", [2.7, 3.0, True])
def test_grid_rbf_nodes_must_be_an_integer(nodes):
    with pytest.raises(ValueError, match=r"^nodes_per_dim: expected an integer >= 1"):
        GridRBF(1, -1.0, 1.0, 1.0, nodes_per_dim=nodes)


@pytest.mark.parametrize("transient", [math.nan, -1.0, math.inf, True])
def test_simulate_transient_must_be_finite_and_nonnegative(transient):
    loop = build()
    before = loop.pack().clone()
    with pytest.raises(ValueError, match=r"^transient: expected a finite T_tr >= 0"):
        simulate(loop, 0.01, 2e-3, transient=transient)
    assert torch.equal(loop.pack(), before)


def test_simulate_refuses_what_is_not_a_delay_system():
    """The simulator's protocol (torch_adaptive.base._protocols.DelaySystem) checked before any work, naming it."""
    class Half:  # pack and evaluate only: no commit, pushed_signal, batch, delay, history
        def pack(self):
            return torch.zeros(1, 1, dtype=F64)

        def evaluate(self, t, state, u):
            return state, {}

    with pytest.raises(TypeError, match=r"^system: expected a delay system .*DelaySystem\), got Half"):
        simulate(Half(), 0.01, 2e-3)
    from torch_adaptive.base._protocols import DelaySystem, HasDiscontinuities, WarmStartable

    loop, dde = build(), LinearDDE()
    assert isinstance(loop, DelaySystem) and isinstance(dde, DelaySystem)
    assert isinstance(loop, HasDiscontinuities) and isinstance(loop, WarmStartable)
    assert not isinstance(dde, WarmStartable) and not isinstance(dde, HasDiscontinuities)
