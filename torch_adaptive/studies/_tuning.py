"""Batched random design search (spec §11.1, §12 "Tuned comparison").

N candidate design-parameter sets for one variant of one example (a built-in one, a registered one or
``MODULE:ATTR``, of any order n):

* candidate 0 is the example's own parameter set (with the configuration applied);
* candidates 1..N-1 are drawn log-uniformly in the example's ranges (:func:`search_space`: its
  ``ExampleSpec.tuning_ranges``, else, for n = 2, :data:`SEARCH_SPACE`: K, K_2 in [0.5, 200], C_i in
  [0.05, 20], pi_i in [0.01, 1], sigma in [0.01, 10], gammas in [0.002, 2], beta in [0.2, 10], vartheta
  in [0.1, 5], spec §12) from a unit sample over *all* the parameters of the space, in its fixed order: a
  scrambled Sobol sequence (``torch.quasirandom.SobolEngine``, seeded) or a Latin hypercube (numpy
  ``Generator``). A declared range may name a family (``C_i`` or ``C_{i}``: C_1..C_n; ``pi_i``: pi_2..pi_n;
  ``gamma_i``: gamma_1..gamma_n), expanded for the example's order (:func:`expand_ranges`). A variant uses
  the columns of the parameters it has (:func:`design_parameters`), so two designs searched with the same
  seed and method take identical draws of the parameters they share (the paired searches of spec §12);
* all N run as one batched study, chunked through :func:`~torch_adaptive.studies._sweep.run_sweep`.

Objective (:class:`Objective`, ``--objective``):

* ``nominal`` (default): rms_z1 after the transient (spec §9) on the nominal plant;
* ``mean``, ``qP`` (e.g. ``q90``), ``cvarP`` (e.g. ``cvar10``): a statistic of rms_z1_late (spec §9, the
  settled error over [0.75 T, T]) over the M plants of the example's population
  (``ExampleSpec.population``; plant 0 nominal, seed ``--population-seed``), a diverged plant (or one
  without a finite value) counted as +inf: the mean of the M values; the P % quantile as the k-th smallest
  value, k = ceil(P M / 100) (the inverted empirical CDF); the CVaR as the mean of the ceil(P M / 100)
  largest values (:func:`~torch_adaptive.studies._summary.cvar_worst`). Each candidate runs on the same M
  plants (rows candidate-major: row r = candidate r // M, plant r % M).

Ranking (:func:`rank_candidates`), lowest objective first, in three tiers: *feasible* candidates (every
plant bounded with a finite value, and the constraints met), then *infeasible* ones (bounded, but a
constraint violated: ``--max-frac-sat F``, ``--max-tv X``, on the nominal plant's frac_sat and tv_u, or
for a population objective on the largest over its bounded plants), then *failed* ones (a plant diverged:
a design with failures ranks below every all-bounded one, whatever its objective). Within a tier: the
objective, then the number of failed plants, then the mean rms_z1_late over the bounded plants (a
population objective), then the candidate index. The ``status`` column says why a candidate is not
feasible.

The winner (rank 1) is flagged *bang-bang* when its frac_sat (population: over its worst bounded
plant) exceeds :data:`BANG_BANG_FRAC_SAT` = 0.5, i.e. it saturates the actuator more than half of the time
(:func:`winner_warnings`): a warning in the ranked table's caption, on stderr and in best.toml. Its own
numerical error (:func:`winner_error`): the winner alone is re-run at dt/2 and the change of the
objective and the constraint metrics from its run at dt is reported (caption, best.toml), not the accuracy
probe's figure of candidate 0.

Outputs of :func:`write_tuning` in ``OUT/<variant>/``: ``ranked.csv`` (every candidate, every column, full
precision), ``ranked.md`` (the best 20, the columns that tell candidates apart: the searched parameters,
the objective, the constraint metrics, the bounded share, the status where one is not feasible),
``population.csv`` (a population objective: every candidate on every plant), ``best.toml`` (the best set in
the configuration layout: ``example``, ``variant``, ``[run]`` T, dt, record_every, transient and path,
``[parameters]``, ``[tune]`` the record; accepted by ``simulate --config`` and ``ablate --tuned OUT``), the
manifest, and the chunk files under ``chunks/``.

Scoring a list of parameter sets outside the sweep (a refinement step, the winner's re-run):
:func:`score_candidates` takes a list of parameter dicts and returns the scored frame (unranked; rank it
with :func:`rank_candidates`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design._files import atomic_target, write_text_atomic
from ._sweep import ChunkTask, StudyRun, split_rows, stable_hash

#: The library's ranges by spec name, a family (``C_{i}``, ``pi_{i}``, ``gamma_{i}``) covering every step it has
#: (:data:`~torch_adaptive.design._parameters.PARAMETERS`); :func:`expand_ranges` writes them for order n.
LIBRARY_RANGES: dict[str, tuple[float, float]] = {
    "K": (0.5, 200.0), "K_2": (0.5, 200.0), "C_{i}": (0.05, 20.0), "pi_{i}": (0.01, 1.0),
    "sigma": (0.01, 10.0), "gamma_s1": (0.002, 2.0), "gamma_{i}": (0.002, 2.0),
    "gamma_S": (0.002, 2.0), "gamma_H": (0.002, 2.0), "beta": (0.2, 10.0), "vartheta": (0.1, 5.0),
}
# the delay-robust step 1's parameters (designs with outer = "delay_robust"), drawn from a Sobol stream of their
# own (seed + 1) so that the draws of SEARCH_SPACE stay those of every other design: name -> (scale, lo, hi)
EXTRA_SPACE: dict[str, tuple[str, float, float]] = {"kappa": ("log", 0.1, 10.0), "rho": ("lin", 0.0, 1.0)}
METHODS = ("sobol", "lhs")
RANKED_METRICS = ("bounded", "t_div", "rms_z1", "rms_z1_late", "z1_final", "tv_u", "int_u2", "frac_sat",
                  "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "peak_obs_err", "peak_lam")
BEST_FILE = "best.toml"
POPULATION_FILE = "population.csv"
BANG_BANG_FRAC_SAT = 0.5  # the winner saturates more than half of the time: flagged (winner_warnings)
POPULATION_METRIC = "rms_z1_late"  # the per-plant value of a population objective (spec §9)
DEFAULT_POPULATION = 16  # plants of a population objective (plant 0 nominal)
STATUS_OK = "feasible"


def _family(name: str, order: int) -> tuple[str, ...] | None:
    """The names a family entry stands for at order n (``C_i`` / ``C_{i}`` -> C_1..C_n), else None."""
    from ..design._parameters import PARAMETERS

    match = re.fullmatch(r"(.+)_(?:i|\{i\})", name)
    if match is None:
        return None
    for info in PARAMETERS:
        if info.first is not None and info.name == f"{match.group(1)}_{{i}}":
            return info.names(order)
    return None


def expand_ranges(ranges: Mapping, order: int) -> dict[str, tuple]:
    """Ranges by spec name for order n: a family entry (``C_i``, ``C_{i}``) becomes one entry a step, in
    place; a later entry of one step (``C_3``) replaces the family's range of that step."""
    out: dict[str, tuple] = {}
    for name, bounds in dict(ranges).items():
        for member in _family(str(name), order) or (name,):
            out[member] = bounds
    return out


