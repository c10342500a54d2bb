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

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from torch import nn

from ..base._checks import check_batch_size, check_float_dtype, per_plant
from ..control._closed_loop import ClosedLoop
from ..systems._delays import ConstantDelay
from ..systems._plants import ChainBenchmarkPlant, CSTRPlant, Example1Plant, StrictFeedbackPlant
from ..systems._references import ConstantReference, CosineReference, SineReference
from ._config import RUN_FLAGS, RUN_KEYS
from ._parameters import PARAMETERS, REQUIRED, Parameters, check_value, did_you_mean, info_of
from ._population import POPULATIONS, PopulationSpec
from ._variants import Design, build_controller, design_of

_COMMON = dict(sigma_s1=None, W0=0.08, W_s1_0=0.1, W_1_0=0.13, W_f_0=0.13, W_S_0=0.0, W_H_0=0.5, zeta0=0.0, u_pre=0.0,
               nodes=4, nodes_S=4)
# the library's defaults of the parameters an example's table may leave out (the delay-robust step 1: rho, rho_r,
# c_0, kappa; torch_adaptive.design._parameters.PARAMETERS)
LIBRARY_DEFAULTS = {info.name: info.default for info in PARAMETERS if info.default is not REQUIRED}

#: The signals a run of an example records by default (the paper's figures and the metrics); a design with a
#: second Nussbaum gain adds :data:`SECOND_NUSSBAUM` (:func:`record_for`).
EXAMPLE_RECORD = ("y", "y_ref", "v", "u", "x", "x_hat", "X", "zeta", "nussbaum", "lambda", "z1", "h_hat", "I")
SECOND_NUSSBAUM = ("zeta2", "nussbaum2")


@dataclass(frozen=True)
class FigureSpec:
    """One of the paper's figures of an example: file id, kind (``output``, ``state``, ``control``,
    ``nussbaum``), plot options (states are 1-based indices into x / xhat), caption."""

    id: str
    kind: str
    options: dict
    caption: str


@dataclass(frozen=True)
class ExampleSpec:
    """One example: order, plant, reference, default parameters, horizon, and what the studies need of it.

    ``plant`` and ``reference`` should be classes or module-level functions (not lambdas), so that the spec
    pickles and travels to a process pool or a Dask worker. A spec is hashable (by name, order, horizon and
    step) and compares by value.

    What a command needs beyond a run (each optional; the command that needs one names the field to add):
        population: how the plants of an ablation or margin map vary
            (:class:`~torch_adaptive.design._population.PopulationSpec`).
        tuning_ranges: spec name -> (lo, hi), the log-uniform ranges of ``tune`` (None: the library's n = 2
            ranges, :data:`~torch_adaptive.studies._tuning.SEARCH_SPACE`, for an order-2 example).
        margin_grid: the default axes of ``margins``, ("tau scales LO:HI:N", "actuator limits LO:HI:N").
    """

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
    time_label: str = "t"  # the time axis of its figures
    figures: tuple[FigureSpec, ...] = ()  # the paper's figures of it (studies._report.write_example_figures)
    population: PopulationSpec | None = None
    tuning_ranges: Mapping | None = None
    margin_grid: tuple[str, str] | None = None

    def __hash__(self) -> int:
        return hash((self.name, self.order, self.t_end, self.dt))

    def defaults(self) -> dict:
        """Every parameter of the example by name (design, plant, initial state; the library's defaults of
        the names its table leaves out)."""
        out = {name: value for name, value in LIBRARY_DEFAULTS.items() if name not in self.params}
        out.update(self.params)
        out.update(self.plant_params)
        return out

    def parameters(self, overrides: dict | Parameters | None = None, source: str = "") -> Parameters:
        """The example's validated :class:`~torch_adaptive.design._parameters.Parameters`, its defaults updated by
        ``overrides`` (spec names; a :class:`Parameters` is returned as it is)."""
        if isinstance(overrides, Parameters):
            return overrides
        return Parameters.from_spec(resolve_parameters(self, overrides), self.order, self.plant_params,
                                    source=source, example=self.name)


