"""Strict-feedback plants, eq. (1), with per-plant parameters as (B,) buffers.

A plant is ``rhs(t, x, u_delayed, t_hold=None) -> (B, n)`` and ``output(x) -> (B,)``, plus the signs of
its control coefficients for the coordinate change of Remark 1, (3)-(4). Plants know nothing of
controllers; the loop is closed in :mod:`torch_adaptive.control._closed_loop`.

Known discontinuities (spec §7, normative since 2026-12-15): a piecewise-constant disturbance (Example
2's load step) is evaluated at ``t_hold``, the start time of the integrator's step, at every stage of
that step; ``t_hold=None`` evaluates it at the stage time (the earlier, straddling behaviour).
``discontinuities()`` lists the jump times, which the simulator requires to be grid points.
"""

from __future__ import annotations

import numbers

import torch
from torch import Tensor, nn

# the relations a plant may require of a parameter (``parameter_bounds``), for every plant of the batch
_RELATIONS = {
    "> 0": lambda v: v > 0,
    ">= 0": lambda v: v >= 0,
    "!= 0": lambda v: v != 0,
    ">= 1": lambda v: v >= 1,
}


def _param(value, batch: int, dtype: torch.dtype, name: str) -> Tensor:
    """A parameter as a finite (B,) tensor; a TypeError / ValueError naming it otherwise."""
    if value is None or isinstance(value, (str, bytes, bool)) or (
            isinstance(value, Tensor) and value.dtype == torch.bool):
        raise TypeError(f"{name}: expected a number or a ({batch},) tensor, got {value!r} ({type(value).__name__})")
    try:
        val = torch.as_tensor(value, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name}: expected a number or a ({batch},) tensor, got {value!r} ({err})") from None
    if val.ndim > 1 or (val.ndim == 1 and val.shape[0] not in (1, batch)):
        raise ValueError(f"{name}: expected a scalar or a ({batch},) tensor, got shape {tuple(val.shape)}")
    if not bool(torch.isfinite(val).all()):
        raise ValueError(f"{name}: expected finite values, got {val}")
    return val.expand(batch).clone()


