"""Bad input: every case is a ValueError (TypeError for an unknown keyword) whose message names the
offending argument, raised before any integration (the system is never evaluated, its state untouched)."""

from __future__ import annotations

import math

import pytest
import torch

from torch_adaptive.design._examples import build_example
from torch_adaptive.design._variants import Design
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.systems._dde import LinearDDE
from torch_adaptive.systems._delays import TimeVaryingDelay

F64 = torch.float64


def build(example="example2", variant="proposed", batch=1, **overrides):
    return build_example(example, variant, batch=batch, overrides=overrides)


# ------------------------------------------------------------------------------------------------ build time
@pytest.mark.parametrize("kwargs,match", [
    # wrong shapes / batch sizes
    (dict(batch=2, x0_1=torch.ones(3, dtype=F64)), "x0_1"),
    (dict(batch=2, kr1=torch.ones(3, dtype=F64)), "kr1"),
    (dict(batch=2, C_1=torch.ones(3, dtype=F64)), "C_1"),
    (dict(batch=3, K=torch.ones(2, dtype=F64)), "K"),
    (dict(batch=2, tau=torch.ones(3, dtype=F64)), "tau"),
    (dict(batch=2, W0=torch.ones(2, dtype=F64)), "W0"),  # grid / reference weight: one scalar for all
    (dict(batch=2, width=torch.tensor([6.0, 7.0], dtype=F64)), "width"),
    # delays
    (dict(tau=-0.1), "tau"),
    (dict(tau=0.0), "tau"),
    (dict(tau=math.nan), "tau"),
    # actuator
    (dict(u_min=20.0, u_max=0.0), "u_min"),
    (dict(u_min=5.0, u_max=5.0), "u_min"),
    (dict(batch=2, u_min=torch.tensor([0.0, 30.0], dtype=F64)), "u_min"),
    # RBF grid
    (dict(width=0.0), "width"),
    (dict(width=-2.0), "width"),
    (dict(lo=5.0, hi=-5.0), "lo"),
    # observer gains: s^2 + k_1 s + k_2 not Hurwitz
    (dict(k_1=-1.0), "k_1"),
    (dict(k_2=-3.0), "k_"),
    (dict(batch=2, k_1=torch.tensor([12.0, -1.0], dtype=F64)), "k_1"),
    # non-finite numbers
    (dict(K=math.inf), "K"),
    (dict(xhat0_1=math.nan), "xhat0_1"),
    (dict(sigma=math.nan), "sigma"),
    # unknown names
    (dict(foo=1.0), "foo"),
    # filter time constant (named pi_i in the message)
    (dict(pi_2=0.0), "pi_"),
])
def test_build_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        build(**kwargs)


def test_non_hurwitz_order_three():
    """s^3 + s^2 + s + 5 has roots with positive real part (1 * 1 < 5: Routh fails)."""
    with pytest.raises(ValueError, match="Hurwitz"):
        build("chain3", k_1=1.0, k_2=1.0, k_3=5.0)


@pytest.mark.parametrize("call,match", [
    (lambda: build_example("example2", variant="no_such_variant"), "variant"),
    (lambda: build_example("example2", variant=Design(nussbaum="zeta_cubed")), "nussbaum"),
    (lambda: build_example("example3"), "example"),
    (lambda: build_example("chain6"), "order"),
    (lambda: build_example("example2", batch=0), "batch"),
    (lambda: build_example("chain3", "cross_z1sq"), "variant"),  # f4 is defined for n = 2 only
])
def test_unknown_names_rejected(call, match):
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_vartheta_rejected(value):
    with pytest.raises(ValueError, match="vartheta"):
        build(vartheta=value)


@pytest.mark.parametrize("value", [0.0, -45.0])
def test_non_positive_nussbaum_rate_rejected(value):
    with pytest.raises(ValueError, match="K"):
        build(K=value)