def _cstr_reference() -> nn.Module:
    return ConstantReference(1.15)  # y_r = 1.15 mol/L (spec §11.2)


def _chain_reference() -> nn.Module:
    return SineReference(0.5, 0.5)


@dataclass(frozen=True)
class ChainPlantBuilder:
    """(batch, x0, dtype, **plant_params) -> the order-n :class:`ChainBenchmarkPlant` (picklable, equal by n)."""

    order: int

    def __call__(self, batch, x0, dtype, **plant_params) -> ChainBenchmarkPlant:
        return ChainBenchmarkPlant(self.order, batch, x0, dtype, **plant_params)


EXAMPLE1 = ExampleSpec(
    name="example1", order=2, plant=Example1Plant, plant_params=dict(Example1Plant.nominal),
    reference=CosineReference,
    params=dict(_COMMON, lo=-10.0, hi=10.0, width=8.0, k_1=30.0, k_2=50.0, K=4.0, K_2=4.0, C_1=2.4, C_2=3.0,
                pi_2=0.02, sigma=0.14, gamma_s1=0.09, gamma_1=0.06, gamma_2=0.09, gamma_S=0.0135,
                gamma_H=0.0133, beta=0.55, vartheta=0.19, tau=0.35, u_min=-10.0, u_max=10.0, x0_1=1.5, x0_2=1.0,
                xhat0_1=0.0, xhat0_2=0.0),
    t_end=20.0, dt=1e-3, transient=5.0,
    description="Example 1, eq. (89): second-order plant, y_r = cos t, tau = 0.35 s, |u| <= 10 (spec §11.1)",
    time_label="t (s)", population=POPULATIONS["example1"], margin_grid=("0.125:2:5", "10:1000:3"),
    figures=(
        FigureSpec("fig1_output", "output", {"y_label": "y"}, "Fig. 1: output y = x_1 and reference y_r = cos t"),
        FigureSpec("fig2_control", "control", {}, "Fig. 2: designed control v and system input u = sat(v)"),
        FigureSpec("fig3_state1", "state", {"index": 1, "label": "x_1"}, "Fig. 3: x_1 and its estimate"),
        FigureSpec("fig4_state2", "state", {"index": 2, "label": "x_2"}, "Fig. 4: x_2 and its estimate"),
        FigureSpec("fig5_nussbaum", "nussbaum", {}, "Fig. 5: Nussbaum gain N(zeta) and its argument zeta"),
    ),
)

EXAMPLE2 = ExampleSpec(
    name="example2", order=2, plant=CSTRPlant, plant_params=dict(CSTRPlant.nominal),
    reference=_cstr_reference,
    params=dict(_COMMON, lo=-8.0, hi=8.0, width=6.0, k_1=12.0, k_2=19.5, K=45.0, K_2=45.0, C_1=7.0, C_2=5.0,
                pi_2=0.65, sigma=6.8, gamma_s1=0.15, gamma_1=0.1, gamma_2=0.1, gamma_S=0.1, gamma_H=0.015,
                beta=1.5, vartheta=1.0, tau=0.18, u_min=0.0, u_max=20.0, x0_1=3.10, x0_2=5.05, xhat0_1=2.10,
                xhat0_2=2.65),
    t_end=40.0, dt=2e-3, transient=10.0,
    description="Example 2, eqs. (100)-(102): two CSTRs in series, y_r = 1.15 mol/L, tau = 0.18 min, "
                "u in [0, 20] (spec §11.2)",
    time_label="t (min)", population=POPULATIONS["example2"], margin_grid=("0.5:8:5", "10:80:4"),
    figures=(
        FigureSpec("fig7_output", "output", {"y_label": "C_A2 (mol/L)"},
                   "Fig. 7: concentration of the second reactor C_A2 and its desired trajectory"),
        FigureSpec("fig8_CA1", "state", {"index": 2, "label": "C_A1 (mol/L)"},
                   "Fig. 8: first reactor C_A1 = x_2 and its estimate"),
        FigureSpec("fig9_CA2", "state", {"index": 1, "label": "C_A2 (mol/L)"},
                   "Fig. 9: second reactor C_A2 = x_1 and its estimate"),
        FigureSpec("fig10_control", "control", {"y_label": "C_Ai (mol/L)"},
                   "Fig. 10: manipulated variable C_Ai = u = sat(v) and the designed control v"),
        FigureSpec("fig11_nussbaum", "nussbaum", {}, "Fig. 11: Nussbaum function N(zeta) and its argument zeta"),
    ),
)


