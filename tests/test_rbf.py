"""Gaussian RBF regressor (spec §2, eq. (8)): separable form vs dense formula, node order, properties."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from torch_adaptive.control._rbf import (
    GridRBF,
    RBFApproximator,
    gaussian_basis,
    grid_centers,
    separable_grid_basis,
    sigma_modification,
)


def numpy_basis(z: np.ndarray, lo: float, hi: float, width: float, q: int) -> np.ndarray:
    """Independent dense S(Z): itertools.product over linspace axes (first input slowest), exp(-d^2/w^2)."""
    axis = np.linspace(lo, hi, q)
    centers = np.array(list(itertools.product(axis, repeat=z.shape[1])))  # row-major: first slowest
    d2 = ((z[:, None, :] - centers[None]) ** 2).sum(-1)
    return np.exp(-d2 / width**2)


@pytest.mark.parametrize("inputs,q,lo,hi,width", [
    (1, 4, -8.0, 8.0, 6.0),   # S_s1 of Example 2
    (2, 4, -10.0, 10.0, 8.0),  # S_1, S_2, S_H of Example 1
    (4, 4, -8.0, 8.0, 6.0),   # W_S of Example 2: 256 nodes on 4 inputs
    (3, 3, -2.0, 2.0, 2.0),   # another per-axis count
    (5, 2, -1.0, 3.0, 1.5),
])
def test_separable_equals_dense(inputs, q, lo, hi, width):
    """Separable product of per-axis factors == dense exp(-||Z-mu||^2/w^2) == numpy product grid.

    Tolerance 1e-12 absolute on values in (0, 1]: the two forms differ only by rounding
    (exp(a) exp(b) vs exp(a + b): a few ulps).
    """
    gen = torch.Generator().manual_seed(inputs * 100 + q)
    z = (torch.rand(37, inputs, generator=gen, dtype=torch.float64) * 1.6 - 0.3) * (hi - lo) + lo
    sep = GridRBF(inputs, lo, hi, width, q, separable=True)
    dense = GridRBF(inputs, lo, hi, width, q, separable=False)
    s_sep, s_dense = sep(z), dense(z)
    assert s_sep.shape == (37, q**inputs)
    assert torch.allclose(s_sep, s_dense, rtol=0, atol=1e-12)
    direct = gaussian_basis(z, grid_centers([torch.linspace(lo, hi, q, dtype=torch.float64)] * inputs), width)
    assert torch.allclose(s_sep, direct, rtol=0, atol=1e-12)
    ref = numpy_basis(z.numpy(), lo, hi, width, q)
    assert np.allclose(s_sep.numpy(), ref, rtol=0, atol=1e-12)


def test_row_major_order_by_hand():
    """Centers of a 2-input, 3-per-axis grid on [-1, 1]: first input slowest (spec §2), written out."""
    rbf = GridRBF(2, -1.0, 1.0, 1.0, nodes_per_dim=3)
    expected = torch.tensor([[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 0], [0, 1], [1, -1], [1, 0], [1, 1]],
                            dtype=torch.float64)
    assert torch.equal(rbf.centers, expected)
    # basis at Z = (-1, 1): node 2 (center (-1, 1)) is exactly 1; node 6 (center (1, -1)) is exp(-8/w^2)
    s = rbf(torch.tensor([[-1.0, 1.0]], dtype=torch.float64))[0]
    assert s[2].item() == 1.0
    assert s[6].item() == pytest.approx(math.exp(-8.0), rel=1e-14)
    assert s[0].item() == pytest.approx(math.exp(-4.0), rel=1e-14)  # center (-1, -1): d^2 = 4
    # the separable path gives the same order
    assert torch.allclose(rbf(torch.tensor([[0.3, -0.7]], dtype=torch.float64)),
                          GridRBF(2, -1.0, 1.0, 1.0, 3, separable=False)(torch.tensor([[0.3, -0.7]],
                                                                                      dtype=torch.float64)),
                          rtol=0, atol=1e-15)


def test_width_convention_is_w_squared_not_two_w_squared():
    """s = exp(-d^2 / w^2) (spec §2, §13): at distance d = w from the only center, s = e^-1 (not e^-1/2)."""
    rbf = GridRBF(1, 2.0, 2.0 + 1e-9, 3.0, nodes_per_dim=1)  # one center at 2
    s = rbf(torch.tensor([[5.0]], dtype=torch.float64))
    assert s.item() == pytest.approx(math.exp(-1.0), rel=1e-12)


def test_example_centers_are_linspace_endpoints_included():
    """R14: linspace(lo, hi, 4) = {-10, -10/3, 10/3, 10} for Example 1's grid."""
    rbf = GridRBF(1, -10.0, 10.0, 8.0)
    assert torch.allclose(rbf.axis, torch.tensor([-10.0, -10 / 3, 10 / 3, 10.0], dtype=torch.float64),
                          rtol=0, atol=1e-14)


def test_dense_basis_per_plant_width():
    """gaussian_basis with a (B,) width gives each row the basis of its own scalar width."""
    z = torch.tensor([[0.5, -1.0], [2.0, 3.0]], dtype=torch.float64)
    axes = [torch.linspace(-4, 4, 4, dtype=torch.float64)] * 2
    both = gaussian_basis(z, grid_centers(axes), torch.tensor([1.5, 4.0], dtype=torch.float64))
    assert torch.allclose(both[0], separable_grid_basis(z[:1], axes, 1.5)[0], rtol=0, atol=1e-12)
    assert torch.allclose(both[1], separable_grid_basis(z[1:], axes, 4.0)[0], rtol=0, atol=1e-12)


