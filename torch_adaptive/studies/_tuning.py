"""Batched random design search (spec §11.1, §12 "Tuned comparison").

N candidate design-parameter sets for one variant of one example:

* candidate 0 is the example's own parameter set (with the configuration applied);
* candidates 1..N-1 are drawn log-uniformly in :data:`SEARCH_SPACE` (spec §12: K, K_2 in
  [0.5, 200], C_i in [0.05, 20], pi_2 in [0.01, 1], sigma in [0.01, 10], gammas in [0.002, 2],
  beta in [0.2, 10], vartheta in [0.1, 5]) from a unit sample over *all* the parameters of the
  space, in its fixed order: a scrambled Sobol sequence (``torch.quasirandom.SobolEngine``,
  seeded) or a Latin hypercube (numpy ``Generator``). A variant uses the columns of the
  parameters it has (:func:`design_parameters`), so two designs searched with the same seed and
  method take identical draws of the parameters they share (the paired searches of spec §12);
* all N run as one batched study, chunked through :func:`~torch_adaptive.studies._sweep.run_sweep`.

Objective (:func:`rank_candidates`): rms_z1 after the transient (spec §9), lower is better; a
candidate that diverged or has no finite rms_z1 scores +inf and is ranked last; ties go to the
lower candidate index.

Outputs of :func:`write_tuning` in ``OUT/<variant>/``: ``ranked.csv`` (every candidate, full
precision), ``ranked.md`` (the best 20), ``best.toml`` (the best set in the configuration layout:
``example``, ``variant``, ``[run]`` T, dt, record_every, transient and path, ``[parameters]``; accepted by
``simulate --config`` and ``ablate --tuned OUT``), the manifest, and the chunk files under ``chunks/``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design._files import atomic_target, write_text_atomic
from ._sweep import ChunkTask, StudyRun, split_rows, stable_hash

SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "K": (0.5, 200.0), "K_2": (0.5, 200.0), "C_1": (0.05, 20.0), "C_2": (0.05, 20.0), "pi_2": (0.01, 1.0),
    "sigma": (0.01, 10.0), "gamma_s1": (0.002, 2.0), "gamma_1": (0.002, 2.0), "gamma_2": (0.002, 2.0),
    "gamma_S": (0.002, 2.0), "gamma_H": (0.002, 2.0), "beta": (0.2, 10.0), "vartheta": (0.1, 5.0),
}
# the delay-robust step 1's parameters (designs with outer = "delay_robust"), drawn from a Sobol stream of their
# own (seed + 1) so that the draws of SEARCH_SPACE stay those of every other design: name -> (scale, lo, hi)
EXTRA_SPACE: dict[str, tuple[str, float, float]] = {"kappa": ("log", 0.1, 10.0), "rho": ("lin", 0.0, 1.0)}
METHODS = ("sobol", "lhs")
RANKED_METRICS = ("bounded", "t_div", "rms_z1", "rms_z1_late", "z1_final", "tv_u", "int_u2", "frac_sat",
                  "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "peak_obs_err", "peak_lam")
BEST_FILE = "best.toml"


def search_space(example=None) -> dict[str, tuple[float, float]]:
    """The log-uniform ranges of a search on ``example``: its ``ExampleSpec.tuning_ranges``, else, for an
    order-2 example (or None), :data:`SEARCH_SPACE`.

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
                         f"ExampleSpec.tuning_ranges = {{'K': (lo, hi), 'C_{spec.order}': (lo, hi), ...}} "
                         f"(log-uniform ranges by spec name)")
    defaults = spec.defaults()
    space = {}
    for name, bounds in dict(spec.tuning_ranges).items():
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
    """The parameters of :data:`SEARCH_SPACE` (then :data:`EXTRA_SPACE`) that ``variant``'s control laws read,
    in space order: what its parts declare (:meth:`~torch_adaptive.design._variants.Design.reads`), less what the
    variant forces (no_sigma: sigma = 0).

    ``multi_nussbaum`` (§8(c)): K, K_2, C_1, C_2, pi_2, sigma, gamma_s1, gamma_2. The observer-based
    designs: K, C_1, C_2, sigma, gamma_s1, gamma_1, gamma_2, gamma_H, plus pi_2 (DSC filter),
    gamma_S (the W_S network: not with no_delay_comp or exact_hdot), vartheta (the regularised
    inverse (71)), K_2 (nussbaum_last_step), beta (the lambda system: not with no_lambda); the
    delay-robust designs add kappa and rho.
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


def rank_candidates(frame):
    """Rank by the objective: rms_z1 (bounded, finite) ascending, then candidate index; others last.

    Returns:
        The frame sorted, with ``rank`` (1 = best) and ``score`` (rms_z1, +inf for failures) first.
    """
    rms = frame["rms_z1"].to_numpy(dtype=float)
    ok = frame["bounded"].astype(bool).to_numpy() & np.isfinite(rms)
    ranked = frame.assign(score=np.where(ok, rms, math.inf))
    ranked = ranked.sort_values(["score", "candidate"], kind="mergesort").reset_index(drop=True)
    ranked.insert(0, "rank", np.arange(1, len(ranked) + 1))
    score = ranked.pop("score")
    ranked.insert(1, "score", score)
    return ranked


@dataclass
class TuningPlan:
    """A design search, ready to run.

    Attributes:
        example, variant, method, seed: what is searched, how.
        out_dir: ``OUT/<variant>``. run: horizon and step. base: the nominal overrides (config).
        candidates: the candidate table. tasks: its chunks.
        step: the :class:`~torch_adaptive.studies._accuracy.StepChoice` of ``run.dt`` (None: not probed).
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

    @property
    def parameters(self) -> tuple[str, ...]:
        """The searched parameters."""
        return design_parameters(self.variant, self.example)


