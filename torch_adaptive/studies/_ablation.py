"""Population ablations: every variant of spec §8 over the same random population of plants.

:func:`plan_ablation` draws the population once (:mod:`~torch_adaptive.design._population`;
plant 0 is the nominal plant, so its row equals ``simulate``'s for the same variant and dt) and
splits it, for each variant, into chunks for :func:`~torch_adaptive.studies._sweep.run_sweep`.
:func:`collect_ablation` assembles the per-plant long table and :func:`write_ablation` writes:

* ``per_plant.csv``: one row a (variant, plant): the sampled parameters and every metric of spec §9;
* ``summary.{md,csv,tex}``: a row a variant: failure rate, mean ± std over the bounded plants of the
  main metrics (among bounded, with their n), failure rates with Wilson 95 % intervals, CVaR of rms_z1
  over the worst 10 % of all plants, a diverged plant counted as +inf (:mod:`~torch_adaptive.studies._summary`);
* ``figures/box_<metric>.png`` (a box plot a main metric across variants, bounded plants) and
  ``figures/nominal_trajectories.png`` (the nominal plant under every variant).

With ``tuned`` (variant -> design parameters, e.g. from ``tune``'s ``best.toml``) each variant runs
with its own tuned set; the population (plant parameters, initial states, delays) is the same.

The step must not exceed any plant's delay (spec §7: tau >= dt): :func:`plan_ablation` refuses such a
step before any work (:func:`check_delays`), so every plant runs with its delay as drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..design._files import atomic_target
from ..design._population import population_spec, sample_population
from ._summary import MAIN_METRICS, format_summary, population_caption, summarize_population, write_tables
from ._sweep import ChunkTask, StudyRun, default_run, read_trajectory, split_rows, stable_hash

DEFAULT_PLANTS = 64
DEFAULT_CHUNK = 64


@dataclass
class AblationPlan:
    """An ablation, ready to run.

    Attributes:
        example: the example. variants: the variants, in table order. seed: the population's seed.
        out_dir: the output folder. run: horizon and step.
        overrides: the nominal overrides of every variant (configuration: ``--config``, ``--set``).
        variant_params: variant -> the overrides it runs with (``overrides`` less the sampled
            parameters, then its tuned set).
        population: the sampled table (column ``plant`` and the sampled parameters).
        tasks: variant -> its chunks.
        tuned: variant -> its tuned design set.
        step: the :class:`~torch_adaptive.studies._accuracy.StepChoice` of ``run.dt`` (None: not probed).
    """

    example: str
    variants: list[str]
    seed: int
    out_dir: Path
    run: StudyRun
    overrides: dict
    variant_params: dict
    population: object
    tasks: dict = field(default_factory=dict)
    tuned: dict = field(default_factory=dict)
    step: object = None  # the accuracy probe's StepChoice (torch_adaptive.studies._accuracy), if the step was probed

    @property
    def all_tasks(self) -> list[ChunkTask]:
        """Every chunk of every variant."""
        return [t for v in self.variants for t in self.tasks[v]]

    def describe(self) -> dict:
        """The study's settings for the manifest (``[ablation]`` table)."""
        from ..design._registry import config_text

        return {"variants": [config_text("design", v) for v in self.variants], "plants": len(self.population),
                "seed": self.seed,
                "transient": self.run.transient, "path": self.run.path,
                "population": population_spec(self.example).describe(),
                "tuned": {v: dict(p) for v, p in self.tuned.items()}}