SEARCH_SPACE: dict[str, tuple[float, float]] = expand_ranges(LIBRARY_RANGES, 2)  # the n = 2 space, spec §12


def search_space(example=None) -> dict[str, tuple[float, float]]:
    """The log-uniform ranges of a search on ``example``: its ``ExampleSpec.tuning_ranges`` (families expanded
    for its order, :func:`expand_ranges`), else, for an order-2 example (or None), :data:`SEARCH_SPACE`.

    Raises:
        ValueError: if an example of another order declares none (naming the field to add), or a declared
            range is not a name of the example with finite 0 < lo < hi.
    """
    if example is None:
        return SEARCH_SPACE
    from ..design._examples import get_example

    spec = get_example(example)
    if spec.tuning_ranges is None:
        if spec.order == 2:
            return SEARCH_SPACE
        raise ValueError(f"tune: {spec.name} (n = {spec.order}) declares no tuning ranges; add "
                         f"ExampleSpec.tuning_ranges = {{'K': (lo, hi), 'C_i': (lo, hi), 'gamma_i': (lo, hi), ...}} "
                         f"(log-uniform ranges by spec name; a family C_i, pi_i, gamma_i covers every step)")
    defaults = spec.defaults()
    space = {}
    for name, bounds in expand_ranges(spec.tuning_ranges, spec.order).items():
        try:
            lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"tune: {spec.name}'s ExampleSpec.tuning_ranges[{name!r}]: expected (lo, hi), got "
                             f"{bounds!r}") from None
        if name not in defaults:
            raise ValueError(f"tune: {spec.name}'s ExampleSpec.tuning_ranges: {name!r} is not one of its parameters")
        if not (0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"tune: {spec.name}'s ExampleSpec.tuning_ranges[{name!r}] = {bounds!r}: expected "
                             f"finite 0 < lo < hi (a log-uniform range)")
        space[name] = (lo, hi)
    return space


def design_parameters(variant: str, example=None) -> tuple[str, ...]:
    """The parameters of the example's :func:`search_space` (then :data:`EXTRA_SPACE`) that ``variant``'s control
    laws read at its order, in space order: what its parts declare
    (:meth:`~torch_adaptive.design._variants.Design.reads`), less what the variant forces (no_sigma: sigma = 0).

    ``multi_nussbaum`` (§8(c)): K, K_2, C_1, C_2, pi_2, sigma, gamma_s1, gamma_2. The observer-based
    designs: K, C_1, C_2, sigma, gamma_s1, gamma_1, gamma_2, gamma_H, plus pi_2 (DSC filter),
    gamma_S (the W_S network: not with no_delay_comp or exact_hdot), vartheta (the regularised
    inverse (71)), K_2 (nussbaum_last_step), beta (the lambda system: not with no_lambda); the
    delay-robust designs add kappa and rho. At order n the families run over the steps 1..n.
    """
    from ..design._examples import get_example
    from ..design._variants import design_of

    space = search_space(example)  # the example's declared ranges, else SEARCH_SPACE (n = 2)
    order = 2 if example is None else get_example(example).order
    used = set(design_of(variant).reads(order))
    return tuple(name for name in (*space, *EXTRA_SPACE) if name in used)


def unit_samples(n: int, seed: int, method: str = "sobol", dim: int | None = None) -> np.ndarray:
    """(n, D) points in [0, 1)^D over every parameter of :data:`SEARCH_SPACE` (D = 13; ``dim``: another D).

    ``"sobol"``: scrambled Sobol points (``SobolEngine(D, scramble=True, seed=seed)``).
    ``"lhs"``: a Latin hypercube: in each column, one point in each of the n strata, randomly
    placed and permuted by ``numpy.random.default_rng(seed)``.
    """
    if method not in METHODS:
        raise ValueError(f"--method {method!r}: expected one of {list(METHODS)}")
    dim = len(SEARCH_SPACE) if dim is None else int(dim)
    if n <= 0:
        return np.zeros((0, dim))
    if method == "sobol":
        import torch

        engine = torch.quasirandom.SobolEngine(dim, scramble=True, seed=int(seed))
        return engine.draw(n, dtype=torch.float64).numpy()
    rng = np.random.default_rng(int(seed))
    points = np.empty((n, dim))
    for j in range(dim):
        points[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return points


def log_uniform(unit: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """lo * (hi / lo) ** u: log-uniform in [lo, hi] for u uniform in [0, 1]."""
    return lo * (hi / lo) ** unit


def draw_candidates(variant: str, n_samples: int, seed: int, nominal: dict, method: str = "sobol",
                    example=None):
    """The candidate table: column ``candidate`` (0..N-1), then the variant's design parameters.

    Row 0 holds ``nominal``'s values; row i >= 1 the i-th unit point mapped log-uniformly over the example's
    :func:`search_space` (None: :data:`SEARCH_SPACE`).
    """
    import pandas as pd

    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"--samples {n_samples!r}: expected an integer >= 1")
    space = search_space(example)
    names = design_parameters(variant, example)
    unit = unit_samples(n_samples - 1, seed, method, dim=len(space))
    columns = {"candidate": np.arange(n_samples)}
    order = list(space)
    for name in names:
        if name in EXTRA_SPACE:
            continue
        lo, hi = space[name]
        drawn = log_uniform(unit[:, order.index(name)], lo, hi)
        columns[name] = np.concatenate([[float(nominal[name])], drawn])
    extra = [name for name in names if name in EXTRA_SPACE]
    if extra:  # a stream of their own (seed + 1): the shared draws above are those of every other design
        unit = unit_samples(n_samples - 1, seed + 1, method, dim=len(EXTRA_SPACE))
        for name in extra:
            scale, lo, hi = EXTRA_SPACE[name]
            u = unit[:, list(EXTRA_SPACE).index(name)]
            drawn = log_uniform(u, lo, hi) if scale == "log" else lo + (hi - lo) * u
            columns[name] = np.concatenate([[float(nominal[name])], drawn])
    return pd.DataFrame(columns)


# ------------------------------------------------------------------------------------------- objective
@dataclass(frozen=True)
class Objective:
    """What a candidate is scored by (the module docstring).

    Attributes:
        name: ``"nominal"``, ``"mean"``, ``"q<P>"`` or ``"cvar<P>"`` as given (``"q90"``, ``"cvar10"``).
        kind: ``"nominal"``, ``"mean"``, ``"quantile"`` or ``"cvar"``.
        level: P / 100 (the quantile's probability, the CVaR's tail fraction); None otherwise.
        plants: M, the population's plants (1 for ``nominal``).
        seed: the population's seed.
    """

    name: str = "nominal"
    kind: str = "nominal"
    level: float | None = None
    plants: int = 1
    seed: int = 0

    @property
    def population(self) -> bool:
        """Whether the candidates run on a population (every kind but ``nominal``)."""
        return self.kind != "nominal"

    @property
    def metric(self) -> str:
        """The per-plant value: rms_z1 (nominal), rms_z1_late (a population)."""
        return POPULATION_METRIC if self.population else "rms_z1"

    @property
    def column(self) -> str:
        """The objective's column in the ranked table (``rms_z1``, ``q90_rms_z1_late``)."""
        return f"{self.name}_{self.metric}" if self.population else "rms_z1"

    def describe(self) -> str:
        """One phrase for a caption."""
        if not self.population:
            return "rms_z1 on the nominal plant"
        level = f"{self.level:g}" if self.level is not None else ""
        what = {"mean": "the mean",
                "quantile": f"the {self.name[1:]} % quantile (the k-th smallest, k = ceil({level} M))",
                "cvar": f"the CVaR{self.name[4:]} (the mean of the ceil({level} M) largest)"}[self.kind]
        return (f"{what} of {self.metric} (t in [0.75 T, T]) over M = {self.plants} plants of the population (seed "
                f"{self.seed}, plant 0 nominal), a diverged plant counted as +inf")

    def aggregate(self, values) -> float:
        """The objective of one candidate from its per-plant values (+inf for a failed plant).

        Args:
            values: (M,) per-plant values, +inf where the plant failed.
        """
        from ._summary import cvar_worst

        x = np.asarray(values, dtype=float)  # (M,)
        if x.size == 0:
            return math.nan
        if self.kind in ("nominal", "mean"):
            return math.inf if np.isposinf(x).any() else float(x.mean())
        if self.kind == "quantile":
            k = max(1, math.ceil(self.level * x.size - 1e-12))  # inverted empirical CDF: the k-th smallest
            return float(np.sort(x)[k - 1])
        return cvar_worst(x, self.level)  # the mean of the ceil(P M) largest; +inf where one is +inf


OBJECTIVE_HELP = "nominal (default), mean, qP (e.g. q90) or cvarP (e.g. cvar10)"


def parse_objective(name="nominal", plants: int | None = None, seed: int = 0, *, where: str = "--objective",
                    plants_where: str = "--population") -> Objective:
    """The :class:`Objective` of ``--objective`` NAME and ``--population`` M (default :data:`DEFAULT_POPULATION`).

    Raises:
        ValueError: naming ``where`` for an unknown name or a level outside (0, 100]; naming ``plants_where``
            for M < 1, or M given with ``nominal``.
    """
    if not isinstance(name, str):
        raise ValueError(f"{where} {name!r}: expected one of {OBJECTIVE_HELP}")
    text = name.strip().lower()
    if plants is not None and (isinstance(plants, bool) or not isinstance(plants, int) or plants < 1):
        raise ValueError(f"{plants_where} {plants!r}: expected an integer >= 1 (plants of the population)")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"population seed {seed!r}: expected an integer")
    if text == "nominal":
        if plants is not None:
            raise ValueError(f"{plants_where} {plants}: only with a population objective ({where} mean, q90, "
                             f"cvar10, ...); {where} nominal runs the nominal plant alone")
        return Objective()
    match = re.fullmatch(r"(mean|q|cvar)(\d+(?:\.\d+)?)?", text)
    if match is None or (match.group(1) == "mean") != (match.group(2) is None):
        raise ValueError(f"{where} {name!r}: expected one of {OBJECTIVE_HELP}")
    plants = DEFAULT_POPULATION if plants is None else plants
    if match.group(1) == "mean":
        return Objective("mean", "mean", None, plants, seed)
    level = float(match.group(2)) / 100
    if not 0 < level <= 1:
        raise ValueError(f"{where} {name!r}: expected a level P in (0, 100]")
    kind = "quantile" if match.group(1) == "q" else "cvar"
    return Objective(text, kind, level, plants, seed)


