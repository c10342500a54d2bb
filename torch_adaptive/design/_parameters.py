"""The parameter model: typed, frozen records per component, and the one mapping to and from the spec's names.

Users and files name parameters as the spec does (``K``, ``C_1``, ``pi_2``, ``gamma_S``; docs/method.md#examples):
``--set``, a TOML ``[parameters]`` table, the ``overrides`` of
:func:`~torch_adaptive.design._examples.build_example` and every manifest. Inside the library a parameter set is a
:class:`Parameters`: one frozen record per component (plant, observer, networks, gains, compensators,
actuator and delay, the delay-robust step 1), built by :meth:`Parameters.from_spec`, which validates every
value once, at the boundary, with a message that names the parameter as the user wrote it
(``--set C_1=-1.0: expected > 0``, ``C_1: expected > 0`` for the API). :meth:`Parameters.to_spec` is the
inverse. :data:`PARAMETERS` is the mapping itself: spec name, record and attribute, the paper's symbol and
equation, and the rule a value must meet; the role tables of the docs and the experiment scripts are
printed from it (:func:`roles`).

A value is a number (every plant) or a (B,) tensor (one a plant); it is kept as given and turned into a
(B,) tensor of the run's dtype when the modules are built (:func:`~torch_adaptive.systems._delays.per_plant`), so
a tensor with ``requires_grad=True`` keeps its autograd history into the modules (``simulate(..., grad=True)``,
docs/gradients.md); the shared parameters (grids, W0, u_pre) are numbers and refuse such a tensor. The
run settings (T, dt, T_tr, recording, plants, path) have their own record, :class:`RunSettings`.

This module imports torch only to check tensor values, so that the command line can resolve a
configuration before it builds anything.
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from ..base._grid import check_whole_steps, is_multiple

Value = Any  # a number (every plant) or a (B,) torch.Tensor (one a plant)

REQUIRED = None  # ParameterInfo.default of a parameter every table must give
RULES = ("positive", "nonnegative", "finite", "count", "module")  # "module": checked by the module it builds
MAX_COUNT = 2 ** 31 - 1  # a "count" (RBF nodes per axis) beyond this overflows the grid's index (torch.linspace)


@dataclass(frozen=True)
class ParameterInfo:
    """One entry of the mapping between the spec's names and the records.

    Attributes:
        name: the spec name; a family of the steps first..n is written with ``{i}`` (``C_{i}``).
        record: the record that holds it (a field name of :class:`Parameters`).
        attribute: its attribute in that record (a tuple over the steps for a family).
        symbol: the paper's symbol.
        where: the paper's equation or the spec's section that defines it.
        rule: ``"positive"`` (> 0), ``"nonnegative"`` (>= 0), ``"finite"``, ``"count"`` (a whole number
            >= 1) or ``"module"`` (numeric here; the range is checked by the module it builds, e.g. tau by
            :class:`~torch_adaptive.systems._delays.ConstantDelay`, which knows the step).
        shared: one value for all plants (the grids, W^0, u_pre): a scalar, never a (B,) tensor.
        first: the first step of a family (1 or 2); None for one parameter.
        optional: None is allowed and means "the default" (``sigma_s1``: equal to sigma).
        default: the value a table that lacks the name gets (:data:`REQUIRED`: none, the name must be given).
        meaning: what it is, in a few words (the role tables of the experiment scripts).
    """

    name: str
    record: str
    attribute: str
    symbol: str
    where: str
    rule: str = "finite"
    shared: bool = False
    first: int | None = None
    optional: bool = False
    default: Any = None
    meaning: str = ""

    def names(self, order: int) -> tuple[str, ...]:
        """The spec names of this entry for order n (``C_1 .. C_n`` for a family)."""
        if self.first is None:
            return (self.name,)
        return tuple(self.name.replace("{i}", str(i)) for i in range(self.first, order + 1))


def _p(name, record, attribute, symbol, where, rule="finite", **kw) -> ParameterInfo:  # one row of the table
    return ParameterInfo(name, record, attribute, symbol, where, rule, **kw)


#: The one mapping: spec name <-> record attribute, with the paper's symbol, equation and the value's rule.
PARAMETERS: tuple[ParameterInfo, ...] = (
    # the plant's initial state (its own parameters are declared by the plant class: ``nominal``)
    _p("x0_{i}", "plant", "initial_state", "x_i(0)", "spec §11", first=1, meaning="initial state of the plant"),
    # the NN observer (16)-(17)
    _p("k_{i}", "observer", "gains", "k_i", "(16), (17): Hurwitz", "module", first=1, meaning="observer gain"),
    _p("xhat0_{i}", "observer", "initial_estimate", "Xhat_i(0)", "(16)", first=1,
       meaning="initial estimate of the observer"),
    _p("W_1_0", "observer", "w1_init", "W_1(0)", "(41)", meaning="initial weights of W_1"),
    _p("W_f_0", "observer", "wf_init", "W_i(0), i >= 2", "(52), (61), (72)",
       meaning="initial weights of W_i, i >= 2"),
    _p("W_H_0", "observer", "wh_init", "W_H(0)", "(73)", meaning="initial weights of W_H (Hhat)"),
    # the RBF networks' grids and reference weight (spec §12)
    _p("lo", "networks", "lo", "grid lower end", "spec §12", shared=True, meaning="lowest RBF centre, every input"),
    _p("hi", "networks", "hi", "grid upper end", "spec §12", shared=True, meaning="highest RBF centre, every input"),
    _p("width", "networks", "width", "RBF width", "spec §12", "positive", shared=True,
       meaning="RBF width w of exp(-|Z - mu|^2 / w^2)"),
    _p("nodes", "networks", "nodes", "nodes per axis", "spec §12", "count", shared=True,
       meaning="RBF centres per input"),
    _p("nodes_S", "networks", "nodes_input", "nodes per axis of W_S", "(66), spec §12", "count", shared=True,
       meaning="RBF centres per input of S_S"),
    _p("W0", "networks", "weights_ref", "W^0", "(41): sigma-modification centre", shared=True,
       meaning="reference weights of the leak, every element"),
    # gains of the surfaces, filters, Nussbaum gain and adaptation laws
    _p("C_{i}", "gains", "surface", "c_i", "(39), (51), (60), (71)", "positive", first=1,
       meaning="surface gain of step i"),
    _p("pi_{i}", "gains", "filter_time", "pi_i", "(27)", "positive", first=2, meaning="DSC filter time constant"),
    _p("K", "gains", "nussbaum_rate", "K", "(40)", "positive",
       meaning="Nussbaum tuning rate, zetadot = z_1 beta_1 / K"),
    _p("K_2", "gains", "nussbaum_rate_2", "K_2", "§8(c), (c2)", "positive",
       meaning="second Nussbaum rate (multi_nussbaum, nussbaum_last_step)"),
    _p("sigma", "gains", "leak", "sigma", "(41), (52), (72)-(74)", "nonnegative",
       meaning="sigma-modification (leak) of every law"),
    _p("sigma_s1", "gains", "leak_step1", "sigma of (42)", "(42), spec §12", "nonnegative", optional=True,
       meaning="leak of the W_s1 law alone (None: sigma)"),
    _p("gamma_s1", "gains", "adapt_step1", "gamma_s1", "(42)", "nonnegative", meaning="adaptation rate of W_s1"),
    _p("gamma_{i}", "gains", "adapt", "gamma_i", "(41), (52), (61), (72)", "nonnegative", first=1,
       meaning="adaptation rate of W_i"),
    _p("gamma_H", "gains", "adapt_input", "gamma_H", "(73)", "nonnegative", meaning="adaptation rate of W_H"),
    _p("vartheta", "gains", "singular_eps", "vartheta", "(71)", "positive",
       meaning="regularised inverse Hhat/(Hhat^2 + vartheta)"),
    _p("zeta0", "gains", "zeta0", "zeta(0)", "(40)", meaning="initial Nussbaum argument"),
    _p("W_s1_0", "gains", "w_step1_init", "W_s1(0)", "(42)", meaning="initial weights of W_s1"),
    # the compensators: delay (W_S, (66), (74)) and saturation (lambda, (63))
    _p("gamma_S", "compensators", "adapt_delay", "gamma_S", "(74)", "nonnegative", meaning="adaptation rate of W_S"),
    _p("W_S_0", "compensators", "w_delay_init", "W_S(0)", "(74)", meaning="initial weights of W_S"),
    _p("beta", "compensators", "sat_aux_decay", "beta", "(63), (71)", "nonnegative", meaning="decay of lambda"),
    # the actuator and the input delay
    _p("u_min", "actuator", "u_min", "u_min", "(2)", "module", meaning="lower limit of sat"),
    _p("u_max", "actuator", "u_max", "u_max", "(2)", "module", meaning="upper limit of sat"),
    _p("tau", "actuator", "delay", "tau", "(1)", "module", meaning="input delay"),
    _p("u_pre", "actuator", "history", "u(t), t < 0", "spec §7", shared=True, meaning="u(t) for t < 0"),
    # the delay-robust step 1 (docs/delay_robust_design.md; read only by the delay_robust designs)
    _p("rho", "delay_robust", "prediction", "rho (fraction of tau)", "docs/delay_robust_design.md", "nonnegative",
       default=1.0, meaning="output lead, a fraction of tau"),
    _p("rho_r", "delay_robust", "preview", "rho_r (fraction of tau)", "docs/delay_robust_design.md", "nonnegative",
       default=1.0, meaning="reference preview, a fraction of tau"),
    _p("c_0", "delay_robust", "gain_offset", "c_0", "docs/delay_robust_design.md", "nonnegative", default=0.0,
       meaning="offset of the step-1 gain (5 in (39))"),
    _p("kappa", "delay_robust", "gain_bound", "kappa", "docs/delay_robust_design.md", "positive", default=1.0,
       meaning="bound of the outer gain: abs(Nbar)(C_1 + c_0) <= kappa / tau"),
)

RECORDS = ("plant", "observer", "networks", "gains", "compensators", "actuator", "delay_robust")
RECORD_TITLES = {  # record -> the heading of its group in a printed parameter table
    "plant": "Initial state",
    "observer": "Observer (16)-(17)",
    "networks": "RBF networks (8), spec §12",
    "gains": "Controller (26)-(40) and adaptation laws (41)-(42), (71)-(73)",
    "compensators": "Delay compensation (66), (74) and auxiliary system (63)",
    "actuator": "Actuator and delay (1)-(2)",
    "delay_robust": "Delay-robust step 1 (docs/delay_robust_design.md; the delay_robust designs only)",
}


def spec_index(order: int) -> dict[str, tuple[ParameterInfo, int | None]]:
    """spec name -> (its entry, its step for a family member, else None), for order n."""
    out: dict[str, tuple[ParameterInfo, int | None]] = {}
    for info in PARAMETERS:
        for k, name in enumerate(info.names(order)):
            out[name] = (info, None if info.first is None else info.first + k)
    return out


def info_of(name: str, order: int = 5) -> ParameterInfo | None:
    """The entry of a spec name (``C_3`` -> the ``C_{i}`` family), or None for a plant's own parameter."""
    found = spec_index(max(order, 5)).get(name)
    return None if found is None else found[0]


