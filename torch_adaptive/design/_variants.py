"""Variants (spec §8) as designs: each is the proposed design with one part swapped.

A :class:`Part` is one replaceable piece of a controller: it builds its module from the typed parameters
(:class:`~torch_adaptive.design._parameters.Parameters`) and declares what it reads (spec names), the states it
adds, the signals it provides, and whether it can be compiled and run beside others in threads. A
:class:`Design` holds its parts, one a role (:data:`ROLES`); what a design reads, integrates and reports
is the union over its parts, so nothing else keeps a second list (the design search's parameters,
:func:`~torch_adaptive.studies._tuning.design_parameters`; the metrics a design has no signal for,
:func:`~torch_adaptive.studies._summary.not_applicable`). :data:`VARIANTS` maps the normative variant names
to designs; :func:`build_controller` assembles a design's modules.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from functools import partial
from types import MappingProxyType

import torch
from torch import Tensor

from ..base._checks import per_plant
from ..control._actuator import Saturation
from ..control._compensators import (
    AdaptedInputGainTerm,
    AuxiliarySystem,
    ExactResidual,
    IntegralDelayCompensator,
    LiteralInputGainTerm,
    NetworkResidual,
    NoAuxiliarySystem,
    NoDelayCompensation,
    OpenLoopAuxiliarySystem,
)
from ..control._controller import ObserverDSCController, SquaredSurfaceCrossTerm, SurfaceCrossTerm
from ..control._filters import ExactDerivative, FirstOrderFilter
from ..control._gains import NussbaumLastStepGain, RegularizedInverseGain
from ..control._multi_nussbaum import MultiNussbaumController
from ..control._nussbaum import NUSSBAUM_FUNCTIONS
from ..control._observer import NNObserver
from ..control._rbf import GridRBF
from ._parameters import Parameters


class FrozenMapping(Mapping):
    """A read-only mapping that is hashable, comparable (with any mapping) and picklable: a design's
    ``forced`` parameters (a ``MappingProxyType`` cannot be hashed or pickled)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping | None = None) -> None:
        self._items = dict(items or {})

    def __getitem__(self, key):
        return self._items[key]

    def __iter__(self) -> Iterator:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._items.items())))

    def __eq__(self, other) -> bool:
        return isinstance(other, Mapping) and dict(self._items) == dict(other)

    def __reduce__(self):
        return FrozenMapping, (self._items,)

    def __repr__(self) -> str:
        return repr(self._items)


class BuildContext:
    """What a part's ``build`` sees: the design, the validated parameters, n, B, dtype, and the other parts'
    modules (built once each, on first use: :meth:`part`)."""

    def __init__(self, design: Design, params: Parameters, batch: int, dtype: torch.dtype) -> None:
        self.design, self.params, self.order, self.batch, self.dtype = design, params, params.order, batch, dtype
        self._built: dict[str, object] = {}

    def part(self, role: str):
        """The module of the design's part ``role`` (built on first use)."""
        if role not in self._built:
            part = getattr(self.design, role)
            if part is None:
                raise ValueError(f"{role}: the design has no such part")
            self._built[role] = part.build(self)
        return self._built[role]

    def per_plant(self, value, name: str) -> Tensor:
        """A parameter as a (B,) tensor of the run's dtype (``name``: its spec name, for messages)."""
        return per_plant(value, self.batch, self.dtype, name)

    def per_step(self, values: tuple, prefix: str, first: int) -> Tensor:
        """A family (C_1..C_n, pi_2..pi_n) as a (B, n - first + 1) tensor."""
        return torch.stack([self.per_plant(v, f"{prefix}_{first + k}") for k, v in enumerate(values)], dim=1)

    def grid(self) -> dict:
        net = self.params.networks
        return dict(lo=float(net.lo), hi=float(net.hi), width=float(net.width))