@dataclass(frozen=True)
class Constraints:
    """Limits a feasible candidate meets (None: no limit).

    Attributes:
        max_frac_sat: the largest frac_sat (the share of grid points where u is saturated), in [0, 1].
        max_tv: the largest total variation of u, tv_u, >= 0.
    """

    max_frac_sat: float | None = None
    max_tv: float | None = None

    def __post_init__(self) -> None:
        for name, flag, upper in (("max_frac_sat", "--max-frac-sat", 1.0), ("max_tv", "--max-tv", math.inf)):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    0 <= value <= upper and math.isfinite(value)):
                what = "a share in [0, 1]" if upper == 1.0 else "a finite number >= 0"
                raise ValueError(f"{flag} {value!r}: expected {what}")
            object.__setattr__(self, name, float(value))

    def limits(self, objective: Objective) -> dict[str, float]:
        """ranked-table column -> its limit (frac_sat, tv_u; a population's frac_sat_max, tv_u_max)."""
        suffix = "_max" if objective.population else ""
        pairs = (("frac_sat", self.max_frac_sat), ("tv_u", self.max_tv))
        return {f"{name}{suffix}": float(limit) for name, limit in pairs if limit is not None}

    def record(self) -> dict:
        return {k: v for k, v in (("max_frac_sat", self.max_frac_sat), ("max_tv", self.max_tv)) if v is not None}


def constraint_columns(objective: Objective) -> tuple[str, str]:
    """The constraint metrics of the ranked table: (frac_sat, tv_u), a population's (frac_sat_max, tv_u_max)."""
    return ("frac_sat_max", "tv_u_max") if objective.population else ("frac_sat", "tv_u")


def rank_candidates(frame, constraints: Constraints | None = None, objective: Objective | None = None):
    """Rank a scored frame (the module docstring: feasible, infeasible, failed; then objective, failed plants,
    mean over the bounded plants, candidate index).

    Args:
        frame: one row a candidate: ``candidate`` and either ``score`` (the objective, +inf for a failure; a
            population's ``failed_plants``, ``mean_bounded_rms_z1_late``) or, for the nominal objective,
            ``bounded`` and ``rms_z1``; the constraint metrics (:func:`constraint_columns`) where limited.
        constraints: the limits (None: none).
        objective: the objective the frame was scored with (None: nominal).

    Returns:
        The frame sorted, with ``rank`` (1 = best) and ``score`` first, ``feasible`` (bool) and ``status``
        (``"feasible"``, ``"infeasible: frac_sat 0.996 > 0.5"``, ``"failed: ..."``) last.
    """
    objective = objective or Objective()
    constraints = constraints or Constraints()
    frame = frame.copy()
    if "score" not in frame.columns:  # the nominal objective: rms_z1, +inf for a diverged or NaN candidate
        rms = frame["rms_z1"].to_numpy(dtype=float)
        ok = frame["bounded"].astype(bool).to_numpy() & np.isfinite(rms)
        frame["score"] = np.where(ok, rms, math.inf)
    score = frame["score"].to_numpy(dtype=float)
    if "failed_plants" in frame.columns:
        failed = frame["failed_plants"].to_numpy(dtype=float)
    else:
        failed = (~np.isfinite(score)).astype(float)
    status, tier = [], []
    limits = constraints.limits(objective)
    for i in range(len(frame)):
        over = []
        for column, limit in limits.items():
            value = float(frame[column].iloc[i]) if column in frame.columns else math.nan
            if not value <= limit:  # NaN: not measured, not met
                over.append(f"{column} {value:.4g} > {limit:g}")
        if failed[i] > 0 or not np.isfinite(score[i]):
            if objective.population:
                why = f"{int(failed[i])} of {objective.plants} plants diverged or not finite"
            else:
                bounded = bool(frame["bounded"].iloc[i]) if "bounded" in frame.columns else False
                why = f"{objective.metric} not finite" if bounded else "diverged"
            status.append("; ".join([f"failed: {why}", *over]))
            tier.append(2)
        elif over:
            status.append("infeasible: " + "; ".join(over))
            tier.append(1)
        else:
            status.append(STATUS_OK)
            tier.append(0)
    tie = frame.get(f"mean_bounded_{POPULATION_METRIC}")
    keys = {"_tier": tier, "_score": score, "_failed": failed,
            "_tie": np.zeros(len(frame)) if tie is None else tie.to_numpy(dtype=float)}
    ranked = frame.assign(feasible=[t == 0 for t in tier], status=status, **keys)
    ranked = ranked.sort_values(["_tier", "_score", "_failed", "_tie", "candidate"], kind="mergesort",
                                na_position="last").reset_index(drop=True)
    ranked = ranked.drop(columns=list(keys))
    ranked.insert(0, "rank", np.arange(1, len(ranked) + 1))
    score = ranked.pop("score")
    ranked.insert(1, "score", score)
    return ranked