def roles(order: int = 2) -> list[dict]:
    """The mapping as rows (spec name, record, attribute, symbol, equation, rule): the role tables of the
    experiment scripts and the docs."""
    return [dict(name=name, record=info.record, attribute=info.attribute, symbol=info.symbol, where=info.where,
                 rule=info.rule, meaning=info.meaning) for name, (info, _) in spec_index(order).items()]


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """`` (did you mean X?)`` for the closest of ``choices`` (case-insensitive first), else ``""``."""
    choices = [str(c) for c in choices]
    folded = {c.lower(): c for c in choices}
    if name.lower() in folded:
        return f" (did you mean {folded[name.lower()]}?)"
    match = difflib.get_close_matches(name, choices, n=1) or [
        folded[m] for m in difflib.get_close_matches(name.lower(), list(folded), n=1)]
    return f" (did you mean {match[0]}?)" if match else ""


# ------------------------------------------------------------------------------------------------ validation
def _label(source: str, name: str, value=None, *, with_value: bool = False) -> str:
    """How a message names the parameter: ``C_1`` (API), ``--set C_1=-1`` or ``[parameters] C_1``."""
    if not source:
        return name
    if with_value and source == "--set":
        return f"--set {name}={value}"
    return f"{source} {name}"


def _numeric(value, label: str, expected: str, error: type[Exception] = TypeError):
    """``value`` as a float64 tensor, or ``error`` naming ``label`` (strings, None, bools, complex numbers are not
    numbers here)."""
    import torch

    from ..base._checks import is_complex

    if value is None or isinstance(value, (str, bytes, bool)) or (
            isinstance(value, torch.Tensor) and value.dtype == torch.bool):
        raise error(f"{label}: expected {expected}, got {value!r} ({type(value).__name__})")
    if is_complex(value):  # a cast to float64 would drop the imaginary part
        raise error(f"{label}: expected {expected} (real), got a complex value {value!r}")
    try:
        return torch.as_tensor(value, dtype=torch.float64)  # float64: W0 = 0.08 is not a float32
    except (TypeError, ValueError, RuntimeError, OverflowError) as err:
        raise error(f"{label}: expected {expected}, got {value!r} ({err})") from None