@dataclass(frozen=True)
class Part:
    """One replaceable part of a controller design (spec §8).

    Attributes:
        role: the slot it fills (:data:`ROLES`). name: its name within the role (``"first_order"``).
        build: BuildContext -> the part's module (None: the part has no module of its own; its role's owner
            reads the name).
        reads: the spec names whose value changes what this part does (``"C_{i}"``: every step,
            ``"gamma_{i>=2}"``: steps 2..n).
        states: the integrated states it adds. signals: the signals it provides (``x_hat``, ``lambda``,
            ``zeta2``; the metrics of a missing signal are "not applicable", spec §9).
        compilable: whether torch.compile can trace it. thread_safe: whether two runs may use it in one
            process at once (forward-mode AD cannot).
        orders: the orders n it is defined for (None: any n >= 2).
        about: one line: what the part is, with its equation.
    """

    role: str
    name: str
    build: Callable[[BuildContext], object] | None = field(default=None, repr=False, compare=False)
    reads: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    signals: tuple[str, ...] = ()
    compilable: bool = True
    thread_safe: bool = True
    orders: tuple[int, ...] | None = None
    about: str = ""

    def read_names(self, order: int) -> tuple[str, ...]:
        """:attr:`reads` expanded for order n (``C_{i}`` -> C_1..C_n, ``gamma_{i>=2}`` -> gamma_2..gamma_n)."""
        return _expand(self.reads, order)


def _expand(patterns: tuple[str, ...], order: int) -> tuple[str, ...]:
    """Names with a step pattern, ``{i}`` (1..n) or ``{i>=k}`` (k..n), expanded for order n."""
    out: list[str] = []
    for pattern in patterns:
        if "{i" not in pattern:
            out.append(pattern)
            continue
        stem, _, rest = pattern.partition("{i")
        bound, _, suffix = rest.partition("}")
        first = int(bound[2:]) if bound.startswith(">=") else 1
        out.extend(f"{stem}{i}{suffix}" for i in range(first, order + 1))
    return tuple(out)


# ------------------------------------------------------------------------------------------------ builders
def _nussbaum_of(name: str, ctx: BuildContext):
    return NUSSBAUM_FUNCTIONS[name]


def _nussbaum(name: str) -> Callable[[BuildContext], object]:
    """The builder of the Nussbaum function ``name`` (a partial of a module-level function: picklable)."""
    return partial(_nussbaum_of, name)


def _exact_derivative(ctx: BuildContext):
    return ExactDerivative()


def _no_delay_compensation(ctx: BuildContext):
    return NoDelayCompensation(ctx.batch, ctx.dtype)


def _exact_residual(ctx: BuildContext):
    return ExactResidual(ctx.order)


def _adapted_input_gain_term(ctx: BuildContext):
    return AdaptedInputGainTerm()


def _literal_input_gain_term(ctx: BuildContext):
    return LiteralInputGainTerm()


def _auxiliary_system(ctx: BuildContext):
    return AuxiliarySystem(ctx.batch, ctx.dtype)


def _open_loop_auxiliary_system(ctx: BuildContext):
    return OpenLoopAuxiliarySystem(ctx.batch, ctx.dtype)


def _no_auxiliary_system(ctx: BuildContext):
    return NoAuxiliarySystem()


def _surface_cross_term(ctx: BuildContext):
    return SurfaceCrossTerm()


def _squared_surface_cross_term(ctx: BuildContext):
    return SquaredSurfaceCrossTerm()


def _first_order_filter(ctx: BuildContext):
    return FirstOrderFilter(ctx.order, ctx.batch, ctx.per_step(ctx.params.gains.filter_time, "pi", 2), ctx.dtype)