def winner_warnings(ranked, objective: Objective | None = None, threshold: float = BANG_BANG_FRAC_SAT) -> list[str]:
    """Warnings about the winner (rank 1): bang-bang (frac_sat > ``threshold``: it saturates the actuator most of
    the time), infeasible (no candidate met the constraints) or failed (every candidate failed)."""
    objective = objective or Objective()
    if not len(ranked):
        return []
    best = ranked.iloc[0]
    out = []
    status = str(best.get("status", STATUS_OK))
    if status.startswith("failed"):
        out.append(f"every candidate failed; the winner {int(best['candidate'])} {status}")
    elif status.startswith("infeasible"):
        out.append(f"no candidate meets the constraints; the winner {int(best['candidate'])} is {status}")
    column = constraint_columns(objective)[0]
    frac = float(best[column]) if column in best.index else math.nan
    if frac > threshold:
        where = " on its worst bounded plant" if objective.population else ""
        out.append(f"bang-bang winner: candidate {int(best['candidate'])} saturates u {100 * frac:.1f} % of the time"
                   f"{where} ({column} {frac:.3g} > {threshold:g}, the rule frac_sat > {threshold:g}); "
                   f"consider --max-frac-sat")
    return out


# -------------------------------------------------------------------------------------------------- plan
@dataclass
class TuningPlan:
    """A design search, ready to run.

    Attributes:
        example, variant, method, seed: what is searched, how.
        out_dir: ``OUT/<variant>``. run: horizon and step. base: the nominal overrides (config).
        candidates: the candidate table. tasks: its chunks.
        step: the :class:`~torch_adaptive.studies._accuracy.StepChoice` of ``run.dt`` (None: not probed).
        objective: what candidates are scored by. constraints: the limits of a feasible candidate.
        population: a population objective's plants (``plant`` and the sampled columns), else None.
        runs: after :func:`collect_tuning`, a population objective's per-run table (candidate x plant).
    """

    example: str
    variant: str
    method: str
    seed: int
    out_dir: Path
    run: StudyRun
    base: dict
    candidates: object
    tasks: list[ChunkTask] = field(default_factory=list)
    step: object = None  # the accuracy probe's StepChoice (torch_adaptive.studies._accuracy), if the step was probed
    objective: Objective = field(default_factory=Objective)
    constraints: Constraints = field(default_factory=Constraints)
    population: object = None
    config_hash: str = ""
    runs: object = None
    refinement: object = None  # a Refinement (tune --refine): applied by collect_tuning
    budget: object = None  # after a refinement: the plant-step account (refine_candidates)

    @property
    def parameters(self) -> tuple[str, ...]:
        """The searched parameters."""
        return design_parameters(self.variant, self.example)

    @property
    def plants(self) -> int:
        """M: plants a candidate runs on (1: the nominal plant)."""
        return 1 if self.population is None else len(self.population)

    def record(self) -> dict:
        """The ``[tune]`` table of config.toml (the study's settings; what a replay reads)."""
        out = {"samples": len(self.candidates), "method": self.method, "seed": self.seed,
               "parameters": list(self.parameters), "transient": self.run.transient}
        if self.objective.population:
            out.update(objective=self.objective.name, plants=self.objective.plants,
                       population_seed=self.objective.seed)
        out.update(self.constraints.record())
        if self.refinement is not None:
            out["refine"] = self.refinement.record()
        if self.budget is not None:
            out["budget"] = dict(self.budget)
        return out


def check_declarations(example, objective: Objective | None = None) -> None:
    """Name every declaration a search on ``example`` needs and lacks, in one message, before any work:
    ``ExampleSpec.tuning_ranges`` (n != 2), ``ExampleSpec.population`` (the accuracy probe's plants and a
    population objective).

    Raises:
        ValueError: naming the fields to add.
    """
    from ..design._examples import get_example

    spec = get_example(example)
    missing = []
    if spec.tuning_ranges is None and spec.order != 2:
        missing.append("ExampleSpec.tuning_ranges = {'K': (lo, hi), 'C_i': (lo, hi), ...} (log-uniform ranges by "
                       "spec name; a family C_i, pi_i, gamma_i covers every step)")
    if spec.population is None:
        missing.append("ExampleSpec.population = PopulationSpec(scaled=(...plant parameters...), ...) (the "
                       "accuracy probe's plants" + (" and the objective's population" if objective and
                                                    objective.population else "") + ")")
    if missing:
        raise ValueError(f"tune: {spec.name} (n = {spec.order}) lacks what a search needs; add "
                         + "; add ".join(missing))