def check_value(name: str, value, info: ParameterInfo | None, source: str = "") -> Value:
    """One parameter's value, checked against its rule; returned as given (a float for a plain number).

    Args:
        name: the spec name as written. value: a number, a (B,) tensor or sequence, or None where optional.
        info: its entry (None: a plant's own parameter, checked for being numeric and finite here and for its
            range by the plant).
        source: ``""`` (the API), ``"--set"`` or ``"[parameters]"``: how messages name it.

    Raises:
        TypeError: naming the parameter, for a value that is not numeric (``K="5"``, ``None``, ``True``); a
            ValueError where ``source`` is given (a file's or a flag's value: the command line's usage error).
        ValueError: naming the parameter, for a shared parameter given per plant, a value that is not finite,
            or one outside its rule (``C_1: expected > 0``, ``nodes: expected a whole number ... >= 1``).
    """
    if value is None and info is not None and info.optional:
        return None
    if isinstance(value, str) and info is not None and info.optional and value.strip().lower() in (
            "none", "default"):
        return None
    label = _label(source, name, value, with_value=True)
    shared = info is not None and info.shared
    expected = "a number" if shared or source else "a number or a (B,) tensor"
    tensor = _numeric(value, label, expected, ValueError if source else TypeError)  # a file's value: a usage error
    if shared and tensor.numel() != 1:
        raise ValueError(f"{label}: a grid or reference-weight parameter must be one scalar for all plants")
    if (shared or (info is not None and info.rule == "count")) and tensor.requires_grad:
        raise ValueError(f"{label}: a shared parameter (the RBF grids lo, hi, width, nodes, nodes_S, the reference "
                         f"weight W0, u_pre) is built into the modules as a number, so it carries no gradient; "
                         f"pass a number (or a detached tensor). Differentiable: every per-plant parameter "
                         f"(docs/gradients.md)")
    if source and tensor.ndim != 0:  # a file or a flag gives one number; per-plant values are the API's
        raise ValueError(f"{label}: expected {expected}, got {value!r}")
    if tensor.ndim > 1:
        raise ValueError(f"{label}: expected a scalar or a (B,) tensor, got shape {tuple(tensor.shape)}")
    if not bool(tensor.isfinite().all()):
        shown = float(tensor) if tensor.numel() == 1 else tensor.flatten()[:8].tolist()
        raise ValueError(f"{label}: expected a finite number, got {shown}")
    rule = "finite" if info is None else info.rule
    if rule == "count":
        number = float(tensor)
        if number != int(number) or not 1 <= number <= MAX_COUNT:  # 1e308 nodes: refused here, named
            raise ValueError(f"{label}: expected a whole number of RBF nodes per axis >= 1 and <= 2**31 - 1, got "
                             f"{number:g}")
    elif rule in ("positive", "nonnegative"):
        ok = tensor > 0 if rule == "positive" else tensor >= 0
        if not bool(ok.all()):
            raise ValueError(f"{label}: expected {'> 0' if rule == 'positive' else '>= 0'}, got "
                             f"{tensor.flatten()[:4].tolist()}")
    if source:
        return float(tensor)  # a file's or --set's number: K = 45 in TOML is the gain 45.0
    if shared and not isinstance(value, numbers.Real):
        return float(tensor)  # one value for all plants: width=[2.0] or a 0-d tensor is the number
    return value  # the API's value as given (a float, an int, a (B,) tensor or sequence)


