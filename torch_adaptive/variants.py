"""Variants (spec §8) as designs: each is the proposed design with one part swapped.

A :class:`Design` names the parts; :data:`VARIANTS` maps the normative variant names to designs;
:func:`build_controller` assembles the modules of a design from a parameter table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from .actuator import Saturation
from .compensators import AuxiliarySystem, IntegralDelayCompensator, NoAuxiliarySystem, NoDelayCompensation
from .controller import ObserverDSCController
from .filters import ExactDerivative, FirstOrderFilter
from .gains import NussbaumLastStepGain, RegularizedInverseGain
from .multi_nussbaum import MultiNussbaumController
from .nussbaum import nussbaum_function
from .observer import NNObserver
from .rbf import GridRBF


@dataclass(frozen=True)
class Design:
    """The parts of a controller (defaults: the ``proposed`` scheme, spec §4-§6).

    Attributes:
        structure: ``"observer"`` (the paper) or ``"multi_nussbaum"`` (the comparator §8(c)).
        dsc_filter: ``"first_order"`` (27) or ``"exact"`` (no_dsc).
        last_step: ``"inverse"`` (71) or ``"nussbaum"`` (nussbaum_last_step).
        delay_comp: ``"integral"`` or ``"none"`` (no_delay_comp).
        residual: ``"network"`` (W_S, (66)) or ``"exact"`` (exact_hdot).
        ch_form: ``"adapted"`` ((64)) or ``"literal"`` (CH_hatI, (91)).
        sat_aux: ``"lambda"`` (63), ``"no_feedback"`` (no_sat_comp) or ``"none"`` (no_lambda).
        nussbaum: ``"z2cos"``, ``"z2sin"`` (N_z2sin) or ``"expcos"`` (N_expcos).
        cross_term: ``"z1"`` or ``"z1sq_z2"`` (cross_z1sq).
        forced: parameters the variant fixes whatever the user sets (no_sigma: sigma = 0).
        outer: ``"paper"`` (step 1 as (39)-(40)) or ``"delay_robust"`` (the delay-robust step 1 of
            :mod:`torch_adaptive.delay_robust`, docs/delay_robust_design.md).
        freeze: the conditional Nussbaum tuning rule of the delay-robust step 1 (``"none"``, ``"saturated"``,
            ``"saturated_decreasing"``); only with ``outer="delay_robust"``.
        extras: defaults of the parameters a new part reads that the example tables do not hold (rho, rho_r,
            c_0, kappa); a scalar or a (B,) tensor each. A parameter of that name in the example's table
            (or its overrides) takes precedence.
    """

    structure: str = "observer"
    dsc_filter: str = "first_order"
    last_step: str = "inverse"
    delay_comp: str = "integral"
    residual: str = "network"
    ch_form: str = "adapted"
    sat_aux: str = "lambda"
    nussbaum: str = "z2cos"
    cross_term: str = "z1"
    forced: dict = field(default_factory=dict)
    orders: tuple[int, ...] | None = None  # orders the variant is defined for (None: any n >= 2)
    outer: str = "paper"
    freeze: str = "none"
    extras: dict = field(default_factory=dict)


PROPOSED = Design()

VARIANTS: dict[str, Design] = {
    "proposed": PROPOSED,  # (a)
    "no_dsc": replace(PROPOSED, dsc_filter="exact"),  # (b)
    "multi_nussbaum": replace(PROPOSED, structure="multi_nussbaum"),  # (c)
    "nussbaum_last_step": replace(PROPOSED, last_step="nussbaum"),  # (c2)
    "no_delay_comp": replace(PROPOSED, delay_comp="none"),  # (d)
    "no_sat_comp": replace(PROPOSED, sat_aux="no_feedback"),  # (e)
    "no_lambda": replace(PROPOSED, sat_aux="none"),  # (e2)
    "N_z2sin": replace(PROPOSED, nussbaum="z2sin"),  # (f1)
    "N_expcos": replace(PROPOSED, nussbaum="expcos"),  # (f2)
    "no_sigma": replace(PROPOSED, forced={"sigma": 0.0, "sigma_s1": 0.0}),  # (f3): sigma = 0 in every law
    "cross_z1sq": replace(PROPOSED, cross_term="z1sq_z2", orders=(2,)),  # (f4)
    "exact_hdot": replace(PROPOSED, residual="exact"),  # (f5)
    "CH_hatI": replace(PROPOSED, ch_form="literal"),  # (f6)
}

# Designs beyond the paper's list (spec §8 stays the normative VARIANTS list): docs/delay_robust_design.md.
# delay_robust: preview + output lead + outer gain C_1 (c_0 = 0) bounded by kappa/tau + conditional tuning
DELAY_ROBUST = replace(PROPOSED, outer="delay_robust", freeze="saturated_decreasing", orders=(2,),
                       extras=dict(rho=1.0, rho_r=1.0, c_0=0.0, kappa=1.0))
EXTENSIONS: dict[str, Design] = {
    "delay_robust": DELAY_ROBUST,
    "delay_robust_hold": replace(DELAY_ROBUST, freeze="saturated"),  # zeta held whenever u != v
}
DESIGNS: dict[str, Design] = {**VARIANTS, **EXTENSIONS}  # every registered design, by name

ROW_LABELS = {"proposed": "a", "no_dsc": "b", "multi_nussbaum": "c", "nussbaum_last_step": "c2",
              "no_delay_comp": "d", "no_sat_comp": "e", "no_lambda": "e2", "N_z2sin": "f1", "N_expcos": "f2",
              "no_sigma": "f3", "cross_z1sq": "f4", "exact_hdot": "f5", "CH_hatI": "f6"}
EXTENSION_LABELS = {"delay_robust": "g", "delay_robust_hold": "g2"}


def design_of(variant: str | Design) -> Design:
    """The design of a variant name (spec §8) or of a registered extension (:data:`EXTENSIONS`)."""
    if isinstance(variant, Design):
        return variant
    try:
        return DESIGNS[variant]
    except KeyError:
        raise ValueError(f"variant: unknown variant {variant!r}; expected one of {list(DESIGNS)}") from None


def build_controller(design: Design, order: int, batch: int, param: Callable[[str], Tensor],
                     scalar: Callable[[str], float], dtype: torch.dtype = torch.float64):
    """Assemble the controller of ``design`` for order n from a parameter table.

    Args:
        param: spec name -> (B,) tensor (e.g. ``param("C_1")``).
        scalar: spec name -> float, for the grid and the weight values shared by all plants.
    """
    n = order
    if design.orders is not None and n not in design.orders:
        raise ValueError(f"variant: defined for n in {design.orders} only, got n = {n}")

    def vector(prefix: str, first: int) -> Tensor:
        return torch.stack([param(f"{prefix}_{i}") for i in range(first, n + 1)], dim=1)

    nussbaum = nussbaum_function(design.nussbaum)
    grid = dict(lo=scalar("lo"), hi=scalar("hi"), width=scalar("width"))
    q = int(scalar("nodes"))
    saturation = Saturation(param("u_min"), param("u_max"), batch, dtype)
    dsc_filter = FirstOrderFilter(n, batch, vector("pi", 2), dtype) if design.dsc_filter == "first_order" \
        else ExactDerivative()
    step1_regressor = GridRBF(1, nodes_per_dim=q, dtype=dtype, **grid)
    if design.structure == "multi_nussbaum":
        if design.dsc_filter != "first_order":
            raise ValueError("multi_nussbaum: only the first-order DSC filter is defined (§8(c))")
        rates = torch.stack([param("K")] + [param("K_2")] * (n - 1), dim=1)  # K_1 = K, K_i = K_2
        adapt = torch.stack([param("gamma_s1")] + [param(f"gamma_{i}") for i in range(2, n + 1)], dim=1)
        return MultiNussbaumController(n, batch, step1_regressor, nodes_per_dim=q, dsc_filter=dsc_filter,
                                       nussbaum=nussbaum, saturation=saturation, surface_gain=vector("C", 1),
                                       nussbaum_rates=rates, leak=param("sigma"), adapt_gain=adapt,
                                       w_step1_init=param("W_s1_0"), w_init=param("W_f_0"),
                                       weights_ref=scalar("W0"), **grid)
    if design.structure != "observer":
        raise ValueError(f"structure: expected 'observer' or 'multi_nussbaum', got {design.structure!r}")
    x_hat0 = torch.stack([param(f"xhat0_{i}") for i in range(1, n + 1)], dim=1)
    observer = NNObserver(n, batch, vector("k", 1), x_hat0, nodes_per_dim=q, w1_init=param("W_1_0"),
                          wf_init=param("W_f_0"), wh_init=param("W_H_0"), weights_ref=scalar("W0"), dtype=dtype,
                          **grid)
    if design.last_step == "inverse":
        last_step = RegularizedInverseGain(param("vartheta"), param("beta"))
    elif design.last_step == "nussbaum":
        last_step = NussbaumLastStepGain(nussbaum, param("K_2"), param("beta"), batch)
    else:
        raise ValueError(f"last_step: expected 'inverse' or 'nussbaum', got {design.last_step!r}")
    if design.delay_comp == "integral":
        delay_comp = IntegralDelayCompensator(n, batch, nodes_per_dim=int(scalar("nodes_S")),
                                              adapt_gain=param("gamma_S"), leak=param("sigma"),
                                              weights_ref=scalar("W0"), weights_init=param("W_S_0"),
                                              residual=design.residual, ch_form=design.ch_form, dtype=dtype, **grid)
    elif design.delay_comp == "none":
        delay_comp = NoDelayCompensation(batch, dtype)
    else:
        raise ValueError(f"delay_comp: expected 'integral' or 'none', got {design.delay_comp!r}")
    if design.sat_aux == "none":
        sat_aux = NoAuxiliarySystem()
    else:
        sat_aux = AuxiliarySystem(batch, saturation_feedback=design.sat_aux == "lambda", dtype=dtype)
    common = (n, batch, observer, step1_regressor, dsc_filter, last_step, delay_comp, sat_aux, nussbaum, saturation)
    if design.outer == "delay_robust":
        return _delay_robust_controller(design, common, param, vector, scalar("W0"), batch, dtype)
    if design.outer != "paper":
        raise ValueError(f"outer: expected 'paper' or 'delay_robust', got {design.outer!r}")
    return ObserverDSCController(
        n, batch, observer, step1_regressor, dsc_filter, last_step, delay_comp, sat_aux, nussbaum, saturation,
        surface_gain=vector("C", 1), nussbaum_rate=param("K"), leak=param("sigma"), adapt_gain=vector("gamma", 1),
        adapt_gain_step1=param("gamma_s1"), adapt_gain_input=param("gamma_H"), w_step1_init=param("W_s1_0"),
        weights_ref=scalar("W0"), zeta0=param("zeta0"), cross_term=design.cross_term,
        leak_step1=param("sigma_s1"),
    )


def _controller_kwargs(param: Callable[[str], Tensor], scalar_w0: float, vector, design: Design) -> dict:
    return dict(surface_gain=vector("C", 1), nussbaum_rate=param("K"), leak=param("sigma"),
                adapt_gain=vector("gamma", 1), adapt_gain_step1=param("gamma_s1"), adapt_gain_input=param("gamma_H"),
                w_step1_init=param("W_s1_0"), weights_ref=scalar_w0, zeta0=param("zeta0"),
                cross_term=design.cross_term, leak_step1=param("sigma_s1"))


def _delay_robust_controller(design: Design, common: tuple, param, vector, weights_ref: float, batch: int,
                             dtype: torch.dtype):
    """The controller of an ``outer="delay_robust"`` design (docs/delay_robust_design.md)."""
    from .delay import per_plant
    from .delay_robust import DelayRobustController

    def extra(name: str) -> Tensor:
        try:
            return param(name)  # the example's table, when it holds the name
        except ValueError:
            if name not in design.extras:
                raise ValueError(f"{name}: missing parameter of the delay-robust step 1") from None
            return per_plant(design.extras[name], batch, dtype, name)

    return DelayRobustController(
        *common, **_controller_kwargs(param, weights_ref, vector, design), delay=param("tau"), prediction=extra("rho"),
        preview=extra("rho_r"), gain_offset=extra("c_0"), gain_bound=extra("kappa"), freeze=design.freeze)