def chain_example(order: int) -> ExampleSpec:
    """The order-n benchmark family (n = 2..5), :class:`~torch_adaptive.systems._plants.ChainBenchmarkPlant`.

    Observer gains from (s + 6)^n; the W_S grid uses 4 points an axis up to n = 3, 3 for n = 4 and
    2 for n = 5 (4^(n+2) nodes would be 16,384 at n = 5). Population rule :data:`CHAIN_POPULATION`
    (sign(b) drawn), tune ranges :func:`chain_tuning_ranges`.

    These defaults do not track, and the search for ones that do failed (issue 15 item 2; the defaults are kept,
    so the tests and the cost study that use them stay bit-identical). Evidence, experiments/chain_defaults.py
    and reports/chains/:

    * n = 3, defaults: nominal plant diverges at t = 3.62 s (dt = 1e-3; 23 sign changes of N, 72 % of the
      time saturated).
    * Inequality (76) is infeasible for every observer gain of every order: gbar'^2 (4 + 3 u_m) = 1 x 64 >= 4
      (g = 1, u_m = 20; ``check chain3``), so the design procedure gives no guarantee to aim at.
    * n = 3 search, nominal plant, T = 10, dt = 5e-3: 256 sets log-uniform in the tune ranges, the observer pole
      p in (s + p)^3 in [1, 30] and W_H(0) in [0.05, 3]: 21 bounded, best rms_z1 0.231; two local rounds of 256
      (log-normal spread 0.5 around the best 4): best rms_z1 0.0895 (goal <= 0.1 met on the nominal plant).
    * The 8 best on 64 population plants: bounded 16-84 %; the 0.0895 set 51.6 %; the most robust,
      :data:`CHAIN_BEST_FOUND` [3], 84.4 % (54/64, Wilson 95 % [73.6, 91.3] %) with nominal rms_z1 0.144 and
      median rms_z1 0.81 among the bounded plants (rerun with the 4-digit values below: nominal 0.145, 54/64).
      The other polarity is what fails: sign(b) > 0: 27/27 bounded, median rms_z1 0.175; sign(b) < 0: 27/37
      bounded, median 2.07 among them. The defaults: 1/64 bounded.
    * 48 sets around the 4 most robust, each on 8 plants: 4 bounded on all 8, their worst rms_z1 >= 2.38.

    n = 2, defaults (not searched): nominal bounded, rms_z1 0.306 (> 0.1); 46/64 plants bounded (71.9 %,
    [59.9, 81.4] %).

    n = 4 and n = 5 do not track either (same searches, T = 10, dt = 5e-3; (76) infeasible as above,
    reports/chains/chain4_check.txt, chain5_check.txt):

    * n = 4, defaults: nominal diverges at t = 4.15 (rms_z1 1.57, 55 % saturated); 0/64 plants bounded
      (Wilson 95 % [0, 5.7] %). Search: 128 random sets, 1 bounded (rms_z1 0.132); two local rounds (96, 64):
      best nominal rms_z1 0.120 (goal 0.1 not met). The 4 best on 64 plants: 42-47/64 bounded; the best, also the
      best on the nominal plant, 47/64 = 73.4 % ([61.5, 82.7] %), median rms_z1 0.43 among the bounded plants.
      Numerical error of that set (nominal, RK4 at dt/2 = 2.5e-3): rms_z1 0.126, a change of 0.006 (5 %), away
      from the goal; the defaults change by 4e-4. 48 sets around the 4 most robust, each on 8 plants: none
      bounded on all 8 (best 7/8; the 8-plant share of the 47/64 set: 6/8); the failures come late (t = 7.5-9).
      As for n = 3, the other polarity fails: sign(b) > 0: 27/27 bounded, median rms_z1 0.224; sign(b) < 0:
      20/37, median 1.04, diverging at t = 7.9-9.7.
    * n = 5, defaults: nominal diverges at t = 2.71 (rms_z1 1.74, 98 % saturated); 0/64 bounded ([0, 5.7] %).
      Search: 96 random sets, 1 bounded; a local round of 64: 4 bounded, best nominal rms_z1 1.51 (bounded, but
      no tracking: 15 times the goal); 34 of the 50 sets with an observer pole >= 23 diverge by t = 0.05
      (likely the observer's peaking: k_5 = p^5 > 6e6).
      The 2 best on 64 plants: 38/64 = 59.4 % ([47.1, 70.5] %), median rms_z1 0.99, and 22/64. The best at
      dt/2: rms_z1 1.67 (a change of 0.16); the defaults change by 2e-3. Both polarities fail: sign(b) > 0:
      13/27 bounded, median rms_z1 1.51; sign(b) < 0: 25/37, median 0.66.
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
        plant=ChainPlantBuilder(order),
        plant_params=dict(ChainBenchmarkPlant.nominal), reference=_chain_reference,
        params=params, t_end=10.0, dt=1e-3, transient=2.0,
        description=f"order-{order} benchmark chain (tests and the cost study)", figures=EXAMPLE1.figures,
        population=CHAIN_POPULATION, tuning_ranges=chain_tuning_ranges(order), margin_grid=("0.5:4:5", "5:80:5"),
    )


#: The most robust design set a search found for an order (spec names; ``pole``: the observer gains of
#: (s + pole)^n), which the defaults do not use because it does not meet the tracking goal (rms_z1 <= 0.1 on the
#: nominal plant and bounded on >= 90 % of 64 plants; see :func:`chain_example`). experiments/chain_defaults.py.
CHAIN_BEST_FOUND: dict[int, dict[str, float]] = {
    3: dict(K=6.441, K_2=5.95, C_1=0.969, C_2=0.2839, C_3=0.426, pi_2=0.1798, pi_3=0.07822, sigma=0.1955,
            gamma_s1=0.6348, gamma_1=0.01423, gamma_2=0.01571, gamma_3=0.06139, gamma_S=0.006243, gamma_H=0.1171,
            beta=0.5564, vartheta=1.528, W_H_0=0.4532, pole=2.665),
}

#: The chains' population rule: g, b, a, dist +-20 %, the control direction sign(b) drawn (the Nussbaum gain's
#: reason to be), x_1(0) = 0.2 + U(-0.2, 0.2), tau = 0.05 U(0.5, 1.5) (the PopulationSpec default).
CHAIN_POPULATION = PopulationSpec(scaled=("g", "b", "a", "dist"), signed=("b",), initial_offset={"x0_1": 0.2})


def chain_tuning_ranges(order: int) -> dict[str, tuple[float, float]]:
    """The log-uniform ranges of ``tune`` on the order-n chain (spec names; :data:`SEARCH_SPACE`'s n = 2 ranges
    of K, sigma, the rates, beta and vartheta, narrowed where the chain diverges for sure, and C_i, pi_i,
    gamma_i for every step i)."""
    ranges: dict[str, tuple[float, float]] = {"K": (0.2, 50.0), "K_2": (0.5, 200.0)}
    for i in range(1, order + 1):
        ranges[f"C_{i}"] = (0.05, 10.0)
    for i in range(2, order + 1):
        ranges[f"pi_{i}"] = (0.005, 0.5)
    ranges.update(sigma=(0.01, 10.0), gamma_s1=(0.002, 2.0))
    for i in range(1, order + 1):
        ranges[f"gamma_{i}"] = (0.002, 2.0)
    ranges.update(gamma_S=(0.001, 1.0), gamma_H=(0.001, 1.0), beta=(0.2, 10.0), vartheta=(0.1, 10.0))
    return ranges


EXAMPLES: dict[str, ExampleSpec] = {"example1": EXAMPLE1, "example2": EXAMPLE2}


def get_example(name: str | ExampleSpec) -> ExampleSpec:
    """An example by name: ``example1``, ``example2``, ``chain2`` .. ``chain5``, a registered one
    (:func:`~torch_adaptive.design._registry.register_example`, the ``torch_adaptive.examples`` entry points) or
    ``MODULE:ATTR`` (:func:`~torch_adaptive.design._registry.resolve_example`).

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
    from ._registry import lookup_example  # registered examples, entry points and MODULE:ATTR

    return lookup_example(name)