# ------------------------------------------------------------------------------------------------ the records
@dataclass(frozen=True)
class PlantParameters:
    """The plant: its initial state and its own parameters (the names of its class's ``nominal``)."""

    initial_state: tuple  # x_1(0)..x_n(0), spec §11
    own: Mapping[str, Value] = field(default_factory=dict)  # e.g. V1, F1 (CSTR) or a2, b2 (Example 1)


@dataclass(frozen=True)
class ObserverParameters:
    """The NN observer (16)-(17): gains, initial estimate, initial weights of its networks."""

    gains: tuple  # k_1..k_n: s^n + k_1 s^(n-1) + ... + k_n Hurwitz (17)
    initial_estimate: tuple  # xhat_1(0)..xhat_n(0)
    w1_init: Value  # W_1(0), (41)
    wf_init: Value  # W_i(0), i >= 2, (52), (61), (72)
    wh_init: Value  # W_H(0), (73)


@dataclass(frozen=True)
class NetworkParameters:
    """The RBF grids and the sigma-modification centre, shared by all plants (spec §12)."""

    lo: float
    hi: float
    width: float
    nodes: float  # per axis of S_s1, S_i, S_H (a whole number)
    nodes_input: float  # per axis of S_S (W_S, (66)); nodes_S
    weights_ref: float  # W^0