def test_basis_grad_matches_finite_difference():
    """dS/dZ of GridRBF.basis_grad (used by exact_hdot) vs central differences, h = 1e-6.

    Central-difference error ~ h^2 |S'''| + eps/h ~ 1e-12 + 2e-10; tolerance 1e-8.
    """
    rbf = GridRBF(3, -2.0, 2.0, 1.7, 4)
    z = torch.tensor([[0.3, -1.1, 0.8], [1.9, 0.0, -2.5]], dtype=torch.float64)
    grad = rbf.basis_grad(z, rbf(z))
    h = 1e-6
    for q in range(3):
        e = torch.zeros_like(z)
        e[:, q] = h
        fd = (rbf(z + e) - rbf(z - e)) / (2 * h)
        assert torch.allclose(grad[:, :, q], fd, rtol=0, atol=1e-8)


def test_approximator_and_sigma_modification_by_hand():
    """W^T S (7) and the sigma-modified law Wdot = gamma e S - sigma (W - W^0) (41) on numbers."""
    rbf = GridRBF(1, -1.0, 1.0, 1.0, nodes_per_dim=2)
    net = RBFApproximator(rbf, "w_test", batch=2, weights_init=torch.tensor([0.5, -1.0]), weights_ref=0.25)
    assert torch.equal(net.weights, torch.tensor([[0.5, 0.5], [-1.0, -1.0]], dtype=torch.float64))
    S = torch.tensor([[0.2, 0.7], [1.0, 0.1]], dtype=torch.float64)
    assert torch.allclose(net(net.weights, S), torch.tensor([0.45, -1.1], dtype=torch.float64), atol=1e-15)
    wdot = sigma_modification(net.weights, S, error=torch.tensor([2.0, -1.0], dtype=torch.float64),
                              gain=torch.tensor([0.1, 0.3], dtype=torch.float64),
                              leak=torch.tensor([4.0, 0.5], dtype=torch.float64), weights_ref=0.25)
    expected = torch.tensor([[0.1 * 2 * 0.2 - 4 * 0.25, 0.1 * 2 * 0.7 - 4 * 0.25],
                             [-0.3 * 1.0 - 0.5 * (-1.25), -0.3 * 0.1 - 0.5 * (-1.25)]], dtype=torch.float64)
    assert torch.allclose(wdot, expected, rtol=0, atol=1e-15)


# ------------------------------------------------------------------------------------------------ properties
@given(
    inputs=st.integers(1, 3),
    q=st.integers(1, 4),
    lo=st.floats(-10, 0),
    span=st.floats(0.5, 10),
    width=st.floats(2.0, 10.0),
    data=st.data(),
)
def test_basis_in_unit_interval_with_shape(inputs, q, lo, span, width, data):
    """0 < s_j <= 1 and shape (B, q^m); inputs within 15 of the grid keep d^2/w^2 < 700 (no underflow)."""
    hi = lo + span
    batch = data.draw(st.integers(1, 5))
    values = data.draw(st.lists(st.floats(-15, 15), min_size=batch * inputs, max_size=batch * inputs))
    z = torch.tensor(values, dtype=torch.float64).reshape(batch, inputs)
    s = GridRBF(inputs, lo, hi, width, q)(z)
    assert s.shape == (batch, q**inputs)
    assert bool((s > 0).all()) and bool((s <= 1).all())


@given(z=st.floats(-30, 30), width=st.floats(0.1, 20))
def test_basis_is_one_exactly_at_a_center_and_max_there(z, width):
    """s_j(mu_j) = 1 and every other node is smaller (Gaussian peaked at its center)."""
    rbf = GridRBF(1, z - 1.0, z + 2.0, width, nodes_per_dim=2)  # centers z - 1 and z + 2
    s = rbf(torch.tensor([[z - 1.0]], dtype=torch.float64))[0]
    assert s[0].item() == 1.0
    assert s[1].item() < 1.0


@pytest.mark.parametrize("width", [0.0, -1.0, float("nan"), float("inf")])
def test_non_positive_width_rejected(width):
    with pytest.raises(ValueError, match="width"):
        GridRBF(2, -1.0, 1.0, width)


def test_wrong_input_shape_rejected():
    with pytest.raises(ValueError, match="z: expected shape"):
        GridRBF(2, -1.0, 1.0, 1.0)(torch.zeros(3, 3, dtype=torch.float64))


def test_centered_rbf_arbitrary_centers_by_hand():
    """CenteredRBF on 3 arbitrary centers in R^2 against exp(-||z - mu||^2 / w^2) written out."""
    from torch_adaptive.control._rbf import CenteredRBF, RBFApproximator

    centers = torch.tensor([[0.0, 1.0], [2.0, -1.0], [-0.5, 0.25]], dtype=torch.float64)
    rbf = CenteredRBF(centers, width=1.5)
    z = torch.tensor([[0.3, -0.2], [1.0, 1.0]], dtype=torch.float64)
    s = rbf(z)
    for b in range(2):
        for j in range(3):
            d2 = sum((z[b, q].item() - centers[j, q].item()) ** 2 for q in range(2))
            assert abs(s[b, j].item() - math.exp(-d2 / 1.5**2)) < 1e-15
    net = RBFApproximator(rbf, "w_test", batch=2, weights_init=0.5)
    assert torch.allclose(net(net.weights, s), 0.5 * s.sum(1), rtol=1e-15, atol=0)
    with pytest.raises(ValueError, match="width"):
        CenteredRBF(centers, width=0.0)
    with pytest.raises(ValueError, match="z"):
        rbf(torch.zeros(2, 3, dtype=torch.float64))