def plan_tuning(example: str, variant: str, n_samples: int, out_dir, *, seed: int = 0, method: str = "sobol",
                base: dict | None = None, run: StudyRun | None = None, chunk_size: int | None = None,
                workers: int = 1, step=None) -> TuningPlan:
    """Draw the candidates and split them into chunks (nothing is simulated).

    Args:
        example: ``"example1"`` or ``"example2"``.
        variant: a variant of spec §8.
        n_samples: N (candidate 0 = the example's set).
        out_dir: the search's root ``OUT``; this variant's files go to ``OUT/<variant>``.
        seed, method: of the unit sample.
        base: nominal overrides (spec name -> value) applied to every candidate.
        run: horizon and step (default :func:`~torch_adaptive.studies._sweep.default_run`).
        chunk_size: candidates a chunk (default: ceil(N / workers), at most 128).
        workers: the executor's workers (sets the default chunk size).
        step: the StepChoice that gave ``run.dt`` (its accuracy line goes into the caption and manifest).
    """
    from ..design._examples import build_example, get_example, resolve_parameters
    from ..design._registry import design_name, example_name
    from ._sweep import default_run

    example, variant = example_name(example), design_name(variant)  # ExampleSpec / Design -> registry names
    space = search_space(example)  # before any work: an example of order > 2 must declare its ranges
    run = run or default_run(example)
    base = dict(base or {})
    nominal = resolve_parameters(get_example(example), base)
    build_example(example, variant, batch=1, overrides=base)  # validates names and values before any work
    candidates = draw_candidates(variant, n_samples, seed, nominal, method, example)
    if chunk_size is None:
        chunk_size = max(1, min(128, math.ceil(n_samples / max(1, workers))))
    out = Path(out_dir) / variant
    config_hash = stable_hash({"space": space, "method": method, "parameters": design_parameters(variant, example)})
    plan = TuningPlan(example, variant, method, seed, out, run, base, candidates, step=step)
    shared = {k: v for k, v in base.items() if k not in plan.parameters}
    for start, stop in split_rows(n_samples, chunk_size):
        rows = candidates.iloc[start:stop]
        plan.tasks.append(ChunkTask(
            study="tune", example=example, variant=variant, index_name="candidate", start=start, stop=stop,
            run=run, sampled={name: tuple(rows[name].tolist()) for name in plan.parameters}, base=shared,
            seed=seed, config_hash=config_hash, chunk_dir=str(out / "chunks")))
    return plan


