"""Sigma-modified networks on a separable basis, integrated without their r dense ODE states (spec §2, §7).

A weight state W with the law Wdot = a(t) S(t) - sigma (W - W^0) ((41), (72)-(74); a = gamma z per
plant, sigma constant per plant) on a separable regressor S = s_1 (x) s_2 (x) ... (x) s_m (row-major
product, :func:`~torch_adaptive.control._rbf.separable_grid_basis`) is linear in V = W - W^0. Inside one Runge-Kutta
step from W_k every stage value and every stage rate is therefore exactly

    W_stage = W_k + c V_k + sum_j beta_j S_j,        V_k = W_k - W^0,

with per-plant scalars (c, beta_j) and S_j the basis at stage j. The integrator carries the
coefficients (c, beta_1..beta_J) as ordinary ODE rows (their rates are (-sigma (1 + c), -sigma beta_j
+ a delta_ij), affine in the coefficients, so the dense tableau integrates them exactly) and
materialises W_{k+1} once at the end of the step (:func:`materialise`). The network's output at stage i,

    W_stage^T S_i = (1 + c) W_k^T S_i - c W^0 prod_d sum(s_id) + sum_j beta_j prod_d (s_jd . s_id),

costs one separable contraction of W_k and a few q-element dot products (:meth:`LowRankStage.dot`).

Shapes: B plants, m inputs, q_d nodes on axis d, r = prod_d q_d; everything feature-major: weights
(r, B), factors (q_d, B), coefficients (B,).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor


@dataclass
class SeparableBasis:
    """S = s_1 (x) ... (x) s_m, kept as its factors s_d(Z_d), each (q_d, B) (eq. (8) per axis)."""

    factors: list[Tensor]

    def dense(self) -> Tensor:
        """The (r, B) basis (row-major product: the first factor varies slowest)."""
        return outer(self.factors)


def outer(factors: list[Tensor]) -> Tensor:
    """Row-major outer product of per-axis factors (q_d, B) -> (r, B) (as ``separable_grid_basis``)."""
    batch = factors[0].shape[-1]
    basis = factors[0]
    for factor in factors[1:]:
        basis = (basis[:, None, :] * factor[None, :, :]).reshape(-1, batch)
    return basis


def contract(weights: Tensor, factors: list[Tensor]) -> Tensor:
    """W^T S for a separable S without forming S: (r, B), factors (q_d, B) -> (B,).

    The last axis is contracted first: (q_1..q_m) -> (q_1..q_{m-1}) -> ... (r + r/q_m + ... multiply-adds).
    """
    batch = weights.shape[-1]
    out = weights
    for factor in reversed(factors):
        q = factor.shape[0]
        out = (out.reshape(-1, q, batch) * factor[None, :, :]).sum(1)  # (rest, B)
    return out[0]


def cross(left: list[Tensor], right: list[Tensor]) -> Tensor:
    """S_a^T S_b of two separable bases = prod_d (s_ad . s_bd), (B,)."""
    out = None
    for a, b in zip(left, right):
        term = (a * b).sum(0)
        out = term if out is None else out * term
    return out


@dataclass
class LowRankStage:
    """A stage value W_k + c V_k + sum_j beta_j S_j of a sigma-modified separable network (module docstring).

    base: W_k, (r, B) (feature-major rows of the step's state). weights_ref: W^0 (scalar).
    coef: c, (B,), or None (stage 1: W_stage = W_k). terms: [(beta_j (B,), factors of S_j)] of the earlier
    stages j.
    """

    base: Tensor
    weights_ref: float
    coef: Tensor | None = None
    terms: list[tuple[Tensor, list[Tensor]]] = field(default_factory=list)

    def dot(self, factors: list[Tensor]) -> Tensor:
        """W_stage^T S for S given by its factors, (B,) ((66): W_S^T S_S)."""
        w_dot_s = contract(self.base, factors)  # W_k^T S
        if self.coef is None:
            return w_dot_s
        ones = None  # sum(S) = prod_d sum(s_d), for W^0 1^T S
        for factor in factors:
            total = factor.sum(0)
            ones = total if ones is None else ones * total
        out = w_dot_s + self.coef * (w_dot_s - self.weights_ref * ones)  # (1 + c) W_k^T S - c W^0 1^T S
        for beta, previous in self.terms:
            out = out + beta * cross(previous, factors)
        return out


@dataclass
class LowRankRate:
    """The rate a S - sigma (W - W^0) of such a network ((41), (74)): a (B,) and the factors of S.

    The leak part -sigma (W - W^0) is implied by the network's declared sigma (the integrator adds it).
    """

    gain: Tensor  # a = gamma z, (B,)
    factors: list[Tensor]  # s_d, each (q_d, B)


def coefficient_rate(rate: LowRankRate, coefficients: Tensor, leak: Tensor, stage: int) -> Tensor:
    """d/dt of the coefficients (c, beta_1..beta_J), (1 + J, B), at stage ``stage`` (0-based).

    From Vdot = a S_stage - sigma V with V = (1 + c) V_k + sum_j beta_j S_j: cdot = -sigma (1 + c),
    betadot_j = -sigma beta_j + a [j == stage] ((74)).
    """
    rows = -leak[None, :] * coefficients
    rows = torch.cat([rows[:1] - leak[None, :], rows[1:]], dim=0)
    slot = 1 + stage
    return torch.cat([rows[:slot], rows[slot:slot + 1] + rate.gain[None, :], rows[slot + 1:]], dim=0)


def materialise(base: Tensor, weights_ref: float, coefficients: Tensor, stage_factors: list[list[Tensor]]) -> Tensor:
    """W_{k+1} = W_k + c (W_k - W^0) + sum_j beta_j S_j, (r, B), from the end-of-step coefficients (1 + J, B).

    A frozen plant has all coefficients exactly 0, so its W_{k+1} is W_k bit for bit.
    """
    update = None
    for j, factors in enumerate(stage_factors):
        term = outer([coefficients[1 + j][None, :] * factors[0]] + list(factors[1:]))  # beta_j S_j
        update = term if update is None else update + term
    out = base + coefficients[0][None, :] * (base - weights_ref)
    return out if update is None else out + update