def plan_tuning(example: str, variant: str, n_samples: int, out_dir, *, seed: int = 0, method: str = "sobol",
                base: dict | None = None, run: StudyRun | None = None, chunk_size: int | None = None,
                workers: int = 1, step=None, objective: Objective | None = None,
                constraints: Constraints | None = None) -> TuningPlan:
    """Draw the candidates (and a population objective's plants) and split the runs into chunks (nothing is
    simulated).

    Args:
        example: a built-in example, a registered one, ``MODULE:ATTR`` or an ExampleSpec.
        variant: a variant of spec §8 (or a registered design).
        n_samples: N (candidate 0 = the example's set).
        out_dir: the search's root ``OUT``; this variant's files go to ``OUT/<variant>``.
        seed, method: of the unit sample.
        base: nominal overrides (spec name -> value) applied to every candidate.
        run: horizon and step (default :func:`~torch_adaptive.studies._sweep.default_run`).
        chunk_size: rows a chunk (default: ceil(rows / workers), at most 128; a population objective's chunks
            hold whole candidates: a multiple of M rows).
        workers: the executor's workers (sets the default chunk size).
        step: the StepChoice that gave ``run.dt`` (recorded in the manifest).
        objective: the objective (default :class:`Objective` ``nominal``).
        constraints: the limits of a feasible candidate (default none).

    Raises:
        ValueError: a missing declaration of the example (:func:`check_declarations`), a bad parameter, a step
            longer than a plant's delay.
    """
    from ..design._examples import build_example, get_example, resolve_parameters
    from ..design._registry import design_name, example_name
    from ._sweep import default_run

    objective = objective or Objective()
    constraints = constraints or Constraints()
    if not isinstance(objective, Objective):
        raise TypeError(f"objective: expected an Objective (parse_objective), got {type(objective).__name__}")
    if not isinstance(constraints, Constraints):
        raise TypeError(f"constraints: expected a Constraints, got {type(constraints).__name__}")
    example, variant = example_name(example), design_name(variant)  # ExampleSpec / Design -> registry names
    spec = get_example(example)
    if spec.order != 2 and spec.tuning_ranges is None or objective.population and spec.population is None:
        check_declarations(example, objective)  # before any work: name what the example must declare
    space = search_space(example)
    run = run or default_run(example)
    base = dict(base or {})
    nominal = resolve_parameters(spec, base)
    build_example(example, variant, batch=1, overrides=base)  # validates names and values before any work
    candidates = draw_candidates(variant, n_samples, seed, nominal, method, example)
    names = design_parameters(variant, example)
    payload = {"space": space, "method": method, "parameters": names}  # the nominal search's hash, as before
    population = None
    if objective.population:
        from ..design._population import population_spec, sample_population
        from ._ablation import check_delays

        population = sample_population(example, objective.plants, objective.seed, nominal, dt=0.0)  # delays as drawn
        check_delays(population["tau"].tolist(), run.dt)
        payload.update(population=population_spec(example).describe(), plants=objective.plants,
                       population_seed=objective.seed, index="run")
    plan = TuningPlan(example, variant, method, seed, Path(out_dir) / variant, run, base, candidates, step=step,
                      objective=objective, constraints=constraints, population=population,
                      config_hash=stable_hash(payload))
    rows = n_samples * plan.plants
    if chunk_size is None:
        chunk_size = max(1, min(128, math.ceil(rows / max(1, workers))))
    if plan.plants > 1:
        chunk_size = plan.plants * max(1, math.ceil(chunk_size / plan.plants))  # whole candidates a chunk
    plan.tasks = candidate_tasks(plan, candidates, run, chunk_size)
    return plan


def candidate_tasks(plan: TuningPlan, table, run: StudyRun, chunk_size: int, *, chunk_dir=None) -> list[ChunkTask]:
    """The chunks that run the candidates of ``table`` (``candidate`` and the searched parameters) under ``plan``'s
    objective: one row a candidate (nominal), or one a candidate and plant, candidate-major (a population)."""
    names = plan.parameters
    sampled_population = [] if plan.population is None else [c for c in plan.population.columns if c != "plant"]
    shared = {k: v for k, v in plan.base.items() if k not in names and k not in sampled_population}
    values = {name: [float(v) for v in table[name]] for name in names}  # (N,) each
    plants = plan.plants
    if plants > 1:  # rows candidate-major: row r = candidate r // M, plant r % M
        values = {name: [v for v in column for _ in range(plants)] for name, column in values.items()}
        for name in sampled_population:
            values[name] = [float(v) for v in plan.population[name]] * len(table)
    index = "candidate" if plants == 1 else "run"
    tasks = []
    for start, stop in split_rows(len(table) * plants, chunk_size):
        tasks.append(ChunkTask(
            study="tune", example=plan.example, variant=plan.variant, index_name=index, start=start, stop=stop,
            run=run, sampled={name: tuple(column[start:stop]) for name, column in values.items()}, base=shared,
            seed=plan.seed, config_hash=plan.config_hash,
            chunk_dir=str(plan.out_dir / "chunks" if chunk_dir is None else chunk_dir)))
    return tasks


# ----------------------------------------------------------------------------------------------- scoring
def score_runs(plan: TuningPlan, frame, candidates=None):
    """The scored (unranked) frame of finished runs: one row a candidate.

    Args:
        plan: the search.
        frame: the chunks' metrics (:func:`~torch_adaptive.studies._sweep.simulate_chunk` rows).
        candidates: the candidate numbers of the rows' candidates in order (None: the rows' own, 0..N-1).

    Returns:
        Nominal: ``candidate``, the parameters and :data:`RANKED_METRICS` (a metric the variant has no signal for is
        NaN). A population: ``candidate``, the parameters, ``score`` and the objective's column, ``plants``,
        ``bounded_plants``, ``failed_plants``, ``bounded`` (all plants), ``bounded_share``, ``frac_sat_max``,
        ``tv_u_max`` (over the bounded plants), ``mean_bounded_rms_z1_late``.
        A population candidate missing some of its runs (a failed chunk) is left out.
    """
    import pandas as pd

    from ._summary import mark_not_applicable

    names = list(plan.parameters)
    if plan.plants == 1:
        frame = frame.copy()
        if candidates is not None:
            frame["candidate"] = [candidates[i] for i in frame["candidate"]]
        keep = ["candidate", *names, *[m for m in RANKED_METRICS if m in frame.columns]]
        return mark_not_applicable(frame[keep], variant=plan.variant)
    plants, objective = plan.plants, plan.objective
    frame = run_table(plan, frame, candidates)
    rows = []
    for number, part in frame.groupby("candidate", sort=True):
        if len(part) != plants:
            continue
        value = part[objective.metric].to_numpy(dtype=float)  # (M,)
        ok = part["bounded"].astype(bool).to_numpy() & np.isfinite(value)
        per_plant = np.where(ok, value, math.inf)  # a failed plant: +inf
        score = objective.aggregate(per_plant)
        row = {"candidate": int(number), **{name: float(part[name].iloc[0]) for name in names},
               "score": score, objective.column: score, "plants": plants, "bounded_plants": int(ok.sum()),
               "failed_plants": int((~ok).sum()), "bounded": bool(ok.all()), "bounded_share": float(ok.mean())}
        for metric in ("frac_sat", "tv_u"):
            x = part[metric].to_numpy(dtype=float)[ok] if metric in part.columns else np.array([])
            row[f"{metric}_max"] = float(x.max()) if x.size else math.nan
        row[f"mean_bounded_{objective.metric}"] = float(value[ok].mean()) if ok.any() else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def run_table(plan: TuningPlan, frame, candidates=None):
    """A population objective's chunk rows as a per-run table: ``candidate``, ``plant`` first (row r = candidate
    r // M, plant r % M; ``candidates`` renumbers the candidates), the parameters and metrics after."""
    from ._summary import mark_not_applicable

    frame = mark_not_applicable(frame.copy(), variant=plan.variant)
    local = frame["run"].to_numpy() // plan.plants
    frame.insert(1, "candidate", local if candidates is None else [candidates[i] for i in local])
    frame.insert(2, "plant", frame.pop("run").to_numpy() % plan.plants)
    return frame.drop(columns=["variant"], errors="ignore")


def collect_tuning(plan: TuningPlan, outcome):
    """The ranked table of a finished search (failed chunks' candidates are missing from it).

    A metric the variant has no signal for is NaN (:func:`~torch_adaptive.studies._summary.not_applicable`).
    """
    frame = outcome.frame_of(plan.tasks)
    if plan.plants > 1:
        plan.runs = run_table(plan, frame)  # population.csv
    ranked = rank_candidates(score_runs(plan, frame), plan.constraints, plan.objective)
    if plan.refinement is not None and len(ranked):
        ranked = refine_candidates(plan, ranked, plan.refinement)  # tune --refine: sets plan.budget
    return ranked