# ------------------------------------------------------------------------------------------------ simulate time
class Spy:
    """Wraps a system's evaluate to count calls (0 calls = nothing was integrated)."""

    def __init__(self, system):
        self.system, self.calls = system, 0
        inner = system.evaluate

        def counting(*args, **kwargs):
            self.calls += 1
            return inner(*args, **kwargs)

        system.evaluate = counting
        self.before = system.pack().clone()

    def untouched(self):
        return self.calls == 0 and torch.equal(self.system.pack(), self.before)


def time_varying(fn, max_delay, batch=1):
    return TimeVaryingDelay(lambda t: fn(t) * torch.ones(batch, dtype=F64), lambda t: 0 * t + torch.zeros(batch,
                            dtype=F64), max_delay=max_delay)


@pytest.mark.parametrize("make,args,kwargs,match", [
    (lambda: build(), (0.01, 2e-3), dict(method="rk45"), "method"),
    (lambda: build(), (0.01, 2e-3), dict(path="scipy"), "path"),
    (lambda: build(), (1.0005, 2e-3), {}, "t_end"),  # 500.25 steps
    (lambda: build(), (0.1, 0.03), dict(record_every=None), "t_end"),
    (lambda: build(), (0.01, 2e-3), dict(record_every=0.003), "record_every"),
    (lambda: build(), (0.01, 2e-3), dict(record_every=0.0), "record_every"),
    (lambda: build(), (0.01, 0.0), {}, "dt"),
    (lambda: build(), (0.01, math.nan), {}, "dt"),
    (lambda: build(), (-1.0, 2e-3), {}, "t_end"),
    (lambda: build(), (0.01, 2e-3), dict(divergence_bound=0.0), "divergence_bound"),
    # delay below the step: Example 2 with tau = 1e-3 < dt = 2e-3, and a LinearDDE
    (lambda: build(tau=1e-3), (0.01, 2e-3), {}, "delay"),
    (lambda: LinearDDE(delay=0.005), (0.1, 0.01), {}, "delay"),
    # time-varying delays: beyond the queue (tau(t) > max_delay), negative, NaN
    (lambda: LinearDDE(delay=time_varying(lambda t: 0.18 + t, max_delay=0.3)), (0.5, 0.01), {}, "delay"),
    (lambda: LinearDDE(delay=time_varying(lambda t: 0.5 - t, max_delay=0.5)), (1.0, 0.01), {}, "delay"),
    (lambda: LinearDDE(delay=time_varying(lambda t: 0.5 + math.nan * t, max_delay=0.5)), (1.0, 0.01), {}, "delay"),
])
def test_simulate_rejects_before_integrating(make, args, kwargs, match):
    system = make()
    spy = Spy(system)
    with pytest.raises(ValueError, match=match):
        simulate(system, *args, **kwargs)
    assert spy.untouched()


def test_time_varying_delay_beyond_queue_in_closed_loop():
    """A closed loop whose tau(t) = 0.18 + t exceeds its declared max_delay = 0.3 at t = 0.122."""
    loop = build()
    loop.delay = time_varying(lambda t: 0.18 + t, max_delay=0.3)
    spy = Spy(loop)
    with pytest.raises(ValueError, match="delay"):
        simulate(loop, 0.5, 2e-3)
    assert spy.untouched()


def test_unknown_plant_keyword_is_a_type_error():
    from torch_adaptive.systems._plants import CSTRPlant

    with pytest.raises(TypeError, match="colour"):
        CSTRPlant(batch=1, x0=[1.0, 2.0], colour=3.0, **CSTRPlant.nominal)


def test_valid_input_is_accepted():
    """Control case: the same calls with valid arguments integrate (the spy sees evaluations)."""
    loop = build(tau=2e-3)  # tau = dt is the smallest allowed delay
    spy = Spy(loop)
    simulate(loop, 0.01, 2e-3, record_every=0.004)
    assert spy.calls > 0