def _nn_observer(ctx: BuildContext):
    p, n = ctx.params, ctx.order
    obs = p.observer
    x_hat0 = torch.stack([ctx.per_plant(v, f"xhat0_{i + 1}") for i, v in enumerate(obs.initial_estimate)], dim=1)
    return NNObserver(n, ctx.batch, ctx.per_step(obs.gains, "k", 1), x_hat0, nodes_per_dim=int(p.networks.nodes),
                      w1_init=ctx.per_plant(obs.w1_init, "W_1_0"), wf_init=ctx.per_plant(obs.wf_init, "W_f_0"),
                      wh_init=ctx.per_plant(obs.wh_init, "W_H_0"), weights_ref=float(p.networks.weights_ref),
                      dtype=ctx.dtype, **ctx.grid())


def _inverse_gain(ctx: BuildContext):
    g = ctx.params.gains
    return RegularizedInverseGain(ctx.per_plant(g.singular_eps, "vartheta"),
                                  ctx.per_plant(ctx.params.compensators.sat_aux_decay, "beta"))


def _nussbaum_last_step(ctx: BuildContext):
    return NussbaumLastStepGain(ctx.part("nussbaum"), ctx.per_plant(ctx.params.gains.nussbaum_rate_2, "K_2"),
                                ctx.per_plant(ctx.params.compensators.sat_aux_decay, "beta"), ctx.batch)


def _network_residual(ctx: BuildContext):
    p = ctx.params
    return NetworkResidual(ctx.order, ctx.batch, nodes_per_dim=int(p.networks.nodes_input),
                           adapt_gain=ctx.per_plant(p.compensators.adapt_delay, "gamma_S"),
                           leak=ctx.per_plant(p.gains.leak, "sigma"), weights_ref=float(p.networks.weights_ref),
                           weights_init=ctx.per_plant(p.compensators.w_delay_init, "W_S_0"), dtype=ctx.dtype,
                           **ctx.grid())


def _integral_compensator(ctx: BuildContext):
    return IntegralDelayCompensator(ctx.order, ctx.batch, residual=ctx.part("residual"),
                                    ch_term=ctx.part("ch_form"), dtype=ctx.dtype)


def _controller_arguments(ctx: BuildContext) -> dict:
    """The arguments of :class:`ObserverDSCController` (and the delay-robust one) that its parts do not hold."""
    p, g = ctx.params, ctx.params.gains
    return dict(surface_gain=ctx.per_step(g.surface, "C", 1), nussbaum_rate=ctx.per_plant(g.nussbaum_rate, "K"),
                leak=ctx.per_plant(g.leak, "sigma"), adapt_gain=ctx.per_step(g.adapt, "gamma", 1),
                adapt_gain_step1=ctx.per_plant(g.adapt_step1, "gamma_s1"),
                adapt_gain_input=ctx.per_plant(g.adapt_input, "gamma_H"),
                w_step1_init=ctx.per_plant(g.w_step1_init, "W_s1_0"), weights_ref=float(p.networks.weights_ref),
                zeta0=ctx.per_plant(g.zeta0, "zeta0"), cross_term=ctx.part("cross_term"),
                leak_step1=ctx.per_plant(g.leak_of_step1, "sigma_s1"))


def _observer_parts(ctx: BuildContext) -> tuple:
    """The positional parts of :class:`ObserverDSCController`, in its order."""
    return (ctx.order, ctx.batch, ctx.part("observer"), _step1_regressor(ctx), ctx.part("dsc_filter"),
            ctx.part("last_step"), ctx.part("delay_comp"), ctx.part("sat_aux"), ctx.part("nussbaum"),
            _saturation(ctx))


def _paper_outer(ctx: BuildContext):
    return ObserverDSCController(*_observer_parts(ctx), **_controller_arguments(ctx))


def _delay_robust_outer(ctx: BuildContext):
    from ..control._delay_robust import DelayRobustController

    p = ctx.params
    dr = p.delay_robust
    return DelayRobustController(
        *_observer_parts(ctx), **_controller_arguments(ctx), delay=ctx.per_plant(p.actuator.delay, "tau"),
        prediction=ctx.per_plant(dr.prediction, "rho"), preview=ctx.per_plant(dr.preview, "rho_r"),
        gain_offset=ctx.per_plant(dr.gain_offset, "c_0"), gain_bound=ctx.per_plant(dr.gain_bound, "kappa"),
        freeze=ctx.design.freeze.name)


