"""Shared helpers for the torch_adaptive test suite.

* One torch thread: the per-step tensors are tiny (B <= 64, <= 400 states), so intra-op threads only
  add synchronisation (measured: Example 2 costs 3.6 ms/step with 1 thread, 5.5 ms/step with 2), and
  the machine is shared.
* Independent second methods live here: the method-of-steps solution of y' = b y(t - tau), and a
  tiny delay system (:class:`SignalSystem`) whose signals are known in closed form (metrics tests).
* ``cached_run`` memoises library runs that several files compare (reference agreement, variants,
  the last-surface identity) so that each closed loop is simulated once per session. Results are
  shared: tests must not modify them in place.
"""

from __future__ import annotations

import math
import os
import sys
from functools import cache

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, settings

torch.set_num_threads(1)

TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
if TESTS_DIR not in sys.path:  # tests/reference is imported as the package ``reference``
    sys.path.insert(0, TESTS_DIR)

settings.register_profile("torch_adaptive", deadline=None, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("torch_adaptive")

# Signals recorded by cached runs (everything the comparisons need; every step).
RECORD_ALL = ("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda", "z1", "zn", "zeta2",
              "nussbaum2", "h_hat", "I", "M", "e1")

# Horizons of the cross-checks: the brief's T = 1 min / 0.5 s; no_dsc costs ~10x a step (forward-mode AD)
SHORT_T = {"example2": 1.0, "example1": 0.5}
SHORT_T_NO_DSC = {"example2": 0.2, "example1": 0.1}
DT = {"example2": 2e-3, "example1": 1e-3}


def short_horizon(example: str, variant: str) -> float:
    return (SHORT_T_NO_DSC if variant == "no_dsc" else SHORT_T)[example]


@cache
def cached_run(example: str, variant: str, t_end: float, dt: float, path: str = "fused"):
    """One library run of ``example`` under ``variant``, recorded every step (memoised)."""
    from torch_adaptive.design._examples import build_example
    from torch_adaptive.sim._simulate import simulate

    loop = build_example(example, variant)
    record = tuple(name for name in RECORD_ALL if name in available_signals(loop))
    return simulate(loop, t_end, dt, record_every=dt, record=record, path=path, commit=False)


def available_signals(system) -> set[str]:
    """Names of the signals a delay system emits (one evaluation at t = 0 from its committed state)."""
    state = system.pack()
    t0 = torch.zeros((), dtype=state.dtype)
    _, signals = system.evaluate(t0, state, torch.zeros(state.shape[0], dtype=state.dtype))
    return set(signals)


@cache
def cached_reference(example: str, variant: str, t_end: float, dt: float):
    """The independent numpy implementation (tests/reference/spec_reference.py), every step."""
    from reference.spec_reference import simulate_reference

    return simulate_reference(example, variant, T=t_end, dt=dt, record_every=1)


# ------------------------------------------------------------------------------------------------
# method of steps for y'(t) = b y(t - tau), y(s) = h for s <= 0
# ------------------------------------------------------------------------------------------------
def method_of_steps(t, b: float, tau: float, history: float = 1.0) -> np.ndarray:
    """Exact solution of y' = b y(t - tau), y = history on s <= 0 (piecewise polynomial).

    y(t) = h * sum_{j >= 0} b^j (t - (j - 1) tau)_+^j / j!  with (x)_+^0 = 1 for x >= 0
    (differentiate term j to get b times term j - 1 at t - tau). For b = -1, tau = 1 this is the
    textbook sum_{j=0}^{floor(t)+1} (-1)^j (t - (j - 1))^j / j!.
    """
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(t)
    jmax = int(math.floor(float(np.max(t)) / tau)) + 2
    for j in range(jmax + 1):
        arg = t - (j - 1) * tau
        term = np.where(arg >= 0, (b**j) * np.clip(arg, 0, None) ** j / math.factorial(j), 0.0)
        out = out + term
    return history * out


# ------------------------------------------------------------------------------------------------
# Delay systems of the simulate() protocol
# ------------------------------------------------------------------------------------------------
class FeatureMajor(torch.nn.Module):
    """Wraps a five-member delay system (batch, delay, history, pack/commit, evaluate, pushed_signal) and
    adds the optional ``feature_major`` keyword that simulate()'s fused path passes to ``evaluate``
    (state and derivative (N, B) instead of (B, N)). The numerical tests use it so that they test the
    numerics; test_simulate.py::test_plain_protocol_system_on_every_path tests the plain protocol."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner
        self.batch, self.delay, self.history = inner.batch, inner.delay, inner.history

    def pack(self):
        return self.inner.pack()

    def commit(self, state):
        self.inner.commit(state)

    def evaluate(self, t, state, u_delayed, feature_major: bool = False):
        if not feature_major:
            return self.inner.evaluate(t, state, u_delayed)
        dstate, signals = self.inner.evaluate(t, state.t(), u_delayed)
        return dstate.t(), signals

    def pushed_signal(self, signals):
        return self.inner.pushed_signal(signals)


def linear_dde(**kwargs):
    """torch_adaptive.systems._dde.LinearDDE(**kwargs) usable on every simulate() path."""
    from torch_adaptive.systems._dde import LinearDDE

    return FeatureMajor(LinearDDE(**kwargs))


# ------------------------------------------------------------------------------------------------
# A delay system with known signals (same protocol as ClosedLoop)
# ------------------------------------------------------------------------------------------------
class SignalSystem(torch.nn.Module):
    """y' = rate * y (y(0) = y0), no use of the delayed input; signals = fn(t, y, k) with k = t / dt.

    Implements the delay-system protocol of :func:`torch_adaptive.sim._simulate.simulate`: ``batch``,
    ``delay``, ``history``, ``pack()``, ``commit()``, ``evaluate(t, state, u_delayed)`` and
    ``pushed_signal(signals)``. ``signals(t, y, k)`` returns the dictionary of signals (each (B,)).
    """

    def __init__(self, signals, rate=-1.0, y0=1.0, batch: int = 1, dt: float = 1e-2, delay: float = 0.5):
        super().__init__()
        from torch_adaptive.systems._delays import ConstantDelay

        self.batch, self.history, self.dt = batch, 0.0, dt
        self.delay = ConstantDelay(delay, batch)
        self.signals_fn = signals
        self.register_buffer("rate", torch.as_tensor(rate, dtype=torch.float64).expand(batch).clone())
        self.register_buffer("y", torch.as_tensor(y0, dtype=torch.float64).expand(batch).clone()[:, None])

    def pack(self):
        return self.y.clone()

    def commit(self, state):
        self.y = state.clone()

    def evaluate(self, t, state, u_delayed, feature_major: bool = False):
        y = state[0] if feature_major else state[:, 0]
        k = int(round(float(t) / self.dt))
        dy = (self.rate * y)[None, :] if feature_major else (self.rate * y)[:, None]
        return dy, self.signals_fn(t, y, k)

    def pushed_signal(self, signals):
        return signals["u"]


def rk4_factor(z: float) -> float:
    """Stability function of every 4-stage order-4 RK method (classical and 3/8 rule): y_{k+1} = R y_k."""
    return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24


@pytest.fixture
def f64():
    return torch.float64