@dataclass(frozen=True)
class GainParameters:
    """Surface, filter, Nussbaum and adaptation gains (39)-(73)."""

    surface: tuple  # C_1..C_n
    filter_time: tuple  # pi_2..pi_n, (27)
    nussbaum_rate: Value  # K, (40)
    nussbaum_rate_2: Value  # K_2, the second Nussbaum gain of §8(c), (c2)
    leak: Value  # sigma
    leak_step1: Value | None  # sigma_s1, (42); None: equal to sigma
    adapt_step1: Value  # gamma_s1, (42)
    adapt: tuple  # gamma_1..gamma_n
    adapt_input: Value  # gamma_H, (73)
    singular_eps: Value  # vartheta, (71)
    zeta0: Value  # zeta(0)
    w_step1_init: Value  # W_s1(0)

    @property
    def leak_of_step1(self) -> Value:
        """sigma of the W_s1 law (42): ``sigma_s1``, else sigma (spec §12)."""
        return self.leak if self.leak_step1 is None else self.leak_step1


@dataclass(frozen=True)
class CompensatorParameters:
    """The delay compensator's network W_S (74) and the lambda system's decay beta (63)."""

    adapt_delay: Value  # gamma_S
    w_delay_init: Value  # W_S(0)
    sat_aux_decay: Value  # beta