def plan_ablation(example: str, out_dir, *, variants=None, n_plants: int = DEFAULT_PLANTS, seed: int = 0,
                  base: dict | None = None, tuned: dict | None = None, run: StudyRun | None = None,
                  chunk_size: int = DEFAULT_CHUNK, step=None) -> AblationPlan:
    """Draw the population and split each variant's run into chunks (nothing is simulated).

    Args:
        example: ``"example1"``, ``"example2"``, a registered name, ``MODULE:ATTR`` or an ExampleSpec (it must
            declare ``population``).
        out_dir: the output folder (chunks under ``chunks/<variant>/``).
        variants: names of spec §8, registered designs, ``MODULE:ATTR`` or named :class:`Design` objects
            (default: all of spec §8, in the order of :data:`~torch_adaptive.design._variants.VARIANTS`).
        n_plants: N >= 1.
        seed: the population's seed.
        base: nominal overrides (spec name -> value), e.g. from ``--config`` / ``--set``.
        tuned: variant -> design overrides applied on top of ``base`` for that variant.
        run: horizon and step (default :func:`~torch_adaptive.studies._sweep.default_run`).
        chunk_size: plants a chunk.
        step: the StepChoice that gave ``run.dt`` (its accuracy line goes into the captions and manifest).

    Raises:
        ValueError: for an unknown variant, N < 1, chunk size < 1, a parameter the example rejects, or a
            step ``run.dt`` longer than the delay of a plant (:func:`check_delays`).
    """
    from ..design._examples import build_example, get_example, resolve_parameters
    from ..design._registry import design_name, example_name
    from ..design._variants import DESIGNS, VARIANTS

    example = example_name(example)  # an ExampleSpec or MODULE:ATTR -> its registry name
    # default: spec §8's; any registered design, a Design (registered by its name) or MODULE:ATTR
    variants = list(VARIANTS) if variants is None else [design_name(v) for v in variants]
    unknown = [v for v in variants if v not in DESIGNS]
    if unknown:
        raise ValueError(f"--variants: unknown variant(s) {unknown}; expected some of {list(DESIGNS)}")
    if not variants:
        raise ValueError("--variants: expected at least one variant")
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"--chunk-size {chunk_size!r}: expected an integer >= 1")
    run = run or default_run(example)
    base = dict(base or {})
    tuned = dict(tuned or {})
    nominal = resolve_parameters(get_example(example), base)
    population = sample_population(example, n_plants, seed, nominal, dt=0.0)  # the delays as drawn, no floor
    check_delays(population["tau"].tolist(), run.dt)
    sampled_names = [c for c in population.columns if c != "plant"]
    per_variant = {}
    for variant in variants:
        params = {k: v for k, v in base.items() if k not in sampled_names}
        params.update(tuned.get(variant, {}))
        build_example(example, variant, batch=1, overrides=params)  # validate before any work
        per_variant[variant] = params
    out = Path(out_dir)
    config_hash = stable_hash({"population": population_spec(example).describe(), "index": "plant"})
    plan = AblationPlan(example, variants, seed, out, run, base, per_variant, population, tuned=tuned, step=step)
    ranges = split_rows(n_plants, chunk_size)
    for variant in variants:
        plan.tasks[variant] = [
            ChunkTask(study="ablation", example=example, variant=variant, index_name="plant", start=start,
                      stop=stop, run=run, base=per_variant[variant],
                      sampled={name: tuple(population[name].iloc[start:stop].tolist()) for name in sampled_names},
                      seed=seed, config_hash=config_hash, chunk_dir=str(out / "chunks" / variant),
                      keep_trajectory=True)
            for start, stop in ranges]
    return plan


def check_delays(delays, dt: float) -> None:
    """Refuse a step longer than a plant's delay, before any work (spec §7: the simulator needs tau >= dt).

    Args:
        delays: tau of every plant, plant 0 (nominal) first (:func:`population_delays`).
        dt: the study's step.

    Raises:
        ValueError: naming dt, how many plants are too short, the shortest one and the largest usable step.
    """
    from ..base._grid import GRID_TOLERANCE

    delays = [float(t) for t in delays]
    short = [(i, tau) for i, tau in enumerate(delays) if tau < dt * (1 - GRID_TOLERANCE)]
    if not short:
        return
    index, tau = min(short, key=lambda item: item[1])
    which = "plant 0, the nominal plant" if index == 0 else f"plant {index}"
    raise ValueError(f"--dt {dt:g}: longer than the delay of {len(short)} of the {len(delays)} plants (shortest: "
                     f"{which}, tau = {tau:.6g}); the simulator needs tau >= dt (spec §7): use a step dt <= "
                     f"{min(delays):.6g}")


def probe_variant(variants) -> str:
    """The variant whose step is probed for an ablation: ``proposed`` if it is run, else the first."""
    variants = list(variants)
    return "proposed" if "proposed" in variants else variants[0]


