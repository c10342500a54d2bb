"""The paper's examples (spec §11) and the order-n benchmark family, as parameter tables by spec name.

``build_example(name, variant, batch, overrides)`` returns a ready :class:`ClosedLoop`. Every
parameter may be a scalar (all plants) or a (B,) tensor (one value a plant), so a population of
plants or a design search runs as one batch. Names follow the spec: ``K``, ``C_1``, ``pi_2``,
``sigma``, ``gamma_s1``, ``gamma_1``, ``gamma_S``, ``gamma_H``, ``beta``, ``vartheta``, ``k_1``, ``W0``,
``K_2``; grids ``lo``, ``hi``, ``width``, ``nodes``, ``nodes_S``; initial values ``xhat0_i``, ``x0_i``,
``W_s1_0``, ``W_1_0``, ``W_f_0`` (W_i(0), i >= 2), ``W_S_0``, ``W_H_0``, ``zeta0``; ``sigma_s1``, the leak of
the W_s1 law alone (None: equal to ``sigma``); actuator and delay
``u_min``, ``u_max``, ``tau``, ``u_pre``; and the plant's own parameters (see each plant's docstring).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .closed_loop import ClosedLoop
from .delay import ConstantDelay, as_numeric, check_batch_size, check_float_dtype, per_plant
from .plants import ChainBenchmarkPlant, CSTRPlant, Example1Plant, StrictFeedbackPlant
from .references import ConstantReference, CosineReference, SineReference
from .variants import build_controller, design_of

SCALAR_NAMES = ("lo", "hi", "width", "nodes", "nodes_S", "W0", "u_pre")
COUNT_NAMES = ("nodes", "nodes_S")  # RBF nodes per axis: whole numbers >= 1
_COMMON = dict(sigma_s1=None, W0=0.08, W_s1_0=0.1, W_1_0=0.13, W_f_0=0.13, W_S_0=0.0, W_H_0=0.5, zeta0=0.0, u_pre=0.0,
               nodes=4, nodes_S=4,
               # the delay-robust step 1 (docs/delay_robust_design.md; read only by the delay_robust designs):
               # output lead rho, reference preview rho_r (fractions of tau), gain offset c_0, outer-gain bound kappa
               rho=1.0, rho_r=1.0, c_0=0.0, kappa=1.0)


@dataclass(frozen=True)
class ExampleSpec:
    """One example: order, plant, reference, default parameters, horizon."""

    name: str
    order: int
    plant: Callable[..., StrictFeedbackPlant]  # (batch, x0, dtype, **plant_params) -> plant
    plant_params: dict
    reference: Callable[[], nn.Module]
    params: dict  # design, observer, grid, initial values, actuator, delay (spec names)
    t_end: float
    dt: float
    transient: float
    description: str = ""

    def defaults(self) -> dict:
        """Every parameter of the example by name (design, plant, initial state)."""
        out = dict(self.params)
        out.update(self.plant_params)
        return out


EXAMPLE1 = ExampleSpec(
    name="example1", order=2, plant=Example1Plant, plant_params=dict(Example1Plant.nominal),
    reference=CosineReference,
    params=dict(_COMMON, lo=-10.0, hi=10.0, width=8.0, k_1=30.0, k_2=50.0, K=4.0, K_2=4.0, C_1=2.4, C_2=3.0,
                pi_2=0.02, sigma=0.14, gamma_s1=0.09, gamma_1=0.06, gamma_2=0.09, gamma_S=0.0135,
                gamma_H=0.0133, beta=0.55, vartheta=0.19, tau=0.35, u_min=-10.0, u_max=10.0, x0_1=1.5, x0_2=1.0,
                xhat0_1=0.0, xhat0_2=0.0),
    t_end=20.0, dt=1e-3, transient=5.0,
    description="Example 1, eq. (89): second-order plant, y_r = cos t, tau = 0.35 s, |u| <= 10 (spec §11.1)",
)

EXAMPLE2 = ExampleSpec(
    name="example2", order=2, plant=CSTRPlant, plant_params=dict(CSTRPlant.nominal),
    reference=lambda: ConstantReference(1.15),
    params=dict(_COMMON, lo=-8.0, hi=8.0, width=6.0, k_1=12.0, k_2=19.5, K=45.0, K_2=45.0, C_1=7.0, C_2=5.0,
                pi_2=0.65, sigma=6.8, gamma_s1=0.15, gamma_1=0.1, gamma_2=0.1, gamma_S=0.1, gamma_H=0.015,
                beta=1.5, vartheta=1.0, tau=0.18, u_min=0.0, u_max=20.0, x0_1=3.10, x0_2=5.05, xhat0_1=2.10,
                xhat0_2=2.65),
    t_end=40.0, dt=2e-3, transient=10.0,
    description="Example 2, eqs. (100)-(102): two CSTRs in series, y_r = 1.15 mol/L, tau = 0.18 min, "
                "u in [0, 20] (spec §11.2)",
)


def chain_example(order: int) -> ExampleSpec:
    """The order-n benchmark family (n = 2..5), :class:`~torch_adaptive.plants.ChainBenchmarkPlant`.

    Observer gains from (s + 6)^n; the W_S grid uses 4 points an axis up to n = 3, 3 for n = 4 and
    2 for n = 5 (4^(n+2) nodes would be 16,384 at n = 5).
    """
    if order not in (2, 3, 4, 5):
        raise ValueError(f"order: the benchmark family has n = 2..5, got {order!r}")
    import math

    gains = {f"k_{i}": float(math.comb(order, i) * 6**i) for i in range(1, order + 1)}  # (s + 6)^n
    per_step = {}
    for i in range(1, order + 1):
        per_step[f"C_{i}"] = 2.0
        per_step[f"gamma_{i}"] = 0.05
        per_step[f"xhat0_{i}"] = 0.0
        per_step[f"x0_{i}"] = 0.2 if i == 1 else 0.0
        if i >= 2:
            per_step[f"pi_{i}"] = 0.05
    params = dict(_COMMON, lo=-2.0, hi=2.0, width=2.0, K=2.0, K_2=2.0, sigma=0.5, gamma_s1=0.05, gamma_S=0.02,
                  gamma_H=0.02, beta=1.0, vartheta=0.5, tau=0.05, u_min=-20.0, u_max=20.0, W_H_0=0.3,
                  nodes_S={2: 4, 3: 4, 4: 3, 5: 2}[order], **gains, **per_step)
    return ExampleSpec(
        name=f"chain{order}", order=order,
        plant=lambda batch, x0, dtype, **kw: ChainBenchmarkPlant(order, batch, x0, dtype, **kw),
        plant_params=dict(ChainBenchmarkPlant.nominal), reference=lambda: SineReference(0.5, 0.5),
        params=params, t_end=10.0, dt=1e-3, transient=2.0,
        description=f"order-{order} benchmark chain (tests and the cost study)",
    )


EXAMPLES: dict[str, ExampleSpec] = {"example1": EXAMPLE1, "example2": EXAMPLE2}


def get_example(name: str | ExampleSpec) -> ExampleSpec:
    """An example by name: ``example1``, ``example2``, ``chain2`` .. ``chain5``.

    Raises:
        TypeError: if ``name`` is neither a string nor an :class:`ExampleSpec`.
        ValueError: for an unknown name.
    """
    if isinstance(name, ExampleSpec):
        return name
    if not isinstance(name, str):
        raise TypeError(f"example: expected a name such as 'example1' (one of {list(EXAMPLES)} or chain2..chain5) "
                        f"or an ExampleSpec, got {name!r} ({type(name).__name__})")
    if name in EXAMPLES:
        return EXAMPLES[name]
    if name.startswith("chain") and name[5:].isdigit():
        return chain_example(int(name[5:]))
    raise ValueError(f"example: unknown example {name!r}; expected one of {list(EXAMPLES)} or chain2..chain5")


def resolve_parameters(example: ExampleSpec, overrides: dict | None = None) -> dict:
    """Defaults of the example updated by ``overrides`` (unknown names raise ValueError)."""
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError(f"overrides: expected a dict of spec name -> value, got {type(overrides).__name__}")
    params = example.defaults()
    for name, value in (overrides or {}).items():
        if name not in params:
            raise ValueError(f"--set {name}: unknown parameter for {example.name}; expected one of {sorted(params)}")
        params[name] = value
    return params


def _check_signs(params: dict, order: int) -> None:
    """Design constants that must be positive (or non-negative), by spec name, before any work."""
    positive = ["K", "K_2", "vartheta", "width"] + [f"pi_{i}" for i in range(2, order + 1)] + [
        f"C_{i}" for i in range(1, order + 1)]  # C_i > 0: the surface gains of (39)
    nonnegative = ["sigma", "sigma_s1", "beta", "gamma_s1", "gamma_S", "gamma_H"] + [
        f"gamma_{i}" for i in range(1, order + 1)]
    for names, ok, expected in ((positive, lambda v: v > 0, "> 0"), (nonnegative, lambda v: v >= 0, ">= 0")):
        for name in names:
            if params.get(name) is None:
                continue
            value = as_numeric(params[name], torch.float64, name, "a number or a (B,) tensor")
            if not bool(ok(value).all()):
                raise ValueError(f"{name}: expected {expected}, got {value.flatten()[:4].tolist()}")


def build_example(example: str | ExampleSpec, variant: str = "proposed", batch: int = 1,
                  overrides: dict | None = None, dtype: torch.dtype = torch.float64) -> ClosedLoop:
    """The closed loop of an example under a variant, for B plants.

    Args:
        example: ``"example1"``, ``"example2"``, ``"chain2"`` .. ``"chain5"`` or an :class:`ExampleSpec`.
        variant: a name of spec §8 (see :data:`~torch_adaptive.variants.VARIANTS`).
        batch: B.
        overrides: spec name -> scalar or (B,) tensor.
        dtype: a floating-point dtype.

    Raises:
        TypeError: naming the argument: an example that is not a name, a batch that is not an integer (a bool,
            a float), a parameter that is not numeric (``K="5"``), a dtype that is not floating.
        ValueError: naming the parameter as the overrides write it: unknown, of the wrong shape, not finite,
            outside its range (e.g. ``C_1 > 0``, ``tau > 0``, ``nodes`` a whole number >= 1, the plant's own).
    """
    batch = check_batch_size(batch)
    check_float_dtype(dtype)
    spec = get_example(example)
    design = design_of(variant)
    params = resolve_parameters(spec, overrides)
    if params.get("sigma_s1") is None:
        params["sigma_s1"] = params["sigma"]  # the W_s1 law's leak follows sigma unless set (spec §12)
    params.update(design.forced)

    def param(name: str) -> Tensor:
        if name not in params:
            raise ValueError(f"{name}: missing parameter for {spec.name}")
        return per_plant(params[name], batch, dtype, name)

    def scalar(name: str) -> float:
        value = as_numeric(params[name], torch.float64, name)  # float64: W0 = 0.08 is not a float32
        if value.numel() != 1:
            raise ValueError(f"{name}: a grid or reference-weight parameter must be one scalar for all plants")
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{name}: expected a finite number, got {float(value)}")
        return float(value)

    n = spec.order
    for name in SCALAR_NAMES:
        scalar(name)  # numeric, one value, finite (u_pre = NaN would fill the delay queue with NaN)
    for name in COUNT_NAMES:
        count = scalar(name)
        if count != int(count) or count < 1:
            raise ValueError(f"{name}: expected a whole number of RBF nodes per axis >= 1, got {params[name]!r}")
    _check_signs(params, n)
    plant_params = {k: param(k) for k in spec.plant_params}
    x0 = torch.stack([param(f"x0_{i}") for i in range(1, n + 1)], dim=1)
    plant = spec.plant(batch, x0, dtype, **plant_params)
    controller = build_controller(design, n, batch, param, scalar, dtype)
    delay = ConstantDelay(param("tau"), batch, dtype)
    return ClosedLoop(plant, controller, spec.reference(), delay, history=scalar("u_pre"))
