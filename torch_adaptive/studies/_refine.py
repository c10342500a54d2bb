"""Gradient refinement of a design: Adam on a smooth population objective through ``simulate(grad=True)``.

:func:`refine` takes one or more starting designs (e.g. the best rows of a ``tune`` search), a population of N
plants (:func:`~torch_adaptive.design._population.sample_population`: plant 0 nominal, the others drawn) and runs
S x N plants as one batch a iteration: start s's design values are per-plant tensors repeated over its N plants,
so the starts never mix and one backward pass gives every start its gradient. The parameters are optimised in
log space (value = exp(theta): they stay positive and a step is relative).

The objective of a start is a smooth surrogate of a population statistic of r_b = rms_z1 of its plants (spec §9):

* ``"mean"``: (1/N) sum_b r_b;
* ``"smooth_max"``: T log((1/N) sum_b exp(r_b / T)), temperature T (``temperature``): between the mean (T large)
  and the worst plant (T -> 0), a soft upper quantile.

A plant that diverges, or whose rms_z1 is not finite, enters as the constant ``penalty`` (finite, no gradient):
a design that loses plants scores worse, smoothly in the share lost, without a NaN.

Cost is counted in plant-steps of plain (no-tape) forward passes: an iteration costs S N K x
:data:`GRADIENT_COST` (K = T / dt), the forward pass with a tape plus the backward pass measured against a plain
forward pass (docs/gradients.md), plus one more forward pass with ``checkpoint``; the final design is evaluated
by one plain forward pass (S N K). ``budget`` stops the descent before an evaluation that would exceed it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch

from ..design._examples import build_example, get_example
from ..design._parameters import info_of
from ..design._population import sample_population
from ..sim._metrics import METRIC_KEYS
from ..sim._simulate import simulate

# plain forward passes a gradient costs: forward with a tape 1.31 + backward 1.76 (Example 1, B = 64, 400 steps,
# side by side on the loaded 2-core development machine: 18.1 s plain, 23.7 s taped, 31.8 s backward)
GRADIENT_COST = 3.1
CHECKPOINT_COST = 1.0  # checkpoint=: one more forward pass (each chunk runs again during the backward pass)
OBJECTIVES = ("mean", "smooth_max")


@dataclass(frozen=True)
class RefineResult:
    """What :func:`refine` returns.

    Attributes:
        history: one row a start and iteration (iteration 0: the start): ``start``, ``iteration``,
            ``objective``, ``mean_rms_z1`` (among the finite), ``diverged`` (share of plants), each parameter
            by spec name, ``plant_steps`` (cumulative, plain-forward equivalents). The objective of a row is that
            of the design in the row (evaluated before the step that follows it).
        best: one row a start, its iteration with the lowest objective.
        plant_steps: the total cost. gradient_cost: plain forward passes counted a gradient.
    """

    history: object  # pandas.DataFrame
    best: object  # pandas.DataFrame
    plant_steps: int
    gradient_cost: float


def _check_names(names, order: int) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise ValueError("names: expected at least one parameter to refine")
    for name in names:
        info = info_of(name, order)
        if info is None or info.shared or info.rule not in ("positive", "nonnegative"):
            raise ValueError(f"names: {name!r} cannot be refined: expected a per-plant design parameter that is "
                             f"positive (refined in log space), e.g. C_1, K, sigma, gamma_S")
    return names


def _objective(r: torch.Tensor, kind: str, temperature: float) -> torch.Tensor:
    """The smooth population statistic of (N,) values."""
    if kind == "mean":
        return r.mean()
    return temperature * (torch.logsumexp(r / temperature, dim=0) - math.log(r.shape[0]))


def refine(example, design: str = "proposed", starts: Iterable[Mapping] | None = None, *,
           names: Iterable[str] = ("C_1", "K", "sigma"), steps: int = 10, lr: float = 0.05, population: int = 8,
           seed: int = 0, t_end: float = 2.0, dt: float = 0.01, transient: float = 0.0,
           objective: str = "smooth_max", temperature: float = 0.1, penalty: float = 10.0,
           checkpoint: int | None = None, budget: int | None = None, metric: str = "rms_z1",
           hold: Iterable[str] = (), base: Mapping | None = None, plants=None) -> RefineResult:
    """Refine designs by Adam on a smooth population objective of rms_z1 (see the module docstring).

    Args:
        example: an example name or spec (:func:`~torch_adaptive.design._examples.get_example`).
        design: the variant.
        starts: starting designs, each a mapping spec name -> value (names missing from it: the example's
            defaults; other keys are ignored, so rows of a ``tune`` table work); None: one start at the defaults.
        names: the parameters refined (per-plant, positive: C_i, K, sigma, the gammas, beta, ...).
        steps: Adam steps a start. lr: Adam's learning rate, in log space (0.05: about 5 % a step).
        population: N plants a start (plant 0 nominal). seed: the population's seed.
        t_end, dt, transient: the runs (short horizons: Example 1 is chaotic, its gradients grow with T,
            docs/gradients.md). objective: ``"mean"`` or ``"smooth_max"``. temperature: of ``"smooth_max"``.
        penalty: the value of a diverged plant (or a non-finite rms_z1) in the objective.
        checkpoint: passed to :func:`~torch_adaptive.sim._simulate.simulate` (long runs).
        budget: stop before an iteration that would exceed this many plant-steps (None: no limit).
        metric: the per-plant value r_b (a metric of the run, e.g. ``"rms_z1_late"``, tune's population value).
        hold: parameters taken from each start and held fixed (per start; names missing from a start: the
            defaults): the searched parameters that are not refined.
        base: nominal overrides (spec name -> number) applied to every plant (tune's ``--set``).
        plants: the population (a ``sample_population`` frame: ``plant`` and the sampled columns) instead of
            drawing ``population`` plants with ``seed`` (tune passes its own, so both score the same plants).

    Returns:
        A :class:`RefineResult`.

    Raises:
        ValueError: naming the argument, before any simulation.
    """
    import pandas as pd

    spec = get_example(example)
    names = _check_names(names, spec.order)
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {OBJECTIVES}, got {objective!r}")
    for label, value in (("lr", lr), ("temperature", temperature), ("penalty", penalty)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{label}: expected a finite number > 0, got {value!r}")
    for label, value, low in (("steps", steps, 0), ("population", population, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{label}: expected an integer >= {low}, got {value!r}")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, float)) or budget <= 0):
        raise ValueError(f"budget: expected None or a number of plant-steps > 0, got {budget!r}")
    if metric not in METRIC_KEYS:
        raise ValueError(f"metric: expected one of {METRIC_KEYS}, got {metric!r}")
    defaults = {**spec.defaults(), **dict(base or {})}
    hold = tuple(name for name in hold if name not in names)
    unknown = [name for name in hold if name not in defaults]
    if unknown:
        raise ValueError(f"hold: {unknown} are not parameters of {spec.name}")
    start_rows = [dict(row) for row in (starts if starts is not None else [{}])]
    if not start_rows:
        raise ValueError("starts: expected at least one starting design")
    initial = torch.tensor([[float(row.get(name, defaults[name])) for name in names] for row in start_rows],
                           dtype=torch.float64)  # (S, P)
    if not bool((initial > 0).all()):
        raise ValueError(f"starts: expected values > 0 for {list(names)} (refined in log space), got "
                         f"{initial.tolist()}")
    n_starts = len(start_rows)
    if plants is None:
        plants = sample_population(spec.name, population, seed, defaults, dt)  # N rows, plant 0 nominal
    population = len(plants)
    batch = n_starts * population
    fixed = {name: float(value) for name, value in dict(base or {}).items()
             if name not in names and name not in hold and name not in plants.columns}  # every plant
    fixed.update({name: torch.tensor([float(row.get(name, defaults[name])) for row in start_rows],
                                     dtype=torch.float64).repeat_interleave(population)
                  for name in hold})  # (S N,) each: start s's own values on its plants
    fixed.update({column: torch.tensor(plants[column].to_numpy(), dtype=torch.float64).repeat(n_starts)
                  for column in plants.columns if column != "plant"})  # (S N,) each: the population, every start
    steps_per_run = round(t_end / dt)
    forward = batch * steps_per_run  # a plain forward pass, plant-steps
    cost = forward * (GRADIENT_COST + (CHECKPOINT_COST if checkpoint else 0.0))  # a gradient
    theta = initial.log().clone().requires_grad_(True)  # (S, P), value = exp(theta)
    optimiser = torch.optim.Adam([theta], lr=lr)
    rows, spent = [], 0.0
    for iteration in range(steps + 1):
        last = iteration == steps  # the final design: evaluated without a tape (one plain forward pass)
        if budget is not None and spent + (forward if last else cost) > budget:
            break
        values = theta.detach().exp() if last else theta.exp()  # (S, P)
        overrides = dict(fixed)
        overrides.update({name: values[:, j].repeat_interleave(population) for j, name in enumerate(names)})
        loop = build_example(spec, design, batch, overrides=overrides)
        result = simulate(loop, t_end, dt, transient=transient, grad=not last, record_every=None, progress=False,
                          checkpoint=None if last else checkpoint)
        r = result.metrics[metric]  # (S N,)
        ok = result.bounded & torch.isfinite(r)
        scored = torch.where(ok, torch.where(ok, r, torch.zeros_like(r)), torch.full_like(r, penalty))
        per_start = torch.stack([_objective(scored[s * population:(s + 1) * population], objective, temperature)
                                 for s in range(n_starts)])  # (S,)
        optimiser.zero_grad()
        if not last:
            per_start.sum().backward()  # the starts do not mix: each gets its own gradient
        spent += forward if last else cost
        for s in range(n_starts):
            part = slice(s * population, (s + 1) * population)
            finite = r[part][ok[part]].detach()
            rows.append(dict(start=s, iteration=iteration, objective=float(per_start[s].detach()),
                             mean_rms_z1=float(finite.mean()) if finite.numel() else math.nan,
                             diverged=float((~ok[part]).double().mean()),
                             **{name: float(values[s, j].detach()) for j, name in enumerate(names)},
                             plant_steps=int(round(spent))))
        if not last:
            optimiser.step()
    history = pd.DataFrame(rows)
    best = (history.loc[history.groupby("start")["objective"].idxmin()].reset_index(drop=True)
            if len(history) else history)
    return RefineResult(history=history, best=best, plant_steps=int(round(spent)), gradient_cost=GRADIENT_COST)
