"""Actuator saturation u = sat(v) = min(max(v, u_min), u_max) (spec §1, R2)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import assume, given
from hypothesis import strategies as st

from torch_adaptive.control._actuator import Saturation, as_limits, saturate

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(v=st.lists(finite, min_size=1, max_size=8), lo=finite, width=st.floats(1e-6, 1e6))
def test_sat_within_limits_and_identity_inside(v, lo, width):
    """u_min <= sat(v) <= u_max; sat(v) = v when v is inside; sat is the nearest limit outside."""
    hi = lo + width
    assume(hi > lo)
    vt = torch.tensor(v, dtype=torch.float64)
    sat = Saturation(lo, hi, batch=len(v))
    u = sat(vt)
    assert bool((u >= lo).all()) and bool((u <= hi).all())
    for vi, ui in zip(v, u.tolist()):
        expected = lo if vi < lo else (hi if vi > hi else vi)  # spec §1 written out
        assert ui == expected


@given(v=finite, lo=finite, width=st.floats(1e-3, 1e3))
def test_sat_is_idempotent_and_monotone(v, lo, width):
    hi = lo + width
    lo_t, hi_t = torch.tensor([lo], dtype=torch.float64), torch.tensor([hi], dtype=torch.float64)
    u = saturate(torch.tensor([v], dtype=torch.float64), lo_t, hi_t)
    assert torch.equal(saturate(u, lo_t, hi_t), u)
    u2 = saturate(torch.tensor([v + 1.0], dtype=torch.float64), lo_t, hi_t)
    assert u2.item() >= u.item()


def test_per_plant_limits():
    """(B,) limits: Example 2's one-sided [0, 20] next to Example 1's symmetric [-10, 10]."""
    sat = Saturation(torch.tensor([0.0, -10.0]), torch.tensor([20.0, 10.0]), batch=2)
    v = torch.tensor([-3.0, -3.0], dtype=torch.float64)
    assert sat(v).tolist() == [0.0, -3.0]
    assert sat(torch.tensor([25.0, 25.0], dtype=torch.float64)).tolist() == [20.0, 10.0]


@pytest.mark.parametrize("u_min,u_max", [(1.0, 1.0), (2.0, -2.0), (torch.tensor([0.0, 5.0]), 4.0)])
def test_empty_range_rejected(u_min, u_max):
    """u_min < u_max is required for every plant (spec §1)."""
    with pytest.raises(ValueError, match="u_min"):
        as_limits(u_min, u_max, batch=2, dtype=torch.float64)


@pytest.mark.parametrize("name,kwargs", [
    ("u_min", dict(u_min=math.nan, u_max=1.0)),
    ("u_max", dict(u_min=0.0, u_max=math.nan)),
    ("u_min", dict(u_min=torch.zeros(3), u_max=1.0)),
    ("u_max", dict(u_min=0.0, u_max=torch.ones(2, 2))),
])
def test_bad_limit_values_rejected(name, kwargs):
    with pytest.raises(ValueError, match=name):
        as_limits(batch=2, dtype=torch.float64, **kwargs)


def test_limits_broadcast_to_batch():
    lo, hi = as_limits(0.0, torch.tensor([20.0]), batch=3, dtype=torch.float64)
    assert lo.shape == hi.shape == (3,)
    assert hi.tolist() == [20.0] * 3