@dataclass(frozen=True)
class ActuatorParameters:
    """Saturation limits (2), the input delay tau (1) and the input before t = 0 (spec §7)."""

    u_min: Value
    u_max: Value
    delay: Value  # tau
    history: float  # u_pre


@dataclass(frozen=True)
class DelayRobustParameters:
    """The delay-robust step 1 (docs/delay_robust_design.md)."""

    prediction: Value  # rho: output lead, a fraction of tau
    preview: Value  # rho_r: reference preview, a fraction of tau
    gain_offset: Value  # c_0
    gain_bound: Value  # kappa: C_1 + c_0 <= kappa / tau


_RECORD_TYPES = {"plant": PlantParameters, "observer": ObserverParameters, "networks": NetworkParameters,
                 "gains": GainParameters, "compensators": CompensatorParameters, "actuator": ActuatorParameters,
                 "delay_robust": DelayRobustParameters}


@dataclass(frozen=True)
class Parameters:
    """A complete, validated parameter set of one closed loop of order n (B plants).

    Build it with :meth:`from_spec` (spec names in, every value checked) and turn it back into spec names
    with :meth:`to_spec`; :meth:`replace` gives a copy with some spec names changed (validated again).
    """

    order: int
    plant: PlantParameters
    observer: ObserverParameters
    networks: NetworkParameters
    gains: GainParameters
    compensators: CompensatorParameters
    actuator: ActuatorParameters
    delay_robust: DelayRobustParameters

    @classmethod
    def from_spec(cls, values: Mapping[str, Value], order: int, plant_names: Iterable[str] = (), *,
                  source: str = "", example: str = "", sources: Mapping[str, str] | None = None) -> Parameters:
        """Validate a table of spec names and build the records.

        Args:
            values: spec name -> value: every name of :data:`PARAMETERS` for order n and every plant name.
            order: n. plant_names: the plant's own parameter names (its class's ``nominal``).
            source: how messages name a parameter (``""``, ``"--set"``, ``"[parameters]"``).
            example: the example's name, for the messages on unknown or missing names.
            sources: spec name -> its own ``source``, where the values come from several places (the command
                line's defaults, ``[parameters]`` and ``--set``:
                :func:`~torch_adaptive.design._examples.resolve_config`); a name not in it takes ``source``.

        Raises:
            ValueError: for an unknown name (with a did-you-mean) or a missing one; and as
                :func:`check_value` for each value.
            TypeError: as :func:`check_value`.
        """
        index = spec_index(order)
        plant_names = tuple(plant_names)
        known = [*index, *plant_names]
        where = f" for {example}" if example else ""
        for name in values:
            if not isinstance(name, str):
                raise TypeError(f"overrides: expected parameter names (str) as keys, got {name!r} "
                                f"({type(name).__name__})")
            if name not in index and name not in plant_names:
                raise ValueError(f"{_label(source, name)}: unknown parameter{where}{did_you_mean(name, known)}; "
                                 f"expected one of {sorted(known)}")
        given = dict(values)
        for name, (info, _) in index.items():
            if name not in given and (info.default is not REQUIRED or info.optional):
                given[name] = info.default  # rho, rho_r, c_0, kappa; sigma_s1 = None (follows sigma)
        values = given
        missing = [name for name in known if name not in values]
        if missing:
            raise ValueError(f"{missing[0]}: missing parameter{where}")
        sources = sources or {}
        checked = {name: check_value(name, values[name], index.get(name, (None,))[0], sources.get(name, source))
                   for name in known}  # every value checked once, here
        parts: dict[str, dict[str, Any]] = {record: {} for record in RECORDS}
        for info in PARAMETERS:
            picked = tuple(checked[name] for name in info.names(order))
            parts[info.record][info.attribute] = picked if info.first is not None else picked[0]
        parts["plant"]["own"] = MappingProxyType({name: checked[name] for name in plant_names})
        records = {record: _RECORD_TYPES[record](**parts[record]) for record in RECORDS}
        return cls(order=order, **records)

    def to_spec(self) -> dict[str, Value]:
        """The inverse of :meth:`from_spec`: spec name -> value, in the order of :data:`PARAMETERS`, then the
        plant's own parameters."""
        out: dict[str, Value] = {}
        for info in PARAMETERS:
            value = getattr(getattr(self, info.record), info.attribute)
            names = info.names(self.order)
            if info.first is None:
                out[names[0]] = value
            else:
                out.update(zip(names, value))
        out.update(self.plant.own)
        return out

    def replace(self, source: str = "", **spec_values: Value) -> Parameters:
        """A copy with some spec names changed, validated as :meth:`from_spec` does."""
        table = self.to_spec()
        table.update(spec_values)
        return Parameters.from_spec(table, self.order, tuple(self.plant.own), source=source)


