"""Delay models and the tensor delay queue u(t - tau(t)) (spec §1, §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import linear_dde

from torch_adaptive.sim._history import DelayLine, check_delay_on_grid
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.systems._delays import ConstantDelay, TimeVaryingDelay

F64 = torch.float64


def t(*values):
    return torch.tensor(values, dtype=F64)


def filled_queue(values, dt=0.1, max_delay=0.3, history=2.0):
    q = DelayLine(1, dt, max_delay, history=history)
    for v in values:
        q.push(t(v))
    return q


def test_capacity_formula():
    """L = ceil(max_delay / dt) + 3 slots (docstring); 0.18 / 2e-3 = 90 steps -> 93 slots (Example 2)."""
    assert DelayLine(1, 2e-3, 0.18).capacity == 93
    assert DelayLine(1, 1e-3, 0.35).capacity == 353
    assert DelayLine(1, 0.1, 0.25).capacity == 6


def test_read_grid_points_and_linear_interpolation():
    """Grid samples are returned exactly; between them u is linear (spec §7)."""
    q = filled_queue([1.0, 3.0, -1.0, 4.0])
    assert q.read(t(0.0)).item() == 1.0
    assert q.read(t(0.2)).item() == -1.0
    assert q.read(t(0.05)).item() == pytest.approx(2.0, abs=1e-14)
    assert q.read(t(0.125)).item() == pytest.approx(3.0 + 0.25 * (-4.0), abs=1e-14)
    assert q.read(t(0.29)).item() == pytest.approx(-1.0 + 0.9 * 5.0, abs=1e-13)


def test_grid_query_with_rounding_reads_exactly_the_sample():
    """t_k - tau with tau a multiple of dt is a grid point up to rounding: it reads that sample exactly."""
    q = filled_queue([1.0, 3.0, -1.0, 4.0])
    query = 0.3 - 0.2  # = 0.09999999999999998, not 0.1
    assert query != 0.1
    assert q.read(t(query)).item() == 3.0


def test_history_before_zero():
    """u = u_pre at the grid points before t = 0; between -dt and 0 the read ramps from u_pre to u(0).

    (The ring buffer is prefilled with u_pre; the library and tests/reference use this "interp"
    reading, which reproduces the spec §12 Example 1 numbers.)
    """
    q = filled_queue([5.0], history=2.0)
    assert q.read(t(-0.25)).item() == 2.0
    assert q.read(t(-0.1)).item() == 2.0
    assert q.read(t(-0.05)).item() == pytest.approx(3.5, abs=1e-14)  # halfway between u_pre = 2 and u(0) = 5


def test_beyond_newest_sample_uses_newest():
    q = filled_queue([1.0, 3.0])
    assert q.read(t(0.1)).item() == 3.0
    assert q.read(t(0.15)).item() == 3.0


def test_pending_sample_is_read_past_the_newest():
    """read(t, pending): the not-yet-pushed u(t_k) at index count serves the later RK stages (fused path)."""
    q = filled_queue([1.0, 3.0])
    assert q.read(t(0.15), pending=t(5.0)).item() == pytest.approx(4.0, abs=1e-14)  # between 3 and the pending 5
    assert q.read(t(0.2), pending=t(5.0)).item() == 5.0
    assert q.read(t(0.05), pending=t(5.0)).item() == pytest.approx(2.0, abs=1e-14)  # older samples unaffected


def test_ring_wraps_around():
    """After many more pushes than slots (6), the last 0.3 of history is still exact."""
    values = [float(k * k) for k in range(40)]
    q = filled_queue(values, dt=0.1, max_delay=0.25)
    assert q.capacity == 6
    for k in (36, 37, 38, 39):
        assert q.read(t(k * 0.1)).item() == values[k]
    assert q.read(t(3.85)).item() == pytest.approx(0.5 * (values[38] + values[39]), rel=1e-12)


def test_per_plant_query_times_and_reset():
    q = DelayLine(3, 0.1, 0.3, history=torch.tensor([0.0, 1.0, 2.0], dtype=F64))
    q.push(t(10.0, 20.0, 30.0))
    q.push(t(11.0, 21.0, 31.0))
    got = q.read(t(0.1, 0.05, -0.5))
    assert got.tolist() == pytest.approx([11.0, 20.5, 2.0], abs=1e-13)
    q.reset()
    assert q.read(t(0.1, 0.1, 0.1)).tolist() == [0.0, 1.0, 2.0]
    assert int(q.count) == 0


# ------------------------------------------------------------------------------------------------ models
def test_constant_delay_broadcasts_and_rate_zero():
    d = ConstantDelay(0.18, batch=4)
    assert d(t(3.0)).tolist() == [0.18] * 4
    assert d.rate(t(3.0)).tolist() == [0.0] * 4
    assert d.max_delay == 0.18
    d = ConstantDelay(torch.tensor([0.1, 0.4], dtype=F64), batch=2)
    assert d.max_delay == 0.4


@pytest.mark.parametrize("bad", [-0.1, 0.0, math.nan, math.inf, torch.tensor([0.1, -0.1], dtype=F64)])
def test_constant_delay_rejects_non_positive_or_non_finite(bad):
    with pytest.raises(ValueError, match="delay"):
        ConstantDelay(bad, batch=2)


def test_constant_delay_rejects_wrong_batch():
    with pytest.raises(ValueError, match="delay"):
        ConstantDelay(torch.tensor([0.1, 0.2, 0.3], dtype=F64), batch=2)


@pytest.mark.parametrize("bound", [0.0, -1.0, math.nan, math.inf])
def test_time_varying_delay_needs_a_bound(bound):
    with pytest.raises(ValueError, match="max_delay"):
        TimeVaryingDelay(lambda s: s, lambda s: s, max_delay=bound)


def grid(t_end, dt):
    return torch.arange(round(t_end / dt) + 1, dtype=F64) * dt


@pytest.mark.parametrize("fn,rate,match", [
    (lambda s: 0.5 + s, lambda s: 0 * s, "longer than the queue"),  # exceeds max_delay = 1 after t = 0.5
    (lambda s: 0.5 + 0 * s, lambda s: 1.0 + 0 * s, "taudot"),  # taudot >= 1
    (lambda s: 0.005 + 0 * s, lambda s: 0 * s, "tau\\(t\\) >= dt"),  # below the step
    (lambda s: 0.5 + s * math.nan, lambda s: 0 * s, "finite"),
])
def test_check_delay_on_grid(fn, rate, match):
    d = TimeVaryingDelay(lambda s: fn(s).reshape(1), lambda s: rate(s).reshape(1), max_delay=1.0)
    with pytest.raises(ValueError, match=match):
        check_delay_on_grid(d, grid(1.0, 0.01), 0.01, DelayLine(1, 0.01, 1.0).capacity)


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_time_varying_delay_exact_solution(path):
    """y' = -y(t - tau(t)), tau(t) = 0.5 + 0.5 t (taudot = 0.5 < 1), y = 1 on s <= 0.

    Exact: y = 1 - t on [0, 1] (the delayed argument (t - 1)/2 is negative), then
    y = -(t - 1) + (t - 1)^2 / 4 on [1, 3] (it reads the linear piece). The queue interpolates a
    linear history exactly and RK4 integrates a polynomial right-hand side of degree 1 exactly,
    so the only error is rounding: 1e-12.
    """
    B = 2
    d = TimeVaryingDelay(lambda s: (0.5 + 0.5 * s) * torch.ones(B, dtype=F64),
                         lambda s: 0.5 * torch.ones(B, dtype=F64), max_delay=2.0)
    r = simulate(linear_dde(a=0.0, b=-1.0, delay=d, history=1.0, batch=B), 3.0, 0.01, record_every=0.01, path=path)
    tt = r.t.numpy()
    exact = np.where(tt <= 1, 1 - tt, -(tt - 1) + (tt - 1) ** 2 / 4)
    assert np.abs(r.series["y"][:, 0].numpy() - exact).max() < 1e-12
    assert torch.equal(r.series["y"][:, 0], r.series["y"][:, 1])


def test_time_varying_delay_is_not_just_the_constant_one():
    """Same run with tau = 0.5 constant differs by O(1) (so the test above exercises tau(t))."""
    r = simulate(linear_dde(a=0.0, b=-1.0, delay=0.5, history=1.0), 3.0, 0.01, record_every=0.01)
    tt = r.t.numpy()
    exact_tv = np.where(tt <= 1, 1 - tt, -(tt - 1) + (tt - 1) ** 2 / 4)
    assert np.abs(r.series["y"][:, 0].numpy() - exact_tv).max() > 0.1