def _step1_regressor(ctx: BuildContext) -> GridRBF:
    return GridRBF(1, nodes_per_dim=int(ctx.params.networks.nodes), dtype=ctx.dtype, **ctx.grid())  # S_s1 on [y]


def _saturation(ctx: BuildContext) -> Saturation:
    a = ctx.params.actuator
    if "saturation" not in ctx._built:
        ctx._built["saturation"] = Saturation(ctx.per_plant(a.u_min, "u_min"), ctx.per_plant(a.u_max, "u_max"),
                                              ctx.batch, ctx.dtype)
    return ctx._built["saturation"]


def _multi_nussbaum(ctx: BuildContext):
    p, g, n = ctx.params, ctx.params.gains, ctx.order
    if ctx.design.dsc_filter.name != "first_order":
        raise ValueError("multi_nussbaum: only the first-order DSC filter is defined (§8(c))")
    rates = torch.stack([ctx.per_plant(g.nussbaum_rate, "K")] + [ctx.per_plant(g.nussbaum_rate_2, "K_2")] * (n - 1),
                        dim=1)  # K_1 = K, K_i = K_2
    adapt = torch.stack([ctx.per_plant(g.adapt_step1, "gamma_s1")] + [
        ctx.per_plant(g.adapt[i - 1], f"gamma_{i}") for i in range(2, n + 1)], dim=1)
    return MultiNussbaumController(n, ctx.batch, _step1_regressor(ctx), nodes_per_dim=int(p.networks.nodes),
                                   dsc_filter=ctx.part("dsc_filter"), nussbaum=ctx.part("nussbaum"),
                                   saturation=_saturation(ctx), surface_gain=ctx.per_step(g.surface, "C", 1),
                                   nussbaum_rates=rates, leak=ctx.per_plant(g.leak, "sigma"), adapt_gain=adapt,
                                   w_step1_init=ctx.per_plant(g.w_step1_init, "W_s1_0"),
                                   w_init=ctx.per_plant(p.observer.wf_init, "W_f_0"),
                                   weights_ref=float(p.networks.weights_ref), **ctx.grid())


def _observer_structure(ctx: BuildContext):
    return ctx.part("outer")


# ------------------------------------------------------------------------------------------------ the parts
GRID = ("lo", "hi", "width", "nodes", "W0")
CORE_SIGNALS = ("v", "u", "z1", "zn", "zeta", "nussbaum", "M")
#: role -> name -> part. A design holds one part a role (None where its structure has no such slot).
PARTS: dict[str, dict[str, Part]] = {}


def _register(*parts: Part) -> None:
    for part in parts:
        PARTS.setdefault(part.role, {})[part.name] = part