class StrictFeedbackPlant(nn.Module):
    """Base of the strict-feedback class (1); holds the state x as a (B, n) buffer.

    Subclasses register their parameters as (B,) buffers (names in ``parameter_names``; every one is
    required, ``nominal`` holds the paper's values), may require relations of them
    (``parameter_bounds``: name -> ``"> 0"``, ``">= 0"``, ``"!= 0"`` or ``">= 1"``, with the reason), and
    implement :meth:`rhs` and :meth:`ctrl_coeffs`.

    Raises:
        TypeError: a missing or unknown parameter, a parameter that is not numeric, a batch that is not an
            integer, a dtype that is not floating.
        ValueError: a parameter of the wrong shape, not finite, or outside its ``parameter_bounds``; a bad x0.
    """

    order: int
    parameter_names: tuple[str, ...] = ()
    parameter_bounds: dict[str, tuple[str, str]] = {}

    def __init__(self, batch: int, x0, dtype: torch.dtype = torch.float64, **params) -> None:
        super().__init__()
        if isinstance(batch, bool) or not isinstance(batch, numbers.Integral):
            raise TypeError(f"batch: expected an integer >= 1, got {batch!r} ({type(batch).__name__})")
        if batch < 1:
            raise ValueError(f"batch: expected an integer >= 1, got {batch!r}")
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise TypeError(f"dtype: expected a floating-point torch.dtype (torch.float64 or torch.float32), "
                            f"got {dtype!r}")
        batch = int(batch)
        self.batch = batch
        plant = type(self).__name__
        missing = [name for name in self.parameter_names if name not in params]
        if missing:
            raise TypeError(f"{plant}: missing parameter(s) {missing}; expected {list(self.parameter_names)} "
                            f"(nominal values: {plant}.nominal)")
        unknown = sorted(set(params) - set(self.parameter_names))
        if unknown:
            raise TypeError(f"{plant}: unknown parameter(s) {unknown}; expected {list(self.parameter_names)}")
        for name in self.parameter_names:
            value = _param(params[name], batch, dtype, name)
            if name in self.parameter_bounds:
                relation, reason = self.parameter_bounds[name]
                if not bool(_RELATIONS[relation](value).all()):
                    raise ValueError(f"{name}: expected {relation} ({reason}), got {value.tolist()[:8]}")
            self.register_buffer(name, value)
        if x0 is None or isinstance(x0, (str, bytes, bool)):
            raise TypeError(f"x0: expected a ({self.order},) or ({batch}, {self.order}) tensor, got {x0!r}")
        x0 = torch.as_tensor(x0, dtype=dtype)
        if x0.ndim == 1:
            x0 = x0.expand(batch, -1)
        if x0.shape != (batch, self.order):
            raise ValueError(f"x0: expected shape ({self.order},) or ({batch}, {self.order}), got {tuple(x0.shape)}")
        if not bool(torch.isfinite(x0).all()):
            raise ValueError(f"x0: expected finite initial states, got {x0.tolist()[:4]}")
        self.register_buffer("x0", x0.clone())  # (B, n)
        self.register_buffer("x", x0.clone())  # (B, n), committed state

    def state_layout(self) -> list[tuple[str, int]]:
        return [("x", self.order)]

    def reset(self) -> None:
        self.x = self.x0.clone()

    def output(self, x: Tensor) -> Tensor:
        """y = x_1, (B,)."""
        return x[:, 0]

    def rhs(self, t: Tensor, x: Tensor, u_delayed: Tensor,
            t_hold: Tensor | None = None) -> Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def discontinuities(self) -> Tensor | None:
        """(B,) times at which a disturbance jumps (one a plant), or None for a smooth plant."""
        return None

    def ctrl_coeffs(self) -> Tensor:
        """(B, n): g_1, ..., g_{n-1} and g_n := sign(G_n) of Remark 1."""
        raise NotImplementedError

    def transformed_state(self, x: Tensor) -> Tensor:
        """X of Remark 1, (3): X_1 = x_1, X_i = x_i / (g_i ... g_n), (B, n)."""
        g = self.ctrl_coeffs()  # (B, n)
        tail = torch.flip(torch.cumprod(torch.flip(g, [1]), 1), [1])  # prod_{j=i..n} g_j
        scale = torch.cat([torch.ones_like(g[:, :1]), tail[:, 1:]], dim=1)
        return x / scale


class Example1Plant(StrictFeedbackPlant):
    r"""Example 1 of the paper, eq. (89) (spec §11.1).

    Equation:
        x1' = g1 x2 - x1/(1 + x1^4) + d1_amp sin(t/3)
        x2' = b2 u(t - tau) / (a2 + tanh(1 + x1)) - x2 exp(-x1^2) - d2_amp cos(t/6)
        y   = x1

    State: x = [x1, x2]. Input: the delayed saturated control u(t - tau), u in [-10, 10].
    Parameters ((B,) each; nominal): g1 = 0.3, b2 = 7 (its sign is the control direction of
    G_2 = b2/(a2 + tanh(1 + x1))), a2 = 15, d1_amp = 0.2, d2_amp = 0.1.
    Starting state: x(0) = [1.5, 1]. Reference: y_r = cos t.
    """

    order = 2
    parameter_names = ("g1", "b2", "a2", "d1_amp", "d2_amp")
    nominal = dict(g1=0.3, b2=7.0, a2=15.0, d1_amp=0.2, d2_amp=0.1)
    parameter_roles = {  # name -> (symbol in (89), meaning): the role tables of the experiment scripts
        "g1": ("g_1", "virtual control coefficient, unknown sign"),
        "b2": ("b_2", "G_2(x) = b_2 / (a_2 + tanh(1 + x_1)): its sign is the control direction"),
        "a2": ("a_2", "denominator constant of G_2"),
        "d1_amp": ("d_1", "amplitude of d_1(t) = d1_amp sin(t/3)"),
        "d2_amp": ("d_2", "amplitude of d_2(t) = -d2_amp cos(t/6)"),
    }
    parameter_bounds = {
        "g1": ("!= 0", "the control coefficient g_1 of (1)"),
        "b2": ("!= 0", "G_2 = b2/(a2 + tanh(1 + x1)) must not vanish"),
        "a2": (">= 1", "a2 + tanh(1 + x1) > 0, so that sign(G_2) = sign(b2)"),
    }

    def rhs(self, t: Tensor, x: Tensor, u_delayed: Tensor, t_hold: Tensor | None = None) -> Tensor:
        x1, x2 = x[:, 0], x[:, 1]  # smooth disturbances: always at the stage time t
        dx1 = self.g1 * x2 - x1 / (1 + x1**4) + self.d1_amp * torch.sin(t / 3)  # (89)
        dx2 = self.b2 * u_delayed / (self.a2 + torch.tanh(1 + x1)) - x2 * torch.exp(-x1**2) \
            - self.d2_amp * torch.cos(t / 6)  # (89)
        return torch.stack([dx1, dx2], dim=1)

    def ctrl_coeffs(self) -> Tensor:
        return torch.stack([self.g1, torch.sign(self.b2)], dim=1)  # g_2 = sign(G_2)