def collect_tuning(plan: TuningPlan, outcome):
    """The ranked table of a finished search (failed chunks' candidates are missing from it).

    A metric the variant has no signal for is NaN (:func:`~torch_adaptive.studies._summary.not_applicable`).
    """
    from ._summary import mark_not_applicable

    frame = outcome.frame_of(plan.tasks)
    keep = ["candidate", *plan.parameters, *[m for m in RANKED_METRICS if m in frame.columns]]
    return rank_candidates(mark_not_applicable(frame[keep], variant=plan.variant))


def best_config(plan: TuningPlan, ranked) -> dict:
    """The best candidate in the configuration layout (``example``, ``variant``, ``[run]``, ``[parameters]``).

    ``[parameters]`` holds the searched parameters of the best candidate and the study's other
    nominal overrides, so that ``simulate --config best.toml`` repeats its run.
    """
    best = ranked.iloc[0]
    params = {k: float(v) for k, v in plan.base.items() if k not in plan.parameters and v is not None}
    params.update({name: float(best[name]) for name in plan.parameters})
    from ..design._registry import config_text

    return {"example": config_text("example", plan.example), "variant": config_text("design", plan.variant),
            "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                    "transient": plan.run.transient, "path": plan.run.path},
            "parameters": params,
            "tune": {"candidate": int(best["candidate"]), "score_rms_z1": float(best["score"]),
                     "samples": len(plan.candidates), "method": plan.method, "seed": plan.seed,
                     "transient": plan.run.transient}}


def write_tuning(plan: TuningPlan, ranked, *, top: int = 20) -> list[tuple[Path, str]]:
    """Write ranked.csv, ranked.md and best.toml; return [(path, one-line description)]."""
    import tomli_w

    plan.out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path, best_path = plan.out_dir / "ranked.csv", plan.out_dir / "ranked.md", plan.out_dir / BEST_FILE
    with atomic_target(csv_path) as tmp:
        ranked.to_csv(tmp, index=False, float_format="%.17g")
    from ._summary import NOT_APPLICABLE, not_applicable, share_text
    from ._table_text import units_line

    shown = ranked.head(top)
    missing = [m for m in shown.columns if m in not_applicable(plan.variant)]
    shown = shown.assign(**{m: NOT_APPLICABLE for m in missing})
    n_ok = int((np.isfinite(ranked["score"].to_numpy(dtype=float))).sum())
    caption = (f"Design search, {plan.example} / {plan.variant}: {len(ranked)} candidates ({plan.method}, seed "
               f"{plan.seed}; candidate 0 = the example's set), bounded {share_text(n_ok, len(ranked))} "
               f"(Wilson 95 % interval); ranked by rms_z1 for t >= {plan.run.transient:g} (T = {plan.run.t_end:g}, "
               f"dt = {plan.run.dt:g}). Best {len(shown)} shown"
               + (f"; n/a: {plan.variant} has no signal for {', '.join(missing)}." if missing else "."))
    if plan.step is not None:
        caption += f" Step: {plan.step.caption()} (candidate 0)."
    units = units_line(plan.example, list(shown.columns), plan.out_dir)  # docs/method.md#metrics
    write_text_atomic(md_path, caption + "\n\n" + shown.to_markdown(index=False, floatfmt=".4g") + f"\n\n{units}\n")
    config = best_config(plan, ranked)
    write_text_atomic(best_path, tomli_w.dumps(_toml_safe(config)))
    return [(csv_path, f"{plan.example} / {plan.variant}: every candidate ranked by rms_z1 (full precision)"),
            (md_path, f"{plan.example} / {plan.variant}: the best {len(shown)} candidates"),
            (best_path, f"{plan.example} / {plan.variant}: the best set as a config (simulate --config, "
                        "ablate --tuned)")]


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