def _parameter_table(plan: TuningPlan, parameters: Sequence[Mapping]):
    """``candidate`` 0..len - 1 and the searched parameters of each set (a name a set lacks: candidate 0's value)."""
    import pandas as pd

    names = plan.parameters
    first = plan.candidates.iloc[0]
    rows = []
    for i, params in enumerate(parameters):
        unknown = [k for k in params if k not in names]
        if unknown:
            raise ValueError(f"parameters[{i}]: {unknown} not searched; expected some of {list(names)}")
        rows.append({"candidate": i, **{name: float(params.get(name, first[name])) for name in names}})
    return pd.DataFrame(rows)


def score_candidates(plan: TuningPlan, parameters: Sequence[Mapping], *, run: StudyRun | None = None,
                     numbers: Sequence[int] | None = None):
    """Score parameter sets outside the sweep, in this process (nothing is written): the hook of a refinement step
    and of the winner's re-run.

    Args:
        plan: the search (example, variant, base, objective, population).
        parameters: one dict a set: searched name -> value (a name it lacks takes candidate 0's value).
        run: the run settings (default ``plan.run``).
        numbers: the candidate number of each set (default 0..len - 1).

    Returns:
        The scored frame (:func:`score_runs`), one row a set, unranked (:func:`rank_candidates` ranks it).

    Raises:
        ValueError: for an empty list or a name that is not a searched parameter.
    """
    import pandas as pd

    from ._sweep import simulate_chunk

    if not len(parameters):
        raise ValueError("parameters: expected at least one parameter set")
    table = _parameter_table(plan, parameters)
    run = run or plan.run
    tasks = candidate_tasks(plan, table, run, chunk_size=max(1, len(table) * plan.plants), chunk_dir=".")
    frame = pd.concat([simulate_chunk(task)[0] for task in tasks], ignore_index=True)
    numbers = list(range(len(table))) if numbers is None else [int(n) for n in numbers]
    return score_runs(plan, frame, candidates=numbers)


# -------------------------------------------------------------------------------------------- refinement
REFINE_METHODS = ("adam",)