class CSTRPlant(StrictFeedbackPlant):
    r"""Example 2 of the paper: two CSTRs in series, eqs. (100)-(102) (spec §11.2, R21-R24).

    Equation (time in minutes):
        x1' = (F1/V2) x2 - (F2/V2) x1 - kr2 x1^2 + d1(t)/V2,   d1(t) = d1_step for t >= t_step else 0
        x2' = (Fi/V1) u(t - tau) - (F1/V1) x2 - kr1 x2^2 + d2/V1
        y   = x1

    State: x = [C_A2, C_A1] (mol/L; x1 = C_A2 is the output). Input: u = C_Ai, the inlet
    concentration, u in [0, 20] mol/L, delayed by tau = 0.18 min.
    Parameters ((B,) each; nominal): V1 = V2 = 25 L, Fi = F1 = F2 = 10 L/min, kr1 = 0.428,
    kr2 = 0.454 L/(mol min), d2 = 6 mol/min, d1_step = 5 mol/min at t_step = 20 min.
    Starting state: x(0) = [3.10, 5.05]. Reference: y_r = 1.15.
    """

    order = 2
    parameter_names = ("V1", "V2", "Fi", "F1", "F2", "kr1", "kr2", "d2", "d1_step", "t_step")
    nominal = dict(V1=25.0, V2=25.0, Fi=10.0, F1=10.0, F2=10.0, kr1=0.428, kr2=0.454, d2=6.0,
                   d1_step=5.0, t_step=20.0)
    parameter_roles = {  # name -> (symbol in (100)-(102), Table 1, meaning)
        "V1": ("V_1", "volume of reactor 1 (L)"), "V2": ("V_2", "volume of reactor 2 (L)"),
        "Fi": ("F_i", "feed flow (L/min): G_2 = F_i/V_1"), "F1": ("F_1", "flow 1 -> 2 (L/min): g_1 = F_1/V_2"),
        "F2": ("F_2", "outlet flow (L/min)"),
        "kr1": ("k_r1", "reaction coefficient, reactor 1 (L/(mol min)), order 2"),
        "kr2": ("k_r2", "reaction coefficient, reactor 2 (L/(mol min)), order 2"),
        "d2": ("d_2", "constant inlet mole flow into reactor 1 (mol/min)"),
        "d1_step": ("d_1", "load step (102) into reactor 2 (mol/min)"), "t_step": ("", "time of the load step (min)"),
    }
    parameter_bounds = {
        "V1": ("> 0", "a reactor volume"),
        "V2": ("> 0", "a reactor volume"),
        "Fi": ("> 0", "the feed flow: the input gain Fi/V1"),
        "F1": ("> 0", "the flow between the reactors: g_1 = F1/V2"),
        "F2": (">= 0", "an outlet flow"),
        "kr1": (">= 0", "a rate constant"),
        "kr2": (">= 0", "a rate constant"),
    }

    def rhs(self, t: Tensor, x: Tensor, u_delayed: Tensor, t_hold: Tensor | None = None) -> Tensor:
        x1, x2 = x[:, 0], x[:, 1]
        # load step d_1 at the step's start t_hold (spec §7, known discontinuity), or at the stage time t
        # (t_hold None: the old scheme); a time within 1e-9 of t_step (grid rounding) counts as after it
        t_d = t if t_hold is None else t_hold
        after = t_d >= self.t_step - 1e-9 * torch.clamp(self.t_step.abs(), min=1.0)
        d1 = torch.where(after, self.d1_step, torch.zeros_like(self.d1_step))
        dx1 = self.F1 / self.V2 * x2 - self.F2 / self.V2 * x1 - self.kr2 * x1**2 + d1 / self.V2  # (100)
        dx2 = self.Fi / self.V1 * u_delayed - self.F1 / self.V1 * x2 - self.kr1 * x2**2 + self.d2 / self.V1
        return torch.stack([dx1, dx2], dim=1)

    def ctrl_coeffs(self) -> Tensor:
        return torch.stack([self.F1 / self.V2, torch.sign(self.Fi / self.V1)], dim=1)

    def discontinuities(self) -> Tensor:
        return self.t_step  # the load step d_1, (B,)


