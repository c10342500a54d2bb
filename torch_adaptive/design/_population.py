"""Random plant populations around an example's nominal plant (the ablation studies).

A population of N plants: plant 0 is the nominal plant of the example (its parameters exactly as
configured), plants 1..N-1 are drawn independently:

* every plant parameter of :attr:`PopulationSpec.scaled` is multiplied by U(1 - spread, 1 + spread)
  (spread = 0.2: +-20 %);
* the parameters of :attr:`PopulationSpec.signed` (Example 1: g1 and b2, the unknown control
  coefficients g_1 and sign(G_2)) then get a random sign, + or - with probability 1/2 each, so one
  controller faces both control directions;
* initial states: ``x0_i`` of :attr:`PopulationSpec.initial_offset` get nominal + U(-w, w), those
  of :attr:`PopulationSpec.initial_scale` nominal * U(1 - w, 1 + w);
* the delay tau = max(nominal tau * U(0.5, 1.5), dt) (the simulator needs tau >= dt, spec §7; the
  accuracy rules (:mod:`torch_adaptive.studies._accuracy`) keep dt <= every drawn tau, so the floor never
  binds in a study and the population does not depend on dt; ``dt = 0`` gives the drawn delays).

Plant i's draws come from its own ``torch.Generator`` seeded from a hash of (seed, i), in the
fixed order scaled, signed, initial, tau, so a plant's parameters depend only on the seed and its
index, never on N or on how the population is chunked.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field

import torch

DELAY_NAME = "tau"


@dataclass(frozen=True)
class PopulationSpec:
    """How the plants of one example vary (see the module docstring).

    Attributes:
        scaled: plant parameters drawn as nominal * U(1 - spread, 1 + spread).
        signed: parameters (among ``scaled``) whose sign is drawn.
        initial_offset: initial state name -> half-width w of an additive U(-w, w).
        initial_scale: initial state name -> relative half-width w of a factor U(1 - w, 1 + w).
        spread: relative half-width of the parameter factors (0.2: +-20 %).
        delay_range: the factor range of tau.
    """

    scaled: tuple[str, ...]
    signed: tuple[str, ...] = ()
    initial_offset: dict = field(default_factory=dict)
    initial_scale: dict = field(default_factory=dict)
    spread: float = 0.2
    delay_range: tuple[float, float] = (0.5, 1.5)

    @property
    def columns(self) -> tuple[str, ...]:
        """The sampled parameters, in draw order (tau last)."""
        return (*self.scaled, *self.initial_offset, *self.initial_scale, DELAY_NAME)

    def describe(self) -> dict:
        """A JSON-friendly description (part of the study's configuration hash and manifest)."""
        return asdict(self)


#: The built-in examples' rules (their ``ExampleSpec.population``; the studies read the spec's field).
POPULATIONS: dict[str, PopulationSpec] = {
    # Example 1 (89): g1 x2 and b2 u/(a2 + tanh(1 + x1)); unknown control directions: sign(g1), sign(b2)
    "example1": PopulationSpec(scaled=("g1", "b2", "a2", "d1_amp", "d2_amp"), signed=("g1", "b2"),
                               initial_offset={"x0_1": 1.0, "x0_2": 1.0}),
    # Example 2 (100): volumes, flows, rate constants, feed and load step; concentrations stay positive
    "example2": PopulationSpec(scaled=("V1", "V2", "Fi", "F1", "F2", "kr1", "kr2", "d2", "d1_step"),
                               initial_scale={"x0_1": 0.5, "x0_2": 0.5}),
}


def population_spec(example) -> PopulationSpec:
    """The :class:`PopulationSpec` an example declares (its ``ExampleSpec.population``; a name or a spec).

    Raises:
        ValueError: if the example declares none, naming the field to add.
    """
    from ._examples import get_example

    spec = get_example(example)
    if spec.population is None:
        raise ValueError(f"example: {spec.name} declares no population rule; add ExampleSpec.population = "
                         f"PopulationSpec(scaled=(...plant parameters...), ...) to it "
                         f"(torch_adaptive.PopulationSpec)")
    if not isinstance(spec.population, PopulationSpec):
        raise TypeError(f"example: {spec.name}'s ExampleSpec.population: expected a PopulationSpec, got "
                        f"{type(spec.population).__name__}")
    return spec.population


def plant_generator(seed: int, index: int) -> torch.Generator:
    """The generator of plant ``index`` of the population of ``seed`` (a hash of both)."""
    digest = hashlib.sha256(f"torch_adaptive.population:{int(seed)}:{int(index)}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & ((1 << 63) - 1))


def draw_plant(spec: PopulationSpec, nominal: dict, seed: int, index: int, dt: float) -> dict[str, float]:
    """The sampled parameters of plant ``index`` (the nominal ones for index 0).

    Args:
        spec: what varies.
        nominal: spec name -> nominal value (the example's defaults updated by the configuration).
        seed: the population's seed.
        index: the plant's index (0: nominal).
        dt: the study's step (tau >= dt).
    """
    if index == 0:
        return {name: float(nominal[name]) for name in spec.columns}
    n_draws = len(spec.scaled) + len(spec.signed) + len(spec.initial_offset) + len(spec.initial_scale) + 1
    u = torch.rand(n_draws, generator=plant_generator(seed, index), dtype=torch.float64).tolist()
    draws = iter(u)
    out: dict[str, float] = {}
    for name in spec.scaled:
        out[name] = float(nominal[name]) * (1 + spec.spread * (2 * next(draws) - 1))
    for name in spec.signed:
        out[name] = abs(out[name]) * (1.0 if next(draws) < 0.5 else -1.0)
    for name, width in spec.initial_offset.items():
        out[name] = float(nominal[name]) + width * (2 * next(draws) - 1)
    for name, width in spec.initial_scale.items():
        out[name] = float(nominal[name]) * (1 + width * (2 * next(draws) - 1))
    lo, hi = spec.delay_range
    out[DELAY_NAME] = max(float(nominal[DELAY_NAME]) * (lo + (hi - lo) * next(draws)), dt)
    return out


def sample_population(example: str, n_plants: int, seed: int, nominal: dict, dt: float,
                      spec: PopulationSpec | None = None):
    """The population as a DataFrame: column ``plant`` (0..N-1), then one column a sampled parameter.

    Args:
        example: ``"example1"`` or ``"example2"``.
        n_plants: N >= 1.
        seed: the seed (an integer).
        nominal: spec name -> nominal value (must contain every sampled parameter).
        dt: the study's step.
        spec: overrides :data:`POPULATIONS` [example].

    Raises:
        ValueError: for N < 1 or a sampled parameter missing from ``nominal``.
    """
    import pandas as pd

    spec = spec or population_spec(example)
    if not isinstance(n_plants, int) or n_plants < 1:
        raise ValueError(f"--plants {n_plants!r}: expected an integer >= 1")
    missing = [name for name in spec.columns if name not in nominal]
    if missing:
        raise ValueError(f"population of {example}: nominal values missing for {missing}")
    rows = [draw_plant(spec, nominal, seed, i, dt) for i in range(n_plants)]
    frame = pd.DataFrame(rows, columns=list(spec.columns))
    frame.insert(0, "plant", range(n_plants))
    return frame