def resolve_parameters(example: ExampleSpec, overrides: dict | None = None) -> dict:
    """Defaults of the example updated by ``overrides`` (spec name -> value), as a flat table of spec names.

    Raises:
        TypeError: if ``overrides`` is not a dict or a key is not a name (``{1: 5}``).
        ValueError: for an unknown name, with the closest known one.
    """
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError(f"overrides: expected a dict of spec name -> value, got {type(overrides).__name__}")
    params = example.defaults()
    for name, value in (overrides or {}).items():
        if not isinstance(name, str):
            raise TypeError(f"overrides: expected parameter names (str) as keys, got {name!r} ({type(name).__name__})")
        if name not in params:
            raise ValueError(f"{name}: unknown parameter for {example.name}{did_you_mean(name, params)}; "
                             f"expected one of {sorted(params)}")
        params[name] = value
    return params


def resolve_config(example: str, config: dict | None, sets: dict) -> Parameters:
    """The example's parameters as a run resolves them: defaults, then a config's ``[parameters]``, then
    ``--set``; built once (:meth:`~torch_adaptive.design._parameters.Parameters.from_spec`), each value checked once,
    with messages naming it as the user wrote it (``[parameters] sigam``, ``--set C_1=-1.0``). This is the command
    line's boundary: the records it returns travel to the modules unchecked again.

    Args:
        example: a name :func:`get_example` knows. config: a loaded configuration or None.
        sets: parsed ``--set`` items (:func:`~torch_adaptive.design._config.parse_set`).

    Returns:
        The validated :class:`~torch_adaptive.design._parameters.Parameters` (``to_spec()``: spec name -> float,
        None where the default is None and nothing was set: ``sigma_s1`` = sigma).

    Raises:
        ValueError: for an unknown example or parameter name (with a did-you-mean), or a bad value.
    """
    spec = get_example(example)
    defaults = spec.defaults()
    params = dict(defaults)
    sources: dict[str, str] = {}  # spec name -> the layer its value comes from ("" for a default)
    layers = [("[parameters]", (config or {}).get("parameters", {})), ("--set", sets or {})]
    for k, (source, table) in enumerate(layers):
        later = {name for _, other in layers[k + 1:] for name in other}
        for name, value in table.items():
            if name not in defaults:
                if name in RUN_KEYS:
                    flag = f"--{name.replace('_', '-')} or " if name in RUN_FLAGS else ""
                    hint = f" ({name} is a run setting, not a parameter: {flag}[run] {name} in --config)"
                else:
                    hint = did_you_mean(name, defaults)
                raise ValueError(f"{source} {name}: unknown parameter for {spec.name}{hint}; "
                                 f"expected one of {sorted(defaults)}")
            if name in later:  # replaced by a later layer: checked here, its only check (a bad file is refused)
                check_value(name, value, info_of(name, spec.order), source)
                continue
            params[name], sources[name] = value, source
    return Parameters.from_spec(params, spec.order, spec.plant_params, example=spec.name, sources=sources)