# ------------------------------------------------------------------------------------------------ run settings
PATHS = ("auto", "fused", "compiled", "torchdiffeq")  # torch_adaptive.sim._simulate.PATHS (not imported: torch)


@dataclass(frozen=True)
class RunSettings:
    """What changes a run's numbers besides the parameters: horizon, step, metric window, recording, batch.

    The one run-settings record: a command's run (``RunSetup.run``), a study's run (``StudySetup.run``, the chunk
    tasks' ``run``; ``studies.StudyRun`` is a deprecated alias of this class).

    Attributes:
        T: horizon. dt: the RK4 step (T a whole number of steps). transient: T_tr of the metrics (spec §9).
        record_every: the recording interval, a multiple of dt. plants: B. path: the simulator path
        (``"fused"``: eager, batch-size invariant; ``"compiled"`` is faster on long runs but its kernels may depend
        on the batch size, so chunking invariance is then not guaranteed bit for bit).
        dtype: the torch dtype of the simulations, by name (research runs: ``"float64"``).
    """

    T: float
    dt: float
    transient: float
    record_every: float = 0.05
    plants: int = 1
    path: str = "fused"
    dtype: str = "float64"

    def __post_init__(self) -> None:
        for name in ("T", "dt", "record_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a finite number > 0")
        if isinstance(self.transient, bool) or not isinstance(self.transient, numbers.Real) or not (
                math.isfinite(self.transient) and self.transient >= 0):
            raise ValueError(f"transient={self.transient!r}: expected a finite T_tr >= 0")
        if isinstance(self.plants, bool) or not isinstance(self.plants, numbers.Integral) or self.plants < 1:
            raise ValueError(f"plants={self.plants!r}: expected an integer >= 1")
        if self.path not in PATHS:
            raise ValueError(f"path={self.path!r}: expected one of {list(PATHS)}")
        if not isinstance(self.dtype, str):
            raise ValueError(f"dtype={self.dtype!r}: expected a torch dtype by name, e.g. 'float64'")
        check_whole_steps(self.T, self.dt, "T")
        if not is_multiple(self.record_every, self.dt):
            raise ValueError(f"record_every={self.record_every:g}: expected a positive multiple of dt={self.dt:g}")

    @property
    def t_end(self) -> float:
        """T (the studies' name for it)."""
        return self.T

    @property
    def steps(self) -> int:
        """T / dt."""
        return check_whole_steps(self.T, self.dt, "T")

    def table(self) -> dict:
        """The ``[run]`` table of a config.toml (every key that changes a number; the CLI runs float64, so no
        dtype)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "dtype"}

    def chunk_fields(self) -> dict:
        """What a study's chunk key hashes of the run (the names and values of the former ``StudyRun`` fields, so
        that chunk caches written before the records were merged stay valid; B is the chunk's own)."""
        return {"t_end": self.T, "dt": self.dt, "transient": self.transient, "record_every": self.record_every,
                "path": self.path, "dtype": self.dtype}
