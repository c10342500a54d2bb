"""NN adaptive observer, eq. (16) (spec §3), with its networks Fbarhat_1, Fhat_i and Hhat (spec §2).

The observer state Xhat estimates the transformed state X of Remark 1, not x. Its networks'
weights are states too; their adaptation laws (41), (52), (61), (72), (73) need the surfaces, so the
controller computes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule
from ._rbf import GridRBF, RBFApproximator


def check_hurwitz(gains: Tensor) -> None:
    """Raise unless s^n + k_1 s^{n-1} + ... + k_n is Hurwitz for every plant's gains (B, n)."""
    rows = np.unique(gains.detach().cpu().numpy().reshape(-1, gains.shape[-1]), axis=0)
    for row in rows:
        roots = np.roots(np.concatenate([[1.0], row]))
        if not np.all(roots.real < 0):
            raise ValueError(
                f"k_1..k_n (observer_gain): expected gains making s^n + k_1 s^(n-1) + ... + k_n Hurwitz, got "
                f"k = {row.tolist()} with roots {np.round(roots, 6).tolist()}"
            )


@dataclass
class ObserverApproximations:
    """The observer networks evaluated at one stage (all (B,) unless noted)."""

    inputs: dict[int, Tensor]  # d -> Z_d = [y, Xhat_2, ..., Xhat_d], (B, d)
    bases: dict[int, Tensor]  # d -> S(Z_d), (B, q^d)
    f1_bar: Tensor  # Fbarhat_1 = W_1^T S_1
    f_hat: dict[int, Tensor]  # i -> Fhat_i = W_i^T S_i, 2 <= i <= n
    h_hat: Tensor  # Hhat = W_H^T S_H
    regressors: dict[int, GridRBF]  # d -> the regressor on Z_d (for dS/dZ)

    def basis_of(self, i: int) -> Tensor:
        """S_i for network i (1..n): input [y, Xhat_2..Xhat_max(i,2)]; S_H is ``basis_of(n)``."""
        return self.bases[max(i, 2)]


class NNObserver(StatefulModule):
    """Adaptive NN observer, eq. (16): Xhatdot_i = Xhat_{i+1} + Fhat_i + k_i e_1, Xhatdot_n = Hhat u(t-tau) + ...

    States: ``x_hat`` (n); the network weights ``w_obs_1`` (W_1), ``w_obs_i`` (W_i, 2 <= i <= n),
    ``w_input_gain`` (W_H), held by the child approximators.

    Args:
        order: n >= 2.
        batch: B.
        observer_gain: k_1..k_n, (n,) or (B, n); must make the observer polynomial Hurwitz.
        x_hat0: Xhat(0), (n,) or (B, n).
        lo, hi, width, nodes_per_dim: the RBF grid shared by the networks (spec §2).
        w1_init, wf_init, wh_init: W_1(0), W_i(0) (i >= 2), W_H(0), every element equal.
        weights_ref: W^0 of the sigma-modification.
    """

    def __init__(self, order: int, batch: int, observer_gain, x_hat0, lo: float, hi: float, width: float,
                 nodes_per_dim: int = 4, w1_init=0.0, wf_init=0.0, wh_init=0.0,
                 weights_ref: float = 0.0, dtype: torch.dtype = torch.float64, separable: bool = True) -> None:
        super().__init__()
        if not isinstance(order, int) or order < 2:
            raise ValueError(f"order: expected an integer n >= 2, got {order!r}")
        self.order = order
        k = _per_plant_vector(observer_gain, batch, order, dtype, "observer_gain")
        check_hurwitz(k)
        self.register_buffer("observer_gain", k)  # k_i, (B, n)
        self.declare_state("x_hat", _per_plant_vector(x_hat0, batch, order, dtype, "x_hat0"))  # (B, n)
        self.regressors = nn.ModuleDict({
            str(d): GridRBF(d, lo, hi, width, nodes_per_dim, separable=separable, dtype=dtype)
            for d in range(2, order + 1)
        })
        self.f1_bar = RBFApproximator(self.regressors["2"], "w_obs_1", batch, w1_init, weights_ref)  # W_1
        self.f_hat = nn.ModuleDict({
            str(i): RBFApproximator(self.regressors[str(i)], f"w_obs_{i}", batch, wf_init, weights_ref)
            for i in range(2, order + 1)
        })  # W_i
        self.h_hat = RBFApproximator(self.regressors[str(order)], "w_input_gain", batch, wh_init,
                                     weights_ref)  # W_H

    def approximations(self, y: Tensor, s: State) -> ObserverApproximations:
        """Evaluate the networks (spec §2, R5: the first input is the measured y)."""
        x_hat = s["x_hat"]
        inputs, bases = {}, {}
        for d in range(2, self.order + 1):
            inputs[d] = torch.cat([y[:, None], x_hat[:, 1:d]], dim=1)  # [y, Xhat_2..Xhat_d], (B, d)
            bases[d] = self.regressors[str(d)].basis(inputs[d])
        f1_bar = self.f1_bar(s["w_obs_1"], bases[2])  # Fbarhat_1, (31)
        f_hat = {i: self.f_hat[str(i)](s[f"w_obs_{i}"], bases[i]) for i in range(2, self.order + 1)}
        h_hat = self.h_hat(s["w_input_gain"], bases[self.order])  # Hhat = W_H^T S_H
        return ObserverApproximations(inputs, bases, f1_bar, f_hat, h_hat,
                                      {d: self.regressors[str(d)] for d in bases})

    def derivative(self, y: Tensor, x_hat: Tensor, approx: ObserverApproximations, u_delayed: Tensor) -> Tensor:
        """Xhatdot, eq. (16), (B, n)."""
        e1 = y - x_hat[:, 0]  # e_1 = y - Xhat_1 (R6)
        k = self.observer_gain
        rows = [x_hat[:, 1] + approx.f1_bar + k[:, 0] * e1]  # (16), i = 1
        for i in range(2, self.order):
            rows.append(x_hat[:, i] + approx.f_hat[i] + k[:, i - 1] * e1)  # (16), 2 <= i <= n-1
        rows.append(approx.h_hat * u_delayed + approx.f_hat[self.order] + k[:, -1] * e1)  # (16), i = n
        return torch.stack(rows, dim=1)


def _per_plant_vector(value, batch: int, size: int, dtype: torch.dtype, name: str) -> Tensor:
    val = torch.as_tensor(value, dtype=dtype)
    if val.ndim == 1:
        val = val.expand(batch, -1)
    if val.shape != (batch, size):
        raise ValueError(f"{name}: expected shape ({size},) or ({batch}, {size}), got {tuple(val.shape)}")
    if not bool(torch.isfinite(val).all()):
        raise ValueError(f"{name}: expected finite values")
    return val.clone()