def format_parameters(example: str | ExampleSpec, values: dict, overrides=()) -> str:
    """Every parameter of ``values`` (spec names), grouped by its record, with the paper's symbol, equation
    and meaning (:data:`~torch_adaptive.design._parameters.PARAMETERS`; the plant's from its ``parameter_roles``);
    a name in ``overrides`` is marked with its default. The role tables of the experiment scripts."""
    from ._parameters import RECORD_TITLES, spec_index

    spec = get_example(example)
    defaults = spec.defaults()
    index = spec_index(spec.order)
    plant_class = spec.plant if isinstance(spec.plant, type) else None
    plant_roles = getattr(plant_class, "parameter_roles", {})
    groups: dict[str, list[tuple[str, str]]] = {f"Plant ({spec.name})": []}
    for name in spec.plant_params:
        symbol, meaning = plant_roles.get(name, ("", ""))
        groups[f"Plant ({spec.name})"].append((name, f"{symbol}: {meaning}" if symbol else meaning))
    for name, (info, step) in index.items():
        symbol = info.symbol if step is None else info.symbol.replace("_i", f"_{step}", 1)  # k_i -> k_2
        groups.setdefault(RECORD_TITLES[info.record], []).append((name, f"{symbol}: {info.meaning}  [{info.where}]"))
    lines = []
    for title, rows in groups.items():
        rows = [(name, label) for name, label in rows if name in values]
        if not rows:
            continue
        lines.append(title)
        for name, label in rows:
            note = f"   [override; default {defaults[name]!r}]" if name in overrides else ""
            lines.append(f"  {name:9s} = {values[name]!s:8s} {label}{note}")
    return "\n".join(lines)