@dataclass(frozen=True)
class Refinement:
    """``tune --refine``: gradient refinement of the best feasible candidates (:func:`refine_candidates`).

    Attributes:
        method: ``"adam"`` (:func:`~torch_adaptive.studies._refine.refine`). steps: Adam steps a start (>= 1).
        starts: K, the best feasible candidates refined (>= 1). lr: Adam's rate in log space (> 0).
        temperature: of the smooth maximum (quantile, CVaR objectives), relative to the mean score of the starts.
    """

    method: str = "adam"
    steps: int = 10
    starts: int = 4
    lr: float = 0.05
    temperature: float = 0.1

    def __post_init__(self) -> None:
        if self.method not in REFINE_METHODS:
            raise ValueError(f"--refine {self.method!r}: expected one of {list(REFINE_METHODS)}")
        for flag, value in (("--refine-steps", self.steps), ("--refine-starts", self.starts)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{flag} {value!r}: expected an integer >= 1")
        for flag, value in (("--refine-lr", self.lr), ("refine temperature", self.temperature)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    value > 0 and math.isfinite(value)):
                raise ValueError(f"{flag} {value!r}: expected a finite number > 0")

    def record(self) -> dict:
        return {"method": self.method, "steps": self.steps, "starts": self.starts, "lr": float(self.lr),
                "temperature": float(self.temperature)}


def refinable_parameters(plan: TuningPlan) -> tuple[str, ...]:
    """The searched parameters a gradient refines: per-plant and positive (log space); the others are held."""
    from ..design._examples import get_example
    from ..design._parameters import info_of

    order = get_example(plan.example).order
    out = []
    for name in plan.parameters:
        info = info_of(name, order)
        if info is not None and not info.shared and info.rule in ("positive", "nonnegative"):
            out.append(name)
    return tuple(out)


def run_steps(run: StudyRun) -> int:
    """K = T / dt, the steps of one run."""
    return round(run.t_end / run.dt)


def refine_candidates(plan: TuningPlan, ranked, refinement: Refinement):
    """Refine the K best feasible candidates and add them, re-scored, to the ranked table.

    The surrogate (:func:`~torch_adaptive.studies._refine.refine`) is that of the search's objective on the same
    plants (``plan.population``; the nominal plant for ``nominal``) and the same per-plant value (rms_z1_late for a
    population, rms_z1 after T_tr for ``nominal``): ``mean`` for nominal and mean, a smooth maximum (temperature
    ``refinement.temperature`` x the starts' mean score) for qP and cvarP; a diverged plant enters as 10 x the
    starts' largest score. Each start's best iterate is re-scored by :func:`score_candidates`, the code that scored
    the search (same objective, plants and step), numbered after the search's candidates, and ranked with them by
    :func:`rank_candidates` (constraints included: a refined set that violates one is infeasible there, so it is
    rejected from the feasible tier). Columns added: ``refined`` (bool), ``refined_from`` (the start's candidate,
    -1 for a search row), ``refine_iteration``.

    The account (``plan.budget``, plant-steps = plants x steps of plain forward passes): ``search`` (N M K),
    ``refine`` (the descent: a gradient counted as :data:`~torch_adaptive.studies._refine.GRADIENT_COST` forward
    passes, plus its final plain evaluation), ``rescore`` (K_starts M K), ``total``.

    Returns:
        The new ranked table (the search's rows and the refined ones).
    """
    import pandas as pd

    from ._refine import GRADIENT_COST, refine

    objective = plan.objective
    steps = run_steps(plan.run)
    budget = {"search": len(plan.candidates) * plan.plants * steps, "refine": 0, "rescore": 0,
              "gradient_cost": GRADIENT_COST, "starts": 0}
    feasible = ranked[ranked["feasible"].astype(bool)] if "feasible" in ranked.columns else ranked
    starts = feasible.head(refinement.starts)
    base = ranked.assign(refined=False, refined_from=-1, refine_iteration=0)
    if not len(starts):  # nothing feasible to refine
        budget["total"] = budget["search"]
        plan.budget = budget
        return base
    names = refinable_parameters(plan)
    hold = tuple(name for name in plan.parameters if name not in names)
    scores = starts["score"].to_numpy(dtype=float)  # finite: feasible
    smooth = objective.kind in ("quantile", "cvar")
    result = refine(plan.example, plan.variant,
                    starts=[{name: float(row[name]) for name in plan.parameters} for _, row in starts.iterrows()],
                    names=names, hold=hold, base=plan.base, plants=plan.population, population=1,
                    steps=refinement.steps, lr=refinement.lr, t_end=plan.run.t_end, dt=plan.run.dt,
                    transient=plan.run.transient, metric=objective.metric,
                    objective="smooth_max" if smooth else "mean",
                    temperature=refinement.temperature * max(float(scores.mean()), 1e-12),
                    penalty=10.0 * max(float(scores.max()), 1e-12))
    best = result.best.sort_values("start")
    first = int(ranked["candidate"].max()) + 1
    params = []
    for _, row in best.iterrows():
        start = starts.iloc[int(row["start"])]
        params.append({name: float(row[name]) if name in names else float(start[name]) for name in plan.parameters})
    numbers = list(range(first, first + len(params)))
    scored = score_candidates(plan, params, numbers=numbers)  # the search's own scoring
    scored = scored.assign(refined=True, refined_from=[int(starts.iloc[int(s)]["candidate"]) for s in best["start"]],
                           refine_iteration=[int(i) for i in best["iteration"]])
    old = base.drop(columns=["rank", "feasible", "status"])
    if not objective.population:
        old = old.drop(columns=["score"])  # the nominal score is rank_candidates' own
    frame = pd.concat([old, scored], ignore_index=True)
    budget.update(refine=int(result.plant_steps), rescore=len(params) * plan.plants * steps, starts=len(params))
    budget["total"] = budget["search"] + budget["refine"] + budget["rescore"]
    plan.budget = budget
    return rank_candidates(frame, plan.constraints, objective)


def budget_caption(plan: TuningPlan) -> str:
    """The caption sentence of a refined search's plant-step account ('' without a refinement)."""
    if plan.budget is None or plan.refinement is None:
        return ""
    b, r = plan.budget, plan.refinement
    return (f" Refinement ({r.method}, {r.steps} steps, lr {r.lr:g}) of the {b['starts']} best feasible candidates "
            f"(rows refined = True, re-scored as the search's): plant-steps (plants x RK4 steps of plain forward "
            f"passes) search {b['search']}, refinement {b['refine']} (a gradient counted as {b['gradient_cost']:g} "
            f"forward passes), re-scoring {b['rescore']}, total {b['total']}.")


@dataclass(frozen=True)
class WinnerError:
    """The winner at dt (the sweep's own run) and re-run at dt/2: the change of its objective and constraint metrics.

    Attributes:
        candidate: the winner's number. dt: the search's step (the re-run's dt/2 is half of it).
        column: the objective's column. values: column -> (value at dt, value at dt/2) for the objective and
        the constraint metrics; the value at dt is the sweep's (its ranked row), computed once.
    """

    candidate: int
    dt: float
    column: str
    values: dict

    @property
    def error(self) -> float:
        """|objective(dt) - objective(dt/2)| (inf where one is infinite and they differ)."""
        a, b = self.values[self.column]
        return 0.0 if a == b else abs(a - b)

    @property
    def relative(self) -> float:
        """:attr:`error` / |objective(dt/2)|."""
        b = self.values[self.column][1]
        return self.error / abs(b) if b != 0 and math.isfinite(b) else math.inf

    def caption(self) -> str:
        """The caption sentence."""
        parts = []
        for column, (a, b) in self.values.items():
            parts.append(f"{column} {a:.4g} at dt, {b:.4g} at dt/2")
        return (f"The winner's numerical error (candidate {self.candidate} alone, its run at dt = {self.dt:g} "
                f"against a re-run at dt/2): |change of {self.column}| = {self.error:.2g} (relative "
                f"{self.relative:.2g}); " + "; ".join(parts) + ".")

    def record(self) -> dict:
        """The best.toml / manifest record."""
        return {"error": self.error, "error_rel": self.relative, "error_dt": self.dt,
                "score_half_dt": self.values[self.column][1]}


WINNER_CHUNKS = "winner"  # the winner's dt/2 re-run: OUT/<variant>/chunks/winner/ (resumable like the sweep's)


def winner_tasks(plan: TuningPlan, ranked) -> list[ChunkTask]:
    """The chunk (one, all of the winner's plants) that re-runs the winner (rank 1) at dt/2.

    Stored in ``chunks/winner/`` of the search's folder, so that an interrupted study does not repeat it and
    :func:`run_sweep` can run the winners of several searches side by side on one executor.
    """
    from ._sweep import run_with_step

    best = ranked.iloc[0]
    table = _parameter_table(plan, [{name: float(best[name]) for name in plan.parameters}])
    half = run_with_step(plan.run, 0.5 * plan.run.dt)
    return candidate_tasks(plan, table, half, chunk_size=max(1, plan.plants),
                           chunk_dir=plan.out_dir / "chunks" / WINNER_CHUNKS)


def winner_error(plan: TuningPlan, ranked, outcome=None, *, executor=None) -> WinnerError:
    """The winner (rank 1, and only it) at dt, from the sweep (``ranked``), against a re-run at dt/2.

    Args:
        plan, ranked: the search and its ranked frame (:func:`collect_tuning`).
        outcome: a :class:`~torch_adaptive.studies._sweep.SweepOutcome` holding :func:`winner_tasks`'s chunk
            (a sweep over several searches' winners); None: run it here, on ``executor`` (None: this process).
    """
    from ._sweep import run_sweep

    best = ranked.iloc[0]
    number = int(best["candidate"])
    tasks = winner_tasks(plan, ranked)
    if outcome is None or any(t.key not in outcome.frames for t in tasks):
        outcome = run_sweep(tasks, executor, progress=False, desc=f"tune {plan.example}/{plan.variant}: winner")
        if not outcome.ok:
            raise RuntimeError(f"the winner's re-run at dt/2 failed: {outcome.failures[0][1]}")
    fine = score_runs(plan, outcome.frame_of(tasks), candidates=[number])
    objective = plan.objective
    if "score" not in fine.columns:  # nominal: the score of rank_candidates
        fine = rank_candidates(fine, None, objective)
    column = objective.column if objective.population else "rms_z1"
    values = {}
    for name in (column, *constraint_columns(objective)):
        key = "score" if name == column else name
        values[name] = (float(best[key]), float(fine[key].iloc[0]))
    return WinnerError(number, plan.run.dt, column, values)


def best_config(plan: TuningPlan, ranked, *, error: WinnerError | None = None, warnings: Sequence[str] = ()) -> dict:
    """The best candidate in the configuration layout (``example``, ``variant``, ``[run]``, ``[parameters]``,
    ``[tune]`` the record: candidate, score, objective and constraints, status, warnings, the winner's error).

    ``[parameters]`` holds the searched parameters of the best candidate and the study's other
    nominal overrides, so that ``simulate --config best.toml`` repeats its (nominal plant's) run.
    """
    best = ranked.iloc[0]
    params = {k: float(v) for k, v in plan.base.items() if k not in plan.parameters and v is not None}
    params.update({name: float(best[name]) for name in plan.parameters})
    from ..design._registry import config_text

    record = {"candidate": int(best["candidate"]), "samples": len(plan.candidates), "method": plan.method,
              "seed": plan.seed, "transient": plan.run.transient}
    if plan.objective.population:
        record.update(objective=plan.objective.name, plants=plan.objective.plants,
                      population_seed=plan.objective.seed, score=float(best["score"]))
    else:
        record["score_rms_z1"] = float(best["score"])
    record.update(plan.constraints.record())
    if "status" in best.index:
        record["status"] = str(best["status"])
    if "refined" in best.index:  # tune --refine: the winner is a refined set (of candidate refined_from)
        record["refined"] = bool(best["refined"])
        if bool(best["refined"]):
            record["refined_from"] = int(best["refined_from"])
    if warnings:
        record["warning"] = " | ".join(warnings)
    if error is not None:
        record.update(error.record())
    return {"example": config_text("example", plan.example), "variant": config_text("design", plan.variant),
            "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                    "transient": plan.run.transient, "path": plan.run.path},
            "parameters": params, "tune": record}


def shown_columns(plan: TuningPlan, ranked) -> list[str]:
    """The columns of ranked.md: rank, candidate, the searched parameters, the objective, the constraint metrics,
    the bounded share, and the status where a shown candidate is not feasible; a column NaN throughout is left
    out (the full table is ranked.csv)."""
    objective = plan.objective
    bounded = "bounded_share" if objective.population else "bounded"
    columns = ["rank", "candidate", *plan.parameters, objective.column, *constraint_columns(objective), bounded]
    columns = [c for c in dict.fromkeys(columns) if c in ranked.columns]
    if "refined" in ranked.columns:
        columns.insert(2, "refined")
    if "status" in ranked.columns and (ranked["status"] != STATUS_OK).any():
        columns.append("status")
    out = []
    for c in columns:
        values = ranked[c]
        if values.dtype.kind == "f" and values.isna().all():
            continue
        out.append(c)
    return out


def write_tuning(plan: TuningPlan, ranked, *, top: int = 20, error: WinnerError | None = None,
                 warnings: Sequence[str] | None = None) -> list[tuple[Path, str]]:
    """Write ranked.csv, ranked.md, best.toml (and a population's population.csv); return [(path, description)].

    Args:
        error: the winner's re-run (:func:`winner_error`; None: not measured, and the caption says so).
        warnings: about the winner (default :func:`winner_warnings`).
    """
    import tomli_w

    warnings = winner_warnings(ranked, plan.objective) if warnings is None else list(warnings)
    plan.out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path, best_path = plan.out_dir / "ranked.csv", plan.out_dir / "ranked.md", plan.out_dir / BEST_FILE
    with atomic_target(csv_path) as tmp:
        ranked.to_csv(tmp, index=False, float_format="%.17g")
    written = []
    if plan.runs is not None:
        runs_path = plan.out_dir / POPULATION_FILE
        with atomic_target(runs_path) as tmp:
            plan.runs.to_csv(tmp, index=False, float_format="%.17g")
        written.append((runs_path, f"{plan.example} / {plan.variant}: every candidate on every plant (full precision)"))
    from ._summary import NOT_APPLICABLE, not_applicable, share_text
    from ._table_text import units_line

    columns = shown_columns(plan, ranked)
    shown = ranked.head(top)[columns]
    missing = sorted(m for m in not_applicable(plan.variant) if m in ranked.columns)
    n_ok = int(ranked["bounded"].astype(bool).sum()) if "bounded" in ranked.columns else 0
    objective, constraints = plan.objective, plan.constraints
    feasible = int(ranked["feasible"].sum()) if "feasible" in ranked.columns else len(ranked)
    limits = constraints.limits(objective)
    what = "bounded" if not objective.population else "bounded on all plants"
    caption = (f"Design search, {plan.example} / {plan.variant}: {len(ranked)} candidates ({plan.method}, seed "
               f"{plan.seed}; candidate 0 = the example's set), {what} {share_text(n_ok, len(ranked))} "
               f"(Wilson 95 % interval); objective: {objective.describe()}"
               + ("" if objective.population else f", for t >= {plan.run.transient:g}")
               + f" (T = {plan.run.t_end:g}, dt = {plan.run.dt:g}), lower is better.")
    if limits:
        caption += (f" Constraints: {', '.join(f'{c} <= {v:g}' for c, v in limits.items())}; {feasible} of "
                    f"{len(ranked)} feasible; infeasible candidates rank after the feasible ones, failed ones last "
                    f"(status column).")
    else:
        caption += " Failed candidates rank last."
    if objective.population:
        caption += (f" frac_sat_max, tv_u_max: the largest over a candidate's bounded plants; every run in "
                    f"{POPULATION_FILE}.")
    caption += f" Best {len(shown)} shown; every column in ranked.csv"
    caption += (f" (n/a there: {plan.variant} has no signal for {', '.join(missing)})." if missing else ".")
    if plan.step is not None:
        how = {"given": "given; its error estimated by the accuracy probe on candidate 0",
               "chosen": "chosen by the accuracy probe on candidate 0",
               "fallback": "no probed step met REL on candidate 0: a fallback"}.get(plan.step.source, plan.step.source)
        caption += f" Step dt = {plan.step.dt:g} ({how}, the example's set; REL {plan.step.rel:g}; manifest.json)."
    caption += budget_caption(plan)
    caption += f" {error.caption()}" if error is not None else " The winner's numerical error was not measured."
    for warning in warnings:
        caption += f" WARNING: {warning}."
    metrics = [objective.metric, *("tv_u", "frac_sat")] if objective.population else [
        c for c in columns if c in ("rms_z1", "tv_u", "frac_sat")]
    units = units_line(plan.example, metrics, plan.out_dir)  # docs/method.md#metrics
    shown = shown.assign(**{c: NOT_APPLICABLE for c in columns if c in missing})
    write_text_atomic(md_path, caption + "\n\n" + shown.to_markdown(index=False, floatfmt=".4g") + f"\n\n{units}\n")
    config = best_config(plan, ranked, error=error, warnings=warnings)
    head = "".join(f"# WARNING: {w}\n" for w in warnings)
    write_text_atomic(best_path, head + tomli_w.dumps(_toml_safe(config)))
    how = objective.describe() if objective.population else "rms_z1"
    return [(csv_path, f"{plan.example} / {plan.variant}: every candidate ranked by {how} (full precision)"),
            (md_path, f"{plan.example} / {plan.variant}: the best {len(shown)} candidates"),
            (best_path, f"{plan.example} / {plan.variant}: the best set as a config (simulate --config, "
                        "ablate --tuned)"), *written]


def _toml_safe(value):
    if isinstance(value, dict):
        return {k: _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def load_tuned(tuned_dir, example: str, variants) -> dict[str, dict]:
    """The tuned design parameters of each variant found in ``tuned_dir/<variant>/best.toml``.

    Only the searched parameters (the example's :func:`search_space`, :data:`EXTRA_SPACE`) are taken (the ablation draws
    the plant's).

    Returns:
        variant -> {name: value}; variants without a best.toml are absent.

    Raises:
        ValueError: if ``tuned_dir`` is not a folder, holds no best.toml for any of ``variants``, or a
            best.toml is unreadable or was tuned for another example or variant.
    """
    from ..design._config import load_config
    from ..design._registry import design_name, example_name

    root = Path(tuned_dir)
    if not root.is_dir():
        raise ValueError(f"--tuned {root}: not a folder")
    found: dict[str, dict] = {}
    for variant in variants:
        path = root / variant / BEST_FILE
        if not path.exists():
            continue
        config = load_config(path)
        if example_name(config.get("example", example)) != example:
            raise ValueError(f"--tuned {path}: tuned for {config.get('example')!r}, not {example!r}")
        if design_name(config.get("variant", variant)) != variant:
            raise ValueError(f"--tuned {path}: tuned for variant {config.get('variant')!r}, not {variant!r}")
        params = config.get("parameters", {})
        space = search_space(example)
        found[variant] = {k: float(v) for k, v in params.items() if k in space or k in EXTRA_SPACE}
    if not found:
        raise ValueError(f"--tuned {root}: no <variant>/{BEST_FILE} for any of {list(variants)}")
    return found