_register(
    Part("structure", "observer", _observer_structure, states=("zeta", "w_step1"),
         reads=("K", "C_{i}", "sigma", "sigma_s1", "gamma_s1", "gamma_{i}", "gamma_H", "zeta0", "W_s1_0", *GRID),
         signals=CORE_SIGNALS, about="observer-based DSC with one Nussbaum gain, (26)-(74)"),
    Part("structure", "multi_nussbaum", _multi_nussbaum, states=("zetas", "w_step1", "w_sf_{i>=2}"),
         reads=("K", "K_2", "C_{i}", "sigma", "gamma_s1", "gamma_{i>=2}", "W_s1_0", "W_f_0", *GRID),
         signals=(*CORE_SIGNALS, "zeta2", "nussbaum2"), about="state feedback, a Nussbaum gain a step, §8(c)"),
    Part("observer", "nn_observer", _nn_observer, states=("x_hat", "w_obs_{i}", "w_input_gain"),
         reads=("k_{i}", "xhat0_{i}", "W_1_0", "W_f_0", "W_H_0", *GRID), signals=("x_hat", "h_hat"),
         about="the NN observer (16)"),
    Part("dsc_filter", "first_order", _first_order_filter, reads=("pi_{i>=2}",), states=("filtered_ctrl",),
         about="first-order filters (27)"),
    Part("dsc_filter", "exact", _exact_derivative, compilable=False, thread_safe=False,
         about="exact derivatives of the virtual controls by forward-mode AD (no_dsc, §8(b))"),
    Part("last_step", "inverse", _inverse_gain, reads=("vartheta",), about="regularised inverse of Hhat (71)"),
    Part("last_step", "nussbaum", _nussbaum_last_step, reads=("K_2",), states=("zeta_last",),
         signals=("zeta2", "nussbaum2"), about="a second Nussbaum gain in the last step, §8(c2)"),
    Part("delay_comp", "integral", _integral_compensator, states=("delay_integral",), signals=("I",),
         about="the integral compensator I (26), (64), (66)"),
    Part("delay_comp", "none", _no_delay_compensation, states=("delay_integral",),
         signals=("I",), about="no delay compensation (§8(d))"),
    Part("residual", "network", _network_residual, reads=("gamma_S", "W_S_0", "sigma", "nodes_S"),
         states=("w_delay_comp",), about="W_S on psi (66), (74)"),
    Part("residual", "exact", _exact_residual, about="W_H^T Sdot_H I exactly (exact_hdot)"),
    Part("ch_form", "adapted", _adapted_input_gain_term, about="(Wdot_H^T S_H) I in C_H (64)"),
    Part("ch_form", "literal", _literal_input_gain_term, about="Hhat I in C_H (91) (CH_hatI)"),
    Part("sat_aux", "lambda", _auxiliary_system, reads=("beta",),
         states=("sat_aux",), signals=("lambda",), about="the auxiliary system (63)"),
    Part("sat_aux", "no_feedback", _open_loop_auxiliary_system, reads=("beta",),
         states=("sat_aux",), signals=("lambda",), about="(63) without Hhat (u - v) (no_sat_comp)"),
    Part("sat_aux", "none", _no_auxiliary_system, about="no lambda system (no_lambda, §8(e2))"),
    *(Part("nussbaum", name, _nussbaum(name), about=f"N(zeta) = {name}") for name in NUSSBAUM_FUNCTIONS),
    Part("cross_term", "z1", _surface_cross_term, about="c_prev = z_1 (91)"),
    Part("cross_term", "z1sq_z2", _squared_surface_cross_term, orders=(2,),
         about="c_prev = z_1^2 z_2 (R9, cross_z1sq)"),
    Part("outer", "paper", _paper_outer, about="step 1 as (39)-(40)"),
    Part("outer", "delay_robust", _delay_robust_outer, reads=("rho", "rho_r", "c_0", "kappa", "tau"), orders=(2,),
         about="the delay-robust step 1 (docs/delay_robust_design.md)"),
    *(Part("freeze", name, about=f"Nussbaum tuning rule {name!r} of the delay-robust step 1")
      for name in ("none", "saturated", "saturated_decreasing")),
)

#: The roles, in the order a design lists them; the ones only the observer structure has.
ROLES = ("structure", "observer", "dsc_filter", "last_step", "delay_comp", "residual", "ch_form", "sat_aux",
         "nussbaum", "cross_term", "outer", "freeze")
OBSERVER_ROLES = ("observer", "last_step", "delay_comp", "sat_aux", "cross_term", "outer", "freeze")
INTEGRAL_ROLES = ("residual", "ch_form")  # the parts of the integral compensator


