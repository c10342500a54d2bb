"""Nussbaum functions (Definition 1, eq. (5), spec §4, §8 f1/f2): values, derivatives, Nussbaum property."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from torch_adaptive.control._nussbaum import NUSSBAUM_FUNCTIONS, nussbaum_function

NAMES = ("z2cos", "z2sin", "expcos")
BY_HAND = {
    "z2cos": lambda z: z * z * math.cos(z),
    "z2sin": lambda z: z * z * math.sin(z),
    "expcos": lambda z: math.exp(z * z / 2) * math.cos(math.pi * z / 2),
}


def test_the_three_functions_are_registered():
    assert set(NUSSBAUM_FUNCTIONS) == set(NAMES)


@pytest.mark.parametrize("name", NAMES)
@given(z=st.floats(-6, 6))
def test_value_matches_formula(name, z):
    """N(zeta) == the spec's formula evaluated with math (relative 1e-14: a few ulps)."""
    got = nussbaum_function(name)(torch.tensor(z, dtype=torch.float64)).item()
    assert got == pytest.approx(BY_HAND[name](z), rel=1e-13, abs=1e-300)


@pytest.mark.parametrize("name", NAMES)
@given(z=st.floats(-6, 6))
def test_derivative_is_central_difference(name, z):
    """N'(zeta) vs (N(z+h) - N(z-h)) / 2h with h = 1e-5.

    Truncation error h^2/6 |N'''| and rounding eps |N| / h; |N|, |N'''| <= ~2e9 * (1 + |N'|)
    for expcos at |z| <= 6 is too loose, so the tolerance scales with the local magnitude:
    1e-6 * (1 + |N| + |N'|) (>= 1e4 x both error terms at this h).
    """
    f = nussbaum_function(name)
    h = 1e-5
    zt = torch.tensor(z, dtype=torch.float64)
    fd = (f(zt + h) - f(zt - h)).item() / (2 * h)
    d = f.derivative(zt).item()
    scale = 1 + abs(f(zt).item()) + abs(d)
    assert abs(d - fd) <= 1e-6 * scale


@pytest.mark.parametrize("name", NAMES)
def test_derivative_matches_autograd(name):
    """N' equals torch autograd of N on a grid (exact up to rounding: relative 1e-12)."""
    f = nussbaum_function(name)
    z = torch.linspace(-7, 7, 201, dtype=torch.float64, requires_grad=True)
    (grad,) = torch.autograd.grad(f(z).sum(), z)
    assert torch.allclose(f.derivative(z.detach()), grad, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,period", [("z2cos", 2 * math.pi), ("z2sin", 2 * math.pi), ("expcos", 4.0)])
@given(start=st.floats(-100, 100))
def test_changes_sign_on_every_period(name, period, start):
    """N takes both signs on any window of one period of its oscillating factor (Nussbaum's mechanism)."""
    if name == "expcos":
        start = start % 50 - 25  # windows inside [-25, 29.1]: exp(z^2/2) overflows beyond ~37
    z = torch.linspace(start, start + period * 1.01, 2001, dtype=torch.float64)
    values = nussbaum_function(name)(z)
    assert bool((values > 0).any()) and bool((values < 0).any())


@pytest.mark.parametrize("name", ["z2cos", "expcos"])
@given(z=st.floats(-20, 20))
def test_even_functions_are_even(name, z):
    """Lemma 1 needs an even N: z2cos and expcos are even (flag and values)."""
    f = nussbaum_function(name)
    assert f.even
    assert f(torch.tensor(-z, dtype=torch.float64)).item() == f(torch.tensor(z, dtype=torch.float64)).item()


def test_z2sin_is_odd_and_flagged():
    f = nussbaum_function("z2sin")
    assert not f.even
    z = torch.tensor([0.7, 2.0, 5.5], dtype=torch.float64)
    assert torch.allclose(f(-z), -f(z), rtol=0, atol=1e-14)


def test_nominal_nussbaum_property_closed_form():
    """(1/s) int_0^s zeta^2 cos zeta = ((s^2 - 2) sin s + 2 s cos s)/s is unbounded above and below.

    At s = 2 pi k + pi/2 it is (s^2 - 2)/s (-> +inf), at s = 2 pi k - pi/2 it is -(s^2 - 2)/s: check
    the library's N integrates (trapezoid, 2e5 points) to the closed form and the two subsequences grow.
    """
    f = nussbaum_function("z2cos")
    means_hi, means_lo = [], []
    for k in (2, 5, 10):
        for s, store in ((2 * math.pi * k + math.pi / 2, means_hi), (2 * math.pi * k - math.pi / 2, means_lo)):
            z = torch.linspace(0, s, 200001, dtype=torch.float64)
            integral = torch.trapezoid(f(z), z).item()
            closed = (s * s - 2) * math.sin(s) + 2 * s * math.cos(s)
            assert integral == pytest.approx(closed, rel=1e-8)  # trapezoid error ~ s^3 h^2 / 12 |N''|
            store.append(integral / s)
    assert means_hi == sorted(means_hi) and means_hi[0] > 10
    assert means_lo == sorted(means_lo, reverse=True) and means_lo[0] < -10


def test_nominal_sign_at_start_is_wrong_for_positive_direction():
    """Spec §12: with zeta(0) = 0 the nominal N is positive until zeta passes pi/2 (then negative)."""
    f = nussbaum_function("z2cos")
    z = torch.tensor([0.5, 1.5, math.pi / 2 + 1e-3, 2.13], dtype=torch.float64)
    assert (f(z) > 0).tolist() == [True, True, False, False]
    # §12 quotes N(2.13) = -2.39 for the final zeta ~ 2.13 (rounded): N is -2.39 within zeta in [2.12, 2.135]
    lo, hi = (f(torch.tensor(z, dtype=torch.float64)).item() for z in (2.12, 2.135))
    assert lo > -2.39 > hi


def test_unknown_name_rejected():
    with pytest.raises(ValueError, match="nussbaum"):
        nussbaum_function("zeta_cubed")


def test_function_object_passes_through():
    f = nussbaum_function("expcos")
    assert nussbaum_function(f) is f
    assert np.isclose(f(torch.tensor(1.0, dtype=torch.float64)).item(), 0.0, atol=1e-15)  # cos(pi/2) = 0