def population_delays(example: str, n_plants: int, seed: int, base: dict | None = None) -> list[float]:
    """tau of every plant of the population (as drawn, before any floor: the accuracy rules need tau >= dt)."""
    from ..design._examples import get_example, resolve_parameters

    nominal = resolve_parameters(get_example(example), dict(base or {}))
    return [float(t) for t in sample_population(example, n_plants, seed, nominal, dt=0.0)["tau"]]


def collect_ablation(plan: AblationPlan, outcome):
    """The per-plant long table (variant, plant, sampled parameters, metrics) of a finished sweep."""
    return outcome.frame_of(plan.all_tasks)


def nominal_trajectories(plan: AblationPlan, frame=None) -> dict:
    """variant -> the recorded series of plant 0 (variants whose first chunk failed are absent).

    With ``frame`` (the per-plant table), a diverged nominal plant's series is cut at its t_div
    (the simulator freezes it there).
    """
    import math

    out = {}
    for variant in plan.variants:
        series = read_trajectory(plan.tasks[variant][0])
        if series is None:
            continue
        if frame is not None:
            row = frame[(frame["variant"] == variant) & (frame["plant"] == 0)]
            t_div = float(row["t_div"].iloc[0]) if len(row) else math.nan
            if math.isfinite(t_div):
                series = series[series["t"] <= t_div]
        out[variant] = series
    return out


def missing_rows_note(plan: AblationPlan, frame) -> str:
    """``""``, or the caption's note of the plants without a result (their chunks failed), a variant at a time:
    a summary that rests on fewer plants than the population says so."""
    counts = frame["variant"].value_counts() if len(frame) else {}
    n = len(plan.population)
    short = {v: n - int(counts.get(v, 0)) for v in plan.variants if int(counts.get(v, 0)) < n}
    if not short:
        return ""
    parts = ", ".join(f"{v}: {k} of {n}" for v, k in short.items())
    return (f"; results missing (failed chunks, see failures.txt) for {parts} plants: those rows rest on the "
            "remaining plants only")


def write_ablation(plan: AblationPlan, frame, *, figures: bool = True) -> list[tuple[Path, str]]:
    """Write the per-plant table, the summary (md/csv/tex) and the figures; return [(path, description)]."""
    from ._table_text import table_labels, table_notes

    out = plan.out_dir
    out.mkdir(parents=True, exist_ok=True)
    written: list[tuple[Path, str]] = []
    per_plant = out / "per_plant.csv"
    with atomic_target(per_plant) as tmp:  # a temporary name, then renamed (design/_files.py)
        frame.to_csv(tmp, index=False, float_format="%.17g")
    n = len(plan.population)
    what = f"{plan.example}, {n} plants (seed {plan.seed}), T = {plan.run.t_end:g}, dt = {plan.run.dt:g}"
    written.append((per_plant, f"{what}: every metric of every plant under every variant (long format)"))
    if len(frame):
        summary = summarize_population(frame)
        display = format_summary(summary, labels=table_labels())
        caption = population_caption(plan.example, n, plan.seed, t_end=plan.run.t_end, dt=plan.run.dt,
                                     transient=plan.run.transient, tuned=bool(plan.tuned))
        caption += missing_rows_note(plan, frame)
        notes = table_notes(plan.example, summary["variant"], MAIN_METRICS, out)
        paths = write_tables(summary, display, out / "summary", caption, step=plan.step, notes=notes)
        written.append((paths["md"], f"{what}: summary a variant (mean ± std, failure rate, CVaR); "
                                     ".csv / .tex beside it"))
    if figures and len(frame):
        from ._figures import nominal_trajectory_plot, population_boxplots

        for metric, path in population_boxplots(frame, MAIN_METRICS, out / "figures", plan.variants,
                                                title=plan.example).items():
            written.append((path, f"{plan.example}: box plot of {metric} across variants (bounded plants)"))
        from ..design._examples import get_example

        trajectories = nominal_trajectories(plan, frame)
        if trajectories:
            path = nominal_trajectory_plot(trajectories, out / "figures" / "nominal_trajectories.png",
                                           title=f"{plan.example}: nominal plant under each variant (cut at t_div)",
                                           time_label=get_example(plan.example).time_label)
            written.append((path, f"{plan.example}: y, u and zeta of the nominal plant under each variant"))
    return written