def part(role: str, name) -> Part:
    """The registered part ``name`` of ``role`` (a :class:`Part` is returned as it is)."""
    if isinstance(name, Part):
        if name.role != role:
            raise ValueError(f"{role}: got the part {name.name!r} of role {name.role!r}")
        return name
    try:
        return PARTS[role][name]
    except KeyError:
        raise ValueError(f"{role}: unknown part {name!r}; expected one of {list(PARTS.get(role, {}))}") from None


_DEFAULT_PARTS = dict(structure="observer", observer="nn_observer", dsc_filter="first_order", last_step="inverse",
                      delay_comp="integral", residual="network", ch_form="adapted", sat_aux="lambda",
                      nussbaum="z2cos", cross_term="z1", outer="paper", freeze="none")


@dataclass(frozen=True)
class Design:
    """The parts of a controller (defaults: the ``proposed`` scheme, spec §4-§6), one a role.

    Each field takes a :class:`Part` or the name of a registered one (``Design(residual="exact")``); a
    role its structure does not have is None (``multi_nussbaum`` has no observer, last step, compensators).

    Attributes:
        structure: ``"observer"`` (the paper) or ``"multi_nussbaum"`` (the comparator §8(c)).
        observer: ``"nn_observer"`` (16).
        dsc_filter: ``"first_order"`` (27) or ``"exact"`` (no_dsc).
        last_step: ``"inverse"`` (71) or ``"nussbaum"`` (nussbaum_last_step).
        delay_comp: ``"integral"`` or ``"none"`` (no_delay_comp).
        residual: ``"network"`` (W_S, (66)) or ``"exact"`` (exact_hdot); with ``delay_comp="integral"``.
        ch_form: ``"adapted"`` ((64)) or ``"literal"`` (CH_hatI, (91)); with ``delay_comp="integral"``.
        sat_aux: ``"lambda"`` (63), ``"no_feedback"`` (no_sat_comp) or ``"none"`` (no_lambda).
        nussbaum: ``"z2cos"``, ``"z2sin"`` (N_z2sin) or ``"expcos"`` (N_expcos).
        cross_term: ``"z1"`` or ``"z1sq_z2"`` (cross_z1sq).
        outer: ``"paper"`` (step 1 as (39)-(40)) or ``"delay_robust"`` (docs/delay_robust_design.md).
        freeze: the Nussbaum tuning rule of the delay-robust step 1 (``"none"``, ``"saturated"``,
            ``"saturated_decreasing"``); only with ``outer="delay_robust"``.
        forced: parameters the variant fixes whatever the user sets (no_sigma: sigma = 0).
        orders: orders the design is defined for (None: those its parts allow).
        name: the name tables and folders use (``"proposed"``; "" for an unnamed design: its registry name or
            the ``MODULE:ATTR`` attribute it was loaded from is used). Not part of equality: two designs with
            the same parts are the same controller. ``dataclasses.replace`` keeps it; :meth:`with_part`
            names the result.

    A design is frozen, hashable, comparable and picklable (its parts' builders are module-level functions),
    so it travels to a process pool or a Dask worker as it is.
    """

    structure: Part | str = "observer"
    observer: Part | str | None = "nn_observer"
    dsc_filter: Part | str = "first_order"
    last_step: Part | str | None = "inverse"
    delay_comp: Part | str | None = "integral"
    residual: Part | str | None = "network"
    ch_form: Part | str | None = "adapted"
    sat_aux: Part | str | None = "lambda"
    nussbaum: Part | str = "z2cos"
    cross_term: Part | str | None = "z1"
    outer: Part | str | None = "paper"
    freeze: Part | str | None = "none"
    forced: Mapping = field(default_factory=dict)
    orders: tuple[int, ...] | None = None
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        def name_of(value) -> str | None:
            return value.name if isinstance(value, Part) else value

        structure = name_of(self.structure) or _DEFAULT_PARTS["structure"]
        multi = structure == "multi_nussbaum"
        integral = (name_of(self.delay_comp) or _DEFAULT_PARTS["delay_comp"]) == "integral"
        for role in ROLES:
            value = getattr(self, role)
            absent = (multi and role in OBSERVER_ROLES) or (role in INTEGRAL_ROLES and (multi or not integral))
            if absent:
                if value is not None and name_of(value) != _DEFAULT_PARTS[role]:
                    owner = "multi_nussbaum" if multi else f"delay_comp={name_of(self.delay_comp)!r}"
                    raise ValueError(f"{role}: the design with {owner} has no {role} part, got "
                                     f"{name_of(value)!r}")
                object.__setattr__(self, role, None)
                continue
            if value is None:
                value = _DEFAULT_PARTS[role]  # a role this structure has: its default part
            object.__setattr__(self, role, part(role, value))
        if self.freeze is not None and self.freeze.name != "none" and self.outer.name != "delay_robust":
            raise ValueError("freeze: a Nussbaum tuning rule needs outer='delay_robust'")
        object.__setattr__(self, "forced", FrozenMapping(self.forced))
        if not isinstance(self.name, str):
            raise TypeError(f"name: expected a string, got {self.name!r} ({type(self.name).__name__})")

    def with_part(self, role: str, part: Part | str, name: str | None = None) -> Design:
        """This design with the part of ``role`` swapped for ``part`` (a :class:`Part` or a registered name),
        named ``name`` (default: ``"<this name>+<role>=<part name>"``)."""
        if role not in ROLES:
            raise ValueError(f"role: unknown role {role!r}; expected one of {list(ROLES)}")
        part_name = part.name if isinstance(part, Part) else part
        if name is None:
            name = f"{self.name or 'design'}+{role}={part_name}"
        return replace(self, **{role: part}, name=name)

    @property
    def parts(self) -> tuple[Part, ...]:
        """The design's parts, in :data:`ROLES` order."""
        return tuple(p for p in (getattr(self, role) for role in ROLES) if p is not None)

    def reads(self, order: int) -> tuple[str, ...]:
        """The spec names the design's control laws read for order n (forced ones left out)."""
        names = dict.fromkeys(name for p in self.parts for name in p.read_names(order))
        return tuple(name for name in names if name not in self.forced)

    @property
    def signals(self) -> frozenset[str]:
        return frozenset(s for p in self.parts for s in p.signals)

    def states(self, order: int) -> tuple[str, ...]:
        """The integrated states the parts add, for order n (``w_obs_{i}`` -> w_obs_1..w_obs_n)."""
        return tuple(dict.fromkeys(s for p in self.parts for s in _expand(p.states, order)))

    @property
    def compilable(self) -> bool:
        return all(p.compilable for p in self.parts)

    @property
    def thread_safe(self) -> bool:
        return all(p.thread_safe for p in self.parts)

    @property
    def extras(self) -> Mapping:
        """The library's defaults of the parameters the parts read that an example's table may lack (rho,
        rho_r, c_0, kappa of the delay-robust step 1: :data:`~torch_adaptive.design._parameters.PARAMETERS`)."""
        from ._parameters import REQUIRED, info_of

        out = {}
        for p in self.parts:
            for name in p.read_names(2):
                info = info_of(name)
                if info is not None and info.default is not REQUIRED:
                    out[name] = info.default
        return MappingProxyType(out)

    def defined_for(self, order: int) -> bool:
        allowed = [self.orders] + [p.orders for p in self.parts]
        return all(o is None or order in o for o in allowed)

    def describe(self) -> dict[str, str]:
        """role -> part name (the roles the design has)."""
        return {role: getattr(self, role).name for role in ROLES if getattr(self, role) is not None}


