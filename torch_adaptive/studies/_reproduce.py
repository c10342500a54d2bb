"""The pipeline of ``torch-adaptive reproduce`` below the command line: the sizes of each mode
(:data:`FULL`, :data:`QUICK`), the step probes (:func:`step_requests`, :func:`choose_steps`), the plans of every
study (:func:`plan_studies`), the one sweep that runs them and the writing of their outputs (:func:`studies_step`,
:func:`tuned_population_step`), and the records of the index (:class:`Step`). The command
(:mod:`torch_adaptive.commands.reproduce`) adds the examples' report, the verdicts, the benchmarks and the index.

Nothing here imports torch at import time.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ._reproduction import QUICK_HORIZONS

EXAMPLES = ("example1", "example2")


TUNED_DESIGNS = ("proposed", "multi_nussbaum")


@dataclass(frozen=True)
class ReproduceSettings:
    """Sizes of the studies of one mode.

    Attributes:
        plants: population size of each ablation. samples: candidates of each design search.
        horizons: example -> T (None: the example's own).
        tune_chunk: candidates a chunk.
        margin_plants, margin_grids: plants a cell and the grids of the margin maps (``torch-adaptive margins``).
        search_repeats: the paired design searches are repeated with this many more seeds (same sizes), so
            that the verdict on the tuned comparison says how much it moves between searches.
    """

    plants: int
    samples: int
    horizons: dict = field(default_factory=dict)
    tune_chunk: int = 128
    margin_plants: int = 16
    margin_grids: dict = field(default_factory=dict)  # example -> (scales, limits) as LO:HI:N (default: the command's)
    search_repeats: int = 2  # design searches repeated with seeds seed + 1 .. seed + repeats (the verdicts' spread)


FULL = ReproduceSettings(plants=64, samples=256, horizons={"example1": None, "example2": None})


QUICK = ReproduceSettings(plants=4, samples=8, horizons=dict(QUICK_HORIZONS), margin_plants=2,
                          margin_grids={"example1": ("0.125:1:2", "10:100:2"), "example2": ("0.5:2:2", "10:40:2")},
                          search_repeats=1)


MARGIN_DESIGNS = ("delay_robust",)  # margin-map designs besides proposed, where registered


@dataclass
class Step:
    """One step's record for the index: name, status, wall time (None: shared), [(path, description)], and
    lines of text for its section (``details``)."""

    name: str
    status: str = "ok"
    wall_s: float | None = 0.0
    entries: list = field(default_factory=list)
    note: str = ""
    details: list = field(default_factory=list)


def step_requests(settings: ReproduceSettings, *, seed: int, accuracy: float, quick: bool) -> dict:
    """The step probes of a reproduce run, validated (nothing is simulated).

    Returns:
        (``"study"``, example) -> keyword arguments of :func:`~torch_adaptive.studies._accuracy.choose_step` for the
        studies (the ablation's population delays included), and (``"report"``, example) -> those of the
        examples' report where its horizon or transient differs from the studies' (quick mode).
    """
    from ..design._examples import get_example
    from ._ablation import population_delays
    from ._accuracy import check_request
    from ._margins import DEFAULT_GRIDS, parse_axis
    from ._reproduction import report_horizons
    from ._sweep import STUDY_DT, study_transient

    requests = {}
    report = report_horizons(quick)
    for example in EXAMPLES:
        spec = get_example(example)
        t_end = settings.horizons.get(example) or spec.t_end
        transient = study_transient(spec.transient, t_end)
        delays = population_delays(example, settings.plants, seed)
        scales, _ = settings.margin_grids.get(example) or DEFAULT_GRIDS[example]
        margin_delays = population_delays(example, settings.margin_plants, seed)
        delays += [scale * tau for scale in parse_axis(scales, "tau scales") for tau in margin_delays]
        requests[("study", example)] = dict(example=example, variant="proposed", overrides={}, t_end=t_end,
                                            transient=transient, rel=accuracy, delays=delays,
                                            fallback_dt=STUDY_DT[example], out_of_reach_stops=False)
        if report[example] != (t_end, transient):
            requests[("report", example)] = dict(example=example, variant="proposed", overrides={},
                                                 t_end=report[example][0], transient=report[example][1],
                                                 rel=accuracy, fallback_dt=spec.dt)
    for kwargs in requests.values():
        check_request(kwargs["example"], kwargs["overrides"], kwargs["t_end"], kwargs["transient"], kwargs["rel"],
                      delays=kwargs.get("delays", ()))
    return requests


def _choose_step_quietly(kwargs: dict):
    """:func:`~torch_adaptive.studies._accuracy.choose_step` for an executor (its fallback warning is reported by the
    caller)."""
    import warnings

    from ._accuracy import AccuracyWarning, choose_step

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AccuracyWarning)
        return choose_step(**kwargs)


def choose_steps(requests: dict, executor_kind: str, workers: int) -> tuple[dict, Step]:
    """Step 0: every probe of :func:`step_requests`, in parallel on an executor; (key -> StepChoice, the Step)."""
    from ._sweep import open_executor

    step = Step("step choice (numerical accuracy)")
    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        futures = {key: executor.submit(_choose_step_quietly, kwargs) for key, kwargs in requests.items()}
        choices = {key: future.result() for key, future in futures.items()}
    step.wall_s = time.perf_counter() - started
    notes = []
    for (use, example), choice in choices.items():
        what = f"{example} ({'studies' if use == 'study' else 'examples report'})"
        line = f"{what}: {choice.caption()} [probe: {choice.probe_steps} steps of {choice.probe_plants} plants, " \
               f"{choice.probe_wall_s:.0f} s]"
        print(f"reproduce: {line}", flush=True)
        if not choice.meets:
            print(f"reproduce: warning: {what}: no step meets the requested accuracy {choice.rel:g}",
                  file=sys.stderr)
        step.details.append(line)
        notes.append(f"{what} dt = {choice.dt:g}" + ("" if choice.meets else " (accuracy not met)"))
    step.note = "; ".join(notes)
    return choices, step


@dataclass
class StudyPlans:
    """Every study of a reproduce run: ablations and design searches, planned (not run)."""

    ablations: dict = field(default_factory=dict)  # example -> AblationPlan
    tunings: dict = field(default_factory=dict)  # example -> {design: TuningPlan}
    margins: dict = field(default_factory=dict)  # example -> MarginPlan
    repeats: dict = field(default_factory=dict)  # (example, seed) -> {design: TuningPlan}, the repeated searches

    @property
    def tasks(self) -> list:
        """Every chunk of every study."""
        tasks = [t for plan in self.ablations.values() for t in plan.all_tasks]
        tasks += [t for plans in self.tunings.values() for plan in plans.values() for t in plan.tasks]
        tasks += [t for plan in self.margins.values() for t in plan.all_tasks]
        tasks += [t for plans in self.repeats.values() for plan in plans.values() for t in plan.tasks]
        return tasks


def plan_studies(out: Path, settings: ReproduceSettings, *, seed: int, workers: int,
                 steps: dict | None = None) -> StudyPlans:
    """Plan the ablations and the paired searches of both examples.

    Args:
        steps: (``"study"``, example) -> the StepChoice of its studies (None: the study's default step).
    """
    from ._ablation import plan_ablation
    from ._margins import DEFAULT_GRIDS, MarginGrid, parse_axis, plan_margins
    from ._sweep import default_run, run_with_step
    from ._tuning import plan_tuning

    plans = StudyPlans()
    for example in EXAMPLES:
        run = default_run(example, t_end=settings.horizons.get(example))
        step = (steps or {}).get(("study", example))
        if step is not None:
            run = run_with_step(run, step.dt)
        plans.ablations[example] = plan_ablation(example, out / "ablation" / example, n_plants=settings.plants,
                                                 seed=seed, run=run, chunk_size=settings.plants, step=step)
        plans.tunings[example] = {
            design: plan_tuning(example, design, settings.samples, out / "tuning" / example, seed=seed, run=run,
                                chunk_size=min(settings.tune_chunk, settings.samples), workers=workers, step=step)
            for design in TUNED_DESIGNS + robust_designs(example)}
        for extra in range(1, settings.search_repeats + 1):
            plans.repeats[(example, seed + extra)] = {
                design: plan_tuning(example, design, settings.samples,
                                    out / "tuning" / example / f"seed_{seed + extra}", seed=seed + extra, run=run,
                                    chunk_size=min(settings.tune_chunk, settings.samples), workers=workers, step=step)
                for design in TUNED_DESIGNS}
        scales, limits = settings.margin_grids.get(example) or DEFAULT_GRIDS[example]
        grid = MarginGrid(parse_axis(scales, "tau scales"), parse_axis(limits, "actuator limits"))
        plans.margins[example] = plan_margins(example, out / "margins" / example, variants=margin_variants(example),
                                              grid=grid, n_plants=settings.margin_plants, seed=seed, run=run,
                                              step=step)
    return plans


def robust_designs(example: str) -> tuple[str, ...]:
    """The delay-robust designs searched beside the paper's on ``example`` (Example 1, where registered)."""
    from ..design._variants import DESIGNS

    return tuple(name for name in MARGIN_DESIGNS if name in DESIGNS) if example == "example1" else ()


def tuned_population_step(out: Path, plans: StudyPlans, settings: ReproduceSettings, executor_kind: str,
                          workers: int, *, seed: int, command=None) -> Step:
    """Step 2c: the tuned sets of the paper's and the delay-robust design on the Example 1 population.

    The best set of each design's search (``tuning/example1/<design>/best.toml``) runs on the ablation's
    population (same plants, seed and step): ``ablation/example1_tuned/``, one more sweep.
    """
    from ._ablation import plan_ablation
    from ._pipeline import finish_ablation
    from ._sweep import open_executor, run_sweep
    from ._tuning import load_tuned

    step = Step("tuned designs on the example1 population")
    designs = ["proposed", *robust_designs("example1")]
    started = time.perf_counter()
    try:
        tuned = load_tuned(out / "tuning" / "example1", "example1", designs)
        base = plans.ablations["example1"]
        plan = plan_ablation("example1", out / "ablation" / "example1_tuned", variants=list(tuned),
                             n_plants=settings.plants, seed=seed, run=base.run, chunk_size=settings.plants,
                             step=base.step, tuned=tuned)
        with open_executor(executor_kind, workers) as executor:
            outcome = run_sweep(plan.all_tasks, executor, desc="reproduce: tuned designs on the population")
        code, written = finish_ablation(plan, outcome, started, command=command, quiet=True)
        step.status = "ok" if code == 0 else "failed"
        step.entries = written
    except Exception as err:  # noqa: BLE001 - reported in the index
        step.status, step.note = "failed", " ".join(f"{type(err).__name__}: {err}".split())
        print(f"reproduce: the tuned-population step failed: {step.note}", file=sys.stderr)
    step.wall_s = time.perf_counter() - started
    return step


def margin_variants(example: str) -> list[str]:
    """The designs of an example's margin map: the paper's, and on Example 1 each delay-robust design registered."""
    return ["proposed", *robust_designs(example)]


def winner_sweep(searches: list, outcome, executor) -> tuple[dict, object]:
    """The winners of all searches re-run at dt/2 side by side, in one sweep on ``executor``.

    Returns:
        (id(plan) -> its ranked frame, for the searches whose chunks all finished; the winners' sweep outcome,
        whose failed chunks are re-run, and reported, by :func:`winner_error`).
    """
    from ._sweep import run_sweep
    from ._tuning import collect_tuning, winner_tasks

    ranked_of, tasks = {}, []
    for plan in searches:
        if any(task.key not in outcome.frames for task in plan.tasks):
            continue  # a failed chunk: finish_tuning reports it
        ranked = collect_tuning(plan, outcome)
        if len(ranked):
            ranked_of[id(plan)] = ranked
            tasks += winner_tasks(plan, ranked)
    winners = run_sweep(tasks, executor, desc="reproduce: each search's winner at dt/2")
    return ranked_of, winners


def studies_step(plans: StudyPlans, executor_kind: str, workers: int, *, command=None) -> list[Step]:
    """Step 2: run every chunk in one sweep, then write each study's outputs and the comparisons."""
    from ._pipeline import finish_ablation, finish_margins, finish_tuning
    from ._sweep import open_executor, read_csv_exact, run_sweep

    started = time.perf_counter()
    searches = [plan for group in (*plans.tunings.values(), *plans.repeats.values()) for plan in group.values()]
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plans.tasks, executor, desc="reproduce: ablations and design searches")
        for task, message, _ in outcome.failures:
            print(f"reproduce: chunk {task.study} {task.example}/{task.variant} rows {task.start}..{task.stop - 1} "
                  f"failed: {message}", file=sys.stderr)
        ranked_of, winners = winner_sweep(searches, outcome, executor)  # the winners at dt/2, side by side
    sweep_wall = time.perf_counter() - started
    steps = []
    for example, plan in plans.ablations.items():
        code, written = finish_ablation(plan, outcome, started, command=command, quiet=True)
        steps.append(Step(f"ablation, {example}", "ok" if code == 0 else "failed", entries=written))
    for example, designs in plans.tunings.items():
        step = Step(f"design search, {example}")
        ranked = {}
        for design, plan in designs.items():
            code, written = finish_tuning(plan, outcome, started, command=command, quiet=True,
                                          ranked=ranked_of.get(id(plan)), winners=winners)
            if code != 0:
                step.status = "failed"
            step.entries += [(path, text) for path, text in written if path.suffix in (".md", ".toml")]
            if written:
                ranked[design] = read_csv_exact(plan.out_dir / "ranked.csv")
        if len(ranked) == len(designs):
            step.entries[:0] = write_comparison(example, ranked, designs, out_dir=plans_root(designs))
        steps.append(step)
    for (example, search_seed), designs in plans.repeats.items():
        step = next(s for s in steps if s.name == f"design search, {example}")
        ranked = {}
        for design, plan in designs.items():
            code, written = finish_tuning(plan, outcome, started, command=command, quiet=True,
                                          ranked=ranked_of.get(id(plan)), winners=winners)
            if code != 0:
                step.status = "failed"
            if written:
                ranked[design] = read_csv_exact(plan.out_dir / "ranked.csv")
        if len(ranked) == len(designs):
            entries = write_comparison(example, ranked, designs, out_dir=plans_root(designs))
            step.entries += [(path, text.replace(f"{example}:", f"{example} (search seed {search_seed}):", 1))
                             for path, text in entries[:1]]
    for example, plan in plans.margins.items():
        code, written = finish_margins(plan, outcome, started, command=command, quiet=True)
        steps.append(Step(f"margin map, {example}", "ok" if code == 0 else "failed", entries=written))
    note = (f"one sweep of {len(plans.tasks)} chunks on {workers} {executor_kind} worker(s): {outcome.computed} "
            f"computed, {outcome.skipped} reused from an earlier run, {len(outcome.failures)} failed; then "
            f"{winners.computed + winners.skipped} winner re-run(s) at dt/2 ({winners.skipped} reused)")
    steps[0].wall_s, steps[0].note = sweep_wall, note
    for step in steps[1:]:
        step.wall_s, step.note = None, "in the same sweep"
    return steps


def plans_root(designs: dict) -> Path:
    """The folder of an example's searches (``tuning/<example>``, parent of each design's folder)."""
    return next(iter(designs.values())).out_dir.parent


def winner_errors(plans: dict) -> str:
    """``"; each winner's own numerical error (...): proposed 1.5e-05 (relative 5e-05), ..."`` from the designs'
    best.toml (its run at dt against a re-run at dt/2; ``""`` where none has one)."""
    from ..design._config import load_config
    from ._tuning import BEST_FILE

    parts = []
    for design, plan in plans.items():
        folder = getattr(plan, "out_dir", None)
        path = None if folder is None else Path(folder) / BEST_FILE
        record = load_config(path).get("tune", {}) if path is not None and path.exists() else {}
        if "error" in record:
            parts.append(f"{design} {record['error']:.2g} (relative {record.get('error_rel', math.nan):.2g})")
    if not parts:
        return ""
    return ("; each winner's own numerical error (|change of rms_z1| from its run at dt to a re-run at dt/2): "
            + ", ".join(parts))


def write_comparison(example: str, ranked: dict, plans: dict, out_dir: Path) -> list:
    """The tuned comparison table (md/csv/tex) and the scatter figure of one example."""
    from ._figures import tuning_scatter
    from ._summary import tuned_comparison, write_tables
    from ._table_text import units_line

    numeric, display = tuned_comparison(ranked)
    plan = next(iter(plans.values()))
    caption = (f"Tuned comparison on {example} (spec §12): {len(plan.candidates)} candidates a design (search seed "
               f"{plan.seed}), candidate 0 = the example's set, shared parameters with identical draws; rms_z1 for "
               f"t >= {plan.run.transient:g} (T = {plan.run.t_end:g}, dt = {plan.run.dt:g}); shares with their "
               f"Wilson 95 % intervals, statistics among bounded with their n{winner_errors(plans)}")
    units = units_line(example, ("rms_z1", "tv_u", "frac_sat"), out_dir)  # docs/method.md#metrics
    paths = write_tables(numeric, display, out_dir / "comparison", caption, step=plan.step, notes=(units,))
    scatter = tuning_scatter(ranked, out_dir / "scatter.png",
                             title=f"{example}: rms z_1 against TV of u, every bounded candidate")
    return [(paths["md"], f"{example}: proposed against multi_nussbaum, both tuned by the same search (spec §12); "
                          ".csv / .tex beside it"),
            (scatter, f"{example}: rms z_1 against the control's total variation, every bounded candidate")]
