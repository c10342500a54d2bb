"""Gaussian RBF regressors, eqs. (7)-(8), and the approximator W^T S(Z).

Shapes: B plants, m inputs, r nodes.
"""

from __future__ import annotations

import math
import numbers

import torch
from torch import Tensor, nn

from ..base._state import StatefulModule, full


def gaussian_basis(z: Tensor, centers: Tensor, width: float | Tensor) -> Tensor:
    """Dense Gaussian regressor, eq. (8): s_j(Z) = exp(-||Z - mu_j||^2 / w^2).

    Args:
        z: inputs, (B, m).
        centers: node centers mu_j, (r, m).
        width: w (scalar or (B,)); note w^2, not 2 w^2 (spec §2).

    Returns:
        The basis S(Z), (B, r).
    """
    w = torch.as_tensor(width, dtype=z.dtype, device=z.device)
    if w.ndim == 1:
        w = w[:, None]
    sq_dist = ((z[:, None, :] - centers[None, :, :]) ** 2).sum(-1)  # (B, r)
    return torch.exp(-sq_dist / w**2)  # eq. (8)


def grid_centers(axes: list[Tensor]) -> Tensor:
    """Full tensor-product centers in row-major order (first input varies slowest), (r, m)."""
    mesh = torch.meshgrid(*axes, indexing="ij")
    return torch.stack([g.reshape(-1) for g in mesh], dim=-1)


def separable_grid_basis(z: Tensor, axes: list[Tensor], width: float | Tensor) -> Tensor:
    """Gaussian regressor on a tensor grid through its separable form.

    exp(-sum_q (z_q - c_q)^2 / w^2) = prod_q exp(-(z_q - c_q)^2 / w^2): with q points an axis,
    m * q exponentials replace q^m (16 instead of 256 for m = 4, q = 4). Same numbers as
    :func:`gaussian_basis` on :func:`grid_centers` (row-major product order).

    The product is formed node-major, (r, B), and returned as its (B, r) transpose: the plants
    are then the contiguous (vectorised) dimension, also inside compiled code.

    Args:
        z: inputs, (B, m).
        axes: m tensors of per-axis center coordinates, each (q_i,).
        width: w, a scalar shared by all plants.

    Returns:
        The basis S(Z), (B, prod q_i).
    """
    batch = z.shape[0]
    basis = None
    for factor in separable_grid_factors(z, axes, width):
        basis = factor if basis is None else (basis[:, None, :] * factor[None, :, :]).reshape(-1, batch)
    return basis.t()


def separable_grid_factors(z: Tensor, axes: list[Tensor], width: float | Tensor) -> list[Tensor]:
    """The per-axis factors of :func:`separable_grid_basis`: s_q(z_q) = exp(-(z_q - c_q)^2 / w^2), each (q_i, B)."""
    w = torch.as_tensor(width, dtype=z.dtype, device=z.device)
    return [torch.exp(-((z[:, q][None, :] - axis[:, None]) ** 2) / w**2) for q, axis in enumerate(axes)]  # eq. (8)


class GaussianRegressor(nn.Module):
    """Base of the Gaussian regressors (8): input check, node count, dS/dZ; subclasses give ``basis``.

    Subclasses set ``inputs`` (m), ``width`` (w) and the buffer ``centers`` (r, m).
    """

    inputs: int
    width: float

    @property
    def nodes(self) -> int:
        """r, the number of nodes."""
        return self.centers.shape[0]

    def forward(self, z: Tensor) -> Tensor:
        """S(Z): (B, m) -> (B, r)."""
        if z.ndim != 2 or z.shape[1] != self.inputs:
            raise ValueError(f"z: expected shape (B, {self.inputs}), got {tuple(z.shape)}")
        return self.basis(z)

    def basis(self, z: Tensor) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def basis_grad(self, z: Tensor, basis: Tensor) -> Tensor:
        """dS/dZ: (B, r, m), from ds_j/dz_q = -2 (z_q - mu_jq) / w^2 * s_j (derivative of (8))."""
        return -2.0 * (z[:, None, :] - self.centers[None]) / self.width**2 * basis[:, :, None]