PROPOSED = Design(name="proposed")

VARIANTS: dict[str, Design] = {
    "proposed": PROPOSED,  # (a)
    "no_dsc": replace(PROPOSED, dsc_filter="exact", name="no_dsc"),  # (b)
    "multi_nussbaum": replace(PROPOSED, structure="multi_nussbaum", name="multi_nussbaum"),  # (c)
    "nussbaum_last_step": replace(PROPOSED, last_step="nussbaum", name="nussbaum_last_step"),  # (c2)
    "no_delay_comp": replace(PROPOSED, delay_comp="none", name="no_delay_comp"),  # (d)
    "no_sat_comp": replace(PROPOSED, sat_aux="no_feedback", name="no_sat_comp"),  # (e)
    "no_lambda": replace(PROPOSED, sat_aux="none", name="no_lambda"),  # (e2)
    "N_z2sin": replace(PROPOSED, nussbaum="z2sin", name="N_z2sin"),  # (f1)
    "N_expcos": replace(PROPOSED, nussbaum="expcos", name="N_expcos"),  # (f2)
    # (f3): sigma = 0 in every law
    "no_sigma": replace(PROPOSED, forced={"sigma": 0.0, "sigma_s1": 0.0}, name="no_sigma"),
    "cross_z1sq": replace(PROPOSED, cross_term="z1sq_z2", name="cross_z1sq"),  # (f4), n = 2 (the part's orders)
    "exact_hdot": replace(PROPOSED, residual="exact", name="exact_hdot"),  # (f5)
    "CH_hatI": replace(PROPOSED, ch_form="literal", name="CH_hatI"),  # (f6)
}