class ChainBenchmarkPlant(StrictFeedbackPlant):
    r"""Order-n benchmark family of the strict-feedback class (1), for tests and the cost study.

    Equation (n = 2..5):
        x_i' = g x_{i+1} - a x_i + 0.1 sin(x_1) + dist sin(t),          1 <= i <= n-1
        x_n' = b (1 + 0.3 sin(x_1)^2) u(t - tau) - a x_n + 0.1 sin(x_1) + dist sin(t)
        y    = x_1

    State: x in R^n. Input: u(t - tau). Parameters ((B,) each; nominal): g = 1, b = 1, a = 0.5,
    dist = 0.05. G_n = b (1 + 0.3 sin^2 x_1) never vanishes and has the sign of b.
    Starting state: x(0) = [0.2, 0, ..., 0]. Reference: y_r = 0.5 sin(0.5 t).
    """

    parameter_names = ("g", "b", "a", "dist")
    nominal = dict(g=1.0, b=1.0, a=0.5, dist=0.05)
    parameter_roles = {"g": ("g", "coupling of the chain"), "b": ("b", "G_n = b (1 + 0.3 sin^2 x_1)"),
                       "a": ("a", "damping"), "dist": ("", "disturbance amplitude")}
    parameter_bounds = {
        "g": ("!= 0", "the coupling g of the chain"),
        "b": ("!= 0", "G_n = b (1 + 0.3 sin^2 x_1) must not vanish"),
    }

    def __init__(self, order: int, batch: int, x0=None, dtype: torch.dtype = torch.float64, **params) -> None:
        if not isinstance(order, int) or order < 2:
            raise ValueError(f"order: expected an integer n >= 2, got {order!r}")
        self.order = order
        if x0 is None:
            x0 = [0.2] + [0.0] * (order - 1)
        super().__init__(batch, x0, dtype=dtype, **params)

    def rhs(self, t: Tensor, x: Tensor, u_delayed: Tensor, t_hold: Tensor | None = None) -> Tensor:
        common = -self.a[:, None] * x + (0.1 * torch.sin(x[:, 0]) + self.dist * torch.sin(t))[:, None]
        coupling = torch.cat([self.g[:, None] * x[:, 1:],
                              (self.b * (1 + 0.3 * torch.sin(x[:, 0]) ** 2) * u_delayed)[:, None]], dim=1)
        return coupling + common  # (1)

    def ctrl_coeffs(self) -> Tensor:
        g = self.g[:, None].expand(-1, self.order - 1)
        return torch.cat([g, torch.sign(self.b)[:, None]], dim=1)
