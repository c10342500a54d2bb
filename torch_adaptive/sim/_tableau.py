"""Explicit Runge-Kutta methods as data: a Butcher tableau (stages c, a, weights b, order), spec §7.

The fixed-grid step is ``y_{k+1} = y_k + dt sum_i b_i k_i`` with ``k_i = f(t_k + c_i dt, y_k + dt sum_{j<i} a_ij
k_j)``, the layout of torchdiffeq's ``_ButcherTableau`` and of diffrax's solver classes. The order-4 scheme
(``history="cubic_v"``) runs every method through :meth:`Tableau.stage_state` and :meth:`Tableau.combine`, for
the state and for the quadrature states of the metrics alike. The earlier scheme (``history="linear_u"``)
keeps torchdiffeq's own arithmetic (``_step.rk_step``) bit for bit; the two agree to rounding (~1e-16).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor


@dataclass(frozen=True)
class Tableau:
    """A Butcher tableau of an explicit method.

    Attributes:
        name: the method's name in ``simulate(method=...)``.
        c: stage abscissae (s,), c_1 = 0.
        a: the strictly lower-triangular rows a_i (i = 2..s), a_i of length i - 1.
        b: the weights (s,), summing to 1.
        order: the classical order (for smooth right-hand sides).
    """

    name: str
    c: tuple[float, ...]
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        return len(self.b)

    def stage_state(self, index: int, y0: Tensor, dt: Tensor, slopes: list[Tensor]) -> Tensor:
        """The state of stage ``index`` (0-based, >= 1): y0 + dt sum_j a_ij k_j over the known slopes."""
        increment = None
        for coefficient, slope in zip(self.a[index - 1], slopes):
            if coefficient == 0.0:
                continue
            term = slope if coefficient == 1.0 else slope * coefficient
            increment = term if increment is None else increment + term
        return y0 if increment is None else y0 + dt * increment

    def combine(self, y0: Tensor | float, dt: Tensor, slopes: list[Tensor]) -> Tensor:
        """y0 + dt sum_i b_i k_i (the step's end)."""
        total = slopes[0] * self.b[0]
        for weight, slope in zip(self.b[1:], slopes[1:]):
            if weight != 0.0:
                total = total + slope * weight
        return y0 + dt * total


RK38 = Tableau("rk4", c=(0.0, 1 / 3, 2 / 3, 1.0), a=((1 / 3,), (-1 / 3, 1.0), (1.0, -1.0, 1.0)),
               b=(1 / 8, 3 / 8, 3 / 8, 1 / 8), order=4)  # the 3/8 rule (torchdiffeq's fixed-grid "rk4")
CLASSICAL_RK4 = Tableau("rk4_classic", c=(0.0, 0.5, 0.5, 1.0), a=((0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
                        b=(1 / 6, 1 / 3, 1 / 3, 1 / 6), order=4)
MIDPOINT = Tableau("midpoint", c=(0.0, 0.5), a=((0.5,),), b=(0.0, 1.0), order=2)
EULER = Tableau("euler", c=(0.0,), a=(), b=(1.0,), order=1)
TABLEAUX = {tableau.name: tableau for tableau in (RK38, CLASSICAL_RK4, MIDPOINT, EULER)}