# Designs beyond the paper's list (spec §8 stays the normative VARIANTS list): docs/delay_robust_design.md.
# delay_robust: preview + output lead + outer gain C_1 (c_0 = 0) bounded by kappa/tau + conditional tuning
DELAY_ROBUST = replace(PROPOSED, outer="delay_robust", freeze="saturated_decreasing", name="delay_robust")
EXTENSIONS: dict[str, Design] = {
    "delay_robust": DELAY_ROBUST,
    # zeta held whenever u != v
    "delay_robust_hold": replace(DELAY_ROBUST, freeze="saturated", name="delay_robust_hold"),
}
DESIGNS: dict[str, Design] = {**VARIANTS, **EXTENSIONS}  # every registered design, by name

ROW_LABELS = {"proposed": "a", "no_dsc": "b", "multi_nussbaum": "c", "nussbaum_last_step": "c2",
              "no_delay_comp": "d", "no_sat_comp": "e", "no_lambda": "e2", "N_z2sin": "f1", "N_expcos": "f2",
              "no_sigma": "f3", "cross_z1sq": "f4", "exact_hdot": "f5", "CH_hatI": "f6"}
EXTENSION_LABELS = {"delay_robust": "g", "delay_robust_hold": "g2"}


def design_of(variant: str | Design) -> Design:
    """The design of a variant name (spec §8), of a registered design (:data:`EXTENSIONS`,
    :func:`~torch_adaptive.design._registry.register_design`, the ``torch_adaptive.designs`` entry points) or of
    ``MODULE:ATTR`` (:func:`~torch_adaptive.design._registry.resolve_design`)."""
    if isinstance(variant, Design):
        return variant
    if isinstance(variant, str) and variant in DESIGNS:
        return DESIGNS[variant]
    from ._registry import lookup_design  # entry points and MODULE:ATTR, read on first use

    return lookup_design(variant)


def build_controller(design: Design, params: Parameters, batch: int, dtype: torch.dtype = torch.float64):
    """Assemble the controller of ``design`` from validated parameters (:class:`Parameters`, order n).

    Raises:
        ValueError: if the design (or one of its parts) is not defined for n.
    """
    n = params.order
    if not design.defined_for(n):
        orders = sorted({o for p in design.parts if p.orders for o in p.orders} | set(design.orders or ()))
        raise ValueError(f"variant: defined for n in {tuple(orders)} only, got n = {n}")
    return design.structure.build(BuildContext(design, params, batch, dtype))


def field_names() -> tuple[str, ...]:
    """The fields of :class:`Design` (its roles, then ``forced`` and ``orders``)."""
    return tuple(f.name for f in fields(Design))