def record_for(variant: str | Design) -> tuple[str, ...]:
    """:data:`EXAMPLE_RECORD`, plus the second Nussbaum gain's signals where the design has them."""
    design = design_of(variant)
    return EXAMPLE_RECORD + (SECOND_NUSSBAUM if "zeta2" in design.signals else ())


def build_example(example: str | ExampleSpec, variant: str | Design = "proposed", batch: int = 1,
                  overrides: dict | Parameters | None = None, dtype: torch.dtype = torch.float64) -> ClosedLoop:
    """The closed loop of an example under a variant, for B plants.

    Args:
        example: ``"example1"``, ``"example2"``, ``"chain2"`` .. ``"chain5"`` or an :class:`ExampleSpec`.
        variant: a name of spec §8 (see :data:`~torch_adaptive.design._variants.VARIANTS`) or a
            :class:`~torch_adaptive.design._variants.Design`.
        batch: B.
        overrides: spec name -> scalar or (B,) tensor; or a validated
            :class:`~torch_adaptive.design._parameters.Parameters` of the example (used as it is).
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
    params = spec.parameters(overrides)  # every value checked once, here (torch_adaptive.design._parameters)
    if design.forced:
        params = params.replace(**design.forced)  # no_sigma: sigma = sigma_s1 = 0 whatever the user set
    return build_loop(spec, design, params, batch, dtype)


def build_loop(spec: ExampleSpec, design: Design, params: Parameters, batch: int,
               dtype: torch.dtype = torch.float64) -> ClosedLoop:
    """Plant, controller, reference and delay of an example from validated parameters.

    Raises:
        ValueError: if ``params`` are not of this example (another order, another plant's parameters).
    """
    n = spec.order
    if params.order != n or set(params.plant.own) != set(spec.plant_params):
        raise ValueError(f"overrides: Parameters of order {params.order} with plant parameters "
                         f"{sorted(params.plant.own)}, not those of {spec.name} (n = {n}, "
                         f"{sorted(spec.plant_params)})")
    plant_params = {name: per_plant(value, batch, dtype, name) for name, value in params.plant.own.items()}
    x0 = torch.stack([per_plant(value, batch, dtype, f"x0_{i + 1}")
                      for i, value in enumerate(params.plant.initial_state)], dim=1)  # (B, n)
    plant = spec.plant(batch, x0, dtype, **plant_params)
    controller = build_controller(design, params, batch, dtype)
    delay = ConstantDelay(params.actuator.delay, batch, dtype)  # tau (1): checked in from_spec; made (B,) there
    return ClosedLoop(plant, controller, spec.reference(), delay, history=float(params.actuator.history))