class GridRBF(GaussianRegressor):
    """Gaussian regressor S(Z) on a tensor grid, eq. (8), spec §2.

    Centers per input dimension are ``linspace(lo, hi, nodes_per_dim)`` (endpoints included),
    combined in row-major product order. ``separable=True`` evaluates the product of per-axis
    factors (the fast path); ``False`` evaluates the dense formula.

    Args:
        inputs: m, the input dimension.
        lo, hi: the grid range of every axis.
        width: w > 0.
        nodes_per_dim: points per axis (the paper's recipe: 4).
        separable: use the separable fast path.
    """

    def __init__(
        self,
        inputs: int,
        lo: float,
        hi: float,
        width: float,
        nodes_per_dim: int = 4,
        separable: bool = True,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        if not isinstance(inputs, int) or inputs < 1:
            raise ValueError(f"inputs: expected a positive integer, got {inputs!r}")
        if not (width > 0 and math.isfinite(width)):
            raise ValueError(f"width: expected a positive finite RBF width w, got {width!r}")
        if not lo < hi:
            raise ValueError(f"lo, hi: expected lo < hi, got lo={lo!r}, hi={hi!r}")
        if isinstance(nodes_per_dim, bool) or not isinstance(nodes_per_dim, numbers.Integral) or nodes_per_dim < 1:
            raise ValueError(f"nodes_per_dim: expected an integer >= 1, got {nodes_per_dim!r}")
        self.inputs = inputs
        self.width = float(width)
        self.separable = separable
        axis = torch.linspace(lo, hi, nodes_per_dim, dtype=dtype)
        self.register_buffer("axis", axis)  # (q,)
        self.register_buffer("centers", grid_centers([axis] * inputs))  # (r, m)

    def basis(self, z: Tensor) -> Tensor:
        """S(Z) without input checks (used inside the integrator's step)."""
        if self.separable:
            return separable_grid_basis(z, [self.axis] * self.inputs, self.width)
        return gaussian_basis(z, self.centers, self.width)

    def factors(self, z: Tensor) -> list[Tensor]:
        """The separable factors of S(Z): S = s_1(z_1) (x) ... (x) s_m(z_m), each (q, B) (feature-major)."""
        return separable_grid_factors(z, [self.axis] * self.inputs, self.width)


class CenteredRBF(GaussianRegressor):
    """Gaussian regressor S(Z), eq. (8), on arbitrary centers (r, m) (no grid structure, dense formula).

    Args:
        centers: mu_j, (r, m).
        width: w > 0.
    """

    def __init__(self, centers: Tensor, width: float) -> None:
        super().__init__()
        if centers.ndim != 2:
            raise ValueError(f"centers: expected shape (r, m), got {tuple(centers.shape)}")
        if not (width > 0 and math.isfinite(width)):
            raise ValueError(f"width: expected a positive finite RBF width w, got {width!r}")
        self.inputs, self.width = centers.shape[1], float(width)
        self.register_buffer("centers", centers.clone())  # (r, m)
        self.register_buffer("axis", centers[:, 0].clone())  # dtype/device carrier, as GridRBF's

    def basis(self, z: Tensor) -> Tensor:
        """S(Z) by the dense formula, (B, r)."""
        return gaussian_basis(z, self.centers, self.width)


class RBFApproximator(StatefulModule):
    """NN approximator W^T S(Z), eq. (7), whose weights W are a (B, r) state buffer.

    The weights are adapted by a law (e.g. the sigma-modification (41)), never by autograd.

    Args:
        regressor: the basis S(Z) (a :class:`GridRBF` or :class:`CenteredRBF`).
        state_name: the unique name of the weight state (e.g. ``"w_obs_1"`` for W_1).
        batch: B.
        weights_init: W(0), every element equal (spec R15); a scalar or (B,).
        weights_ref: W^0 of the sigma-modification (scalar).
    """

    def __init__(self, regressor: GaussianRegressor, state_name: str, batch: int, weights_init=0.0,
                 weights_ref: float = 0.0) -> None:
        super().__init__()
        self.regressor = regressor
        self.state_name = state_name
        self.weights_ref = float(weights_ref)
        self.declare_state(state_name, full(batch, regressor.nodes, weights_init, regressor.axis.dtype))

    @property
    def weights(self) -> Tensor:
        """The committed weights W, (B, r)."""
        return getattr(self, self.state_name)

    def forward(self, weights: Tensor, basis: Tensor) -> Tensor:
        """W^T S, eq. (7): (B, r), (B, r) -> (B,) (reduced node-major, plants contiguous)."""
        return (weights.t() * basis.t()).sum(0)


def sigma_modification(weights: Tensor, basis: Tensor, error: Tensor, gain: Tensor, leak: Tensor,
                       weights_ref: float) -> Tensor:
    """Sigma-modified adaptation law, eqs. (41), (52), (72)-(74): Wdot = gamma e S - sigma (W - W^0).

    Args:
        weights: W, (B, r). basis: S, (B, r). error: the surface z_i, (B,).
        gain: gamma, (B,). leak: sigma, (B,). weights_ref: W^0.
    """
    law = (gain * error)[None, :] * basis.t() - leak[None, :] * (weights.t() - weights_ref)  # (r, B)
    return law.t()

