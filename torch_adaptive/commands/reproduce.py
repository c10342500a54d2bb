"""``torch-adaptive reproduce``: every result of the project into one folder, indexed by its README.md.

    torch-adaptive reproduce [--quick] [--out reports] [--executor {process,thread,serial,dask}]
                             [--workers W] [--seed S] [--accuracy REL]

Steps (each with a progress bar; a step that fails is reported and the others still run):

0. the step of each example (``torch_adaptive.studies._accuracy.choose_step``, the probes on the executor): the
   largest grid-compatible step whose error bound (twice the largest relative change of the reported
   metrics of ``proposed`` on plant 0 and 7 population plants between dt and dt/2) is at most
   REL = ``--accuracy`` (default 1e-3), tau >= dt for every plant of the studies and maps; where none
   is, the largest step of a measured error floor (Example 1, chaotic: its metrics stop converging),
   else the study's default step, with a warning. The studies use it, and every table's caption says
   the step and its numerical error (the examples' report runs a non-converging example at the spec's
   step);
1. the paper's examples (``torch_adaptive.studies._reproduction.write_reproduction_report``: reproduction.md);
2. the studies, all chunks in one sweep on one executor: the ablations of every variant of spec §8
   on both examples over a random population (``ablation/<example>/``), and the paired design
   searches of ``proposed`` and ``multi_nussbaum`` on both examples with their comparison table
   (spec §12 "Tuned comparison"; ``tuning/<example>/``), and the margin maps of both examples
   (``margins/<example>/``: delay scale x actuator limit, ``torch-adaptive margins``); the design
   searches are repeated with two more seeds (``tuning/<example>/seed_<s>/``), and on Example 1 the
   delay-robust design is searched too; then the best set of the paper's and of the delay-robust design
   run on the Example 1 population (``ablation/example1_tuned/``);
3. the verdicts on the paper's claims, appended to reproduction.md (``torch_adaptive.studies._verdicts``);
4. the benchmarks (``torch_adaptive.benchmarks._bench.run_benchmarks``), skipped with a message if that module
   is not installed.

Full mode: 64 plants a population, 256 candidates a design (3 search seeds), 16 plants a margin-map
cell, full horizons (T = 20 s / 40 min). ``--quick`` (CI): 4 plants, 8 candidates (2 seeds), 2 plants
a cell of a 2 x 2 map, T = 0.5 s / 4 min. Finished chunks are kept under the
output folder, so a rerun after an interruption continues where it stopped. Exit status 0 when every
step succeeded, else 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import add_accuracy_argument, add_overwrite_argument, check_output_dir, claim_output, positive_int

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
QUICK = ReproduceSettings(plants=4, samples=8, horizons={"example1": 0.5, "example2": 4.0}, margin_plants=2,
                          margin_grids={"example1": ("0.125:1:2", "10:100:2"), "example2": ("0.5:2:2", "10:40:2")},
                          search_repeats=1)
MARGIN_DESIGNS = ("delay_robust",)  # margin-map designs besides proposed, where registered



def register(subparsers) -> None:
    """Add the ``reproduce`` parser."""
    from ..studies._sweep import EXECUTORS

    parser = subparsers.add_parser("reproduce", help="run every study and write the reports folder with its index",
                                   description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small populations and short horizons (CI, minutes)")
    parser.add_argument("--out", default="reports", metavar="DIR", help="output folder (default: reports)")
    add_overwrite_argument(parser)
    parser.add_argument("--executor", choices=EXECUTORS, default="process", help="where study chunks run")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="W", help="workers (default: one a core)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the populations and searches (default 0)")
    add_accuracy_argument(parser, default=1e-3)
    parser.set_defaults(func=run)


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


def run(args: argparse.Namespace) -> int:
    """Run every step, write ``<out>/README.md``; return 0, or 1 if a step failed."""
    out = Path(args.out)
    settings = QUICK if args.quick else FULL
    from ..studies._accuracy import DEFAULT_REL
    from ..studies._sweep import default_workers

    workers = args.workers or default_workers()
    accuracy = args.accuracy or DEFAULT_REL
    check_output_dir(out, "--out")
    plan_studies(out, settings, seed=args.seed, workers=workers)  # validates before any work
    requests = step_requests(settings, seed=args.seed, accuracy=accuracy, quick=args.quick)  # checked too
    claim_output(args, subfolders=("chunks",))  # another run's folder refused (--quick or not, seed, REL)
    # --- the work starts here
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    choices, probe_step = choose_steps(requests, args.executor, workers)
    plans = plan_studies(out, settings, seed=args.seed, workers=workers, steps=choices)
    report_choices = {example: choices.get(("report", example)) or choices[("study", example)]
                      for example in EXAMPLES}
    steps = [probe_step, reproduction_step(out, args.quick, accuracy=accuracy, steps=report_choices)]
    steps += studies_step(plans, args.executor, workers, command=getattr(args, "command_line", None))
    steps.append(tuned_population_step(out, plans, settings, args.executor, workers, seed=args.seed,
                                       command=getattr(args, "command_line", None)))
    steps.append(verdicts_step(out))
    steps.append(bench_step(out, args.quick, started))
    study_choices = {example: choices[("study", example)] for example in EXAMPLES}
    index = write_index(out, steps, settings, quick=args.quick, seed=args.seed, wall_s=time.perf_counter() - started,
                        choices=study_choices)
    _write_timing(out, time.perf_counter() - started, steps, quick=args.quick)
    failed = [s.name for s in steps if s.status == "failed"]
    print(f"reproduce: {len(steps)} steps in {time.perf_counter() - started:.0f} s; index {index}"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def _write_timing(out: Path, wall_s: float, steps: list, *, quick: bool) -> Path:
    """``<out>/reproduce_timing.json``: this run's wall time and each step's (read by a later ``bench``)."""
    import json

    from ..design._config import git_revision

    path = out / "reproduce_timing.json"
    record = {"wall_s": wall_s, "quick": quick, "git": git_revision(),
              "steps": [{"name": s.name, "status": s.status, "wall_s": s.wall_s} for s in steps]}
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path


# ----------------------------------------------------------------------------------------------- steps
def _files_since(root: Path, since: float, exclude: tuple[str, ...] = ("chunks",)) -> list[Path]:
    """Files under ``root`` written since ``since`` (1 s of slack), outside the ``exclude`` folders."""
    return sorted(p for p in root.rglob("*") if p.is_file() and p.stat().st_mtime >= since - 1
                  and not any(part in exclude for part in p.relative_to(root).parts) and p.name != "README.md")


def _describe(path: Path, origin: str) -> str:
    kinds = {".md": "report", ".png": "figure", ".csv": "table (CSV)", ".tex": "table (LaTeX)",
             ".json": "run manifest", ".toml": "configuration"}
    return f"{kinds.get(path.suffix, 'file')} written by {origin}"


def step_requests(settings: ReproduceSettings, *, seed: int, accuracy: float, quick: bool) -> dict:
    """The step probes of a reproduce run, validated (nothing is simulated).

    Returns:
        (``"study"``, example) -> keyword arguments of :func:`~torch_adaptive.studies._accuracy.choose_step` for the
        studies (the ablation's population delays included), and (``"report"``, example) -> those of the
        examples' report where its horizon or transient differs from the studies' (quick mode).
    """
    from ..design._examples import get_example
    from ..studies._ablation import population_delays
    from ..studies._accuracy import check_request
    from ..studies._margins import DEFAULT_GRIDS, parse_axis
    from ..studies._reproduction import report_horizons
    from ..studies._sweep import STUDY_DT, study_transient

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

    from ..studies._accuracy import AccuracyWarning, choose_step

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AccuracyWarning)
        return choose_step(**kwargs)


def choose_steps(requests: dict, executor_kind: str, workers: int) -> tuple[dict, Step]:
    """Step 0: every probe of :func:`step_requests`, in parallel on an executor; (key -> StepChoice, the Step)."""
    from ..studies._sweep import open_executor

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


def reproduction_step(out: Path, quick: bool, *, accuracy: float | None = None, steps: dict | None = None) -> Step:
    """Step 1: the examples (``torch_adaptive.studies._reproduction``), at the chosen steps."""
    step = Step("examples (reproduction.md)")
    since = time.time()
    started = time.perf_counter()
    try:
        from ..studies._reproduction import write_reproduction_report

        result = write_reproduction_report(out, quick=quick, progress=True, accuracy=accuracy, steps=steps)
    except Exception as err:  # noqa: BLE001 - a failing step is reported, the others still run
        step.status, step.note = "failed", " ".join(f"{type(err).__name__}: {err}".split())
        print(f"reproduce: the examples step failed: {step.note}", file=sys.stderr)
        result = None
    step.wall_s = time.perf_counter() - started
    main = {Path(p) for p in _as_paths(result)}
    for path in _files_since(out, since, exclude=("chunks", "ablation", "tuning")):
        if path.suffix in (".json", ".toml"):
            continue
        if path in main or path.name == "reproduction.md":
            description = "both examples against the paper and the spec (the reproduction report)"
        else:
            description = _example_caption(path) or _describe(path, "the examples step")
        step.entries.append((path, description))
    step.entries.sort(key=lambda entry: (entry[0].name != "reproduction.md", str(entry[0])))
    return step


def _example_caption(path: Path) -> str | None:
    """The caption of a paper figure written by the examples step (``<example>_<figure id>.png``)."""
    from ..studies._report import figure_captions

    example, _, figure_id = path.stem.partition("_")
    if path.suffix != ".png" or example not in EXAMPLES:
        return None
    caption = figure_captions(example).get(figure_id)
    return f"{example}: {caption}" if caption else None


def _as_paths(result) -> list:
    if result is None:
        return []
    if isinstance(result, (str, Path)):
        return [result]
    if isinstance(result, dict):
        return [v for v in result.values() if isinstance(v, (str, Path))]
    if isinstance(result, (list, tuple)):
        return [v for v in result if isinstance(v, (str, Path))]
    return []


def verdicts_step(out: Path) -> Step:
    """Step 2b: the verdicts on the paper's claims, appended to reproduction.md (``studies._verdicts``)."""
    step = Step("verdicts on the paper's claims (reproduction.md)")
    started = time.perf_counter()
    try:
        from ..studies._verdicts import write_verdicts

        path = write_verdicts(out)
        step.entries.append((path, "the verdict on each claim of the paper, with its evidence and caveats "
                                   "(section \"Verdicts on the paper's claims\")"))
    except Exception as err:  # noqa: BLE001 - reported in the index
        step.status, step.note = "failed", " ".join(f"{type(err).__name__}: {err}".split())
        print(f"reproduce: the verdicts step failed: {step.note}", file=sys.stderr)
    step.wall_s = time.perf_counter() - started
    return step


def bench_step(out: Path, quick: bool, run_started: float | None = None) -> Step:
    """Step 3: the benchmarks (``torch_adaptive.benchmarks._bench``); skipped if that module is missing.

    ``run_started``: the run's ``time.perf_counter()`` at its start, so that the benchmarks' "full reproduce"
    row reports this run (up to the benchmark report, which is written last but for the index).
    """
    step = Step("benchmarks")
    since = time.time()
    started = time.perf_counter()
    try:
        from ..benchmarks._bench import run_benchmarks
    except ModuleNotFoundError as err:
        if err.name not in ("torch_adaptive.benchmarks._bench",):
            raise
        step.status, step.note = "skipped", "torch_adaptive.benchmarks._bench is not installed"
        print("reproduce: benchmarks skipped (torch_adaptive.benchmarks._bench is not installed)", file=sys.stderr)
        return step
    bench_dir = out  # reports/benchmarks.md (the Speed issue and the README point there)
    try:
        result = run_benchmarks(bench_dir, quick=quick, reproduce_started=run_started)
    except Exception as err:  # noqa: BLE001 - reported in the index
        step.status, step.note = "failed", " ".join(f"{type(err).__name__}: {err}".split())
        print(f"reproduce: the benchmarks step failed: {step.note}", file=sys.stderr)
        result = None
    step.wall_s = time.perf_counter() - started
    main = {Path(p) for p in _as_paths(result)}
    for path in _files_since(bench_dir, since) if bench_dir.exists() else []:
        description = "simulator speed, scaling in B, memory, compile time, float32 and the scipy baseline" \
            if path in main else _describe(path, "the benchmarks")
        step.entries.append((path, description))
    return step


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
    from ..studies._ablation import plan_ablation
    from ..studies._margins import DEFAULT_GRIDS, MarginGrid, parse_axis, plan_margins
    from ..studies._sweep import default_run, run_with_step
    from ..studies._tuning import plan_tuning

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
    from ..studies._ablation import plan_ablation
    from ..studies._sweep import open_executor, run_sweep
    from ..studies._tuning import load_tuned
    from .ablate import finish_ablation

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


def studies_step(plans: StudyPlans, executor_kind: str, workers: int, *, command=None) -> list[Step]:
    """Step 2: run every chunk in one sweep, then write each study's outputs and the comparisons."""
    from ..studies._sweep import open_executor, read_csv_exact, run_sweep
    from .ablate import finish_ablation
    from .margins import finish_margins
    from .tune import finish_tuning

    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plans.tasks, executor, desc="reproduce: ablations and design searches")
    sweep_wall = time.perf_counter() - started
    for task, message, _ in outcome.failures:
        print(f"reproduce: chunk {task.study} {task.example}/{task.variant} rows {task.start}..{task.stop - 1} "
              f"failed: {message}", file=sys.stderr)
    steps = []
    for example, plan in plans.ablations.items():
        code, written = finish_ablation(plan, outcome, started, command=command, quiet=True)
        steps.append(Step(f"ablation, {example}", "ok" if code == 0 else "failed", entries=written))
    for example, designs in plans.tunings.items():
        step = Step(f"design search, {example}")
        ranked = {}
        for design, plan in designs.items():
            code, written = finish_tuning(plan, outcome, started, command=command, quiet=True)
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
            code, written = finish_tuning(plan, outcome, started, command=command, quiet=True)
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
            f"computed, {outcome.skipped} reused from an earlier run, {len(outcome.failures)} failed")
    steps[0].wall_s, steps[0].note = sweep_wall, note
    for step in steps[1:]:
        step.wall_s, step.note = None, "in the same sweep"
    return steps


def plans_root(designs: dict) -> Path:
    """The folder of an example's searches (``tuning/<example>``, parent of each design's folder)."""
    return next(iter(designs.values())).out_dir.parent


def write_comparison(example: str, ranked: dict, plans: dict, out_dir: Path) -> list:
    """The tuned comparison table (md/csv/tex) and the scatter figure of one example."""
    from ..studies._figures import tuning_scatter
    from ..studies._summary import tuned_comparison, write_tables

    numeric, display = tuned_comparison(ranked)
    plan = next(iter(plans.values()))
    caption = (f"Tuned comparison on {example} (spec §12): {len(plan.candidates)} candidates a design (search seed "
               f"{plan.seed}), candidate 0 = the example's set, shared parameters with identical draws; rms_z1 for "
               f"t >= {plan.run.transient:g} (T = {plan.run.t_end:g}, dt = {plan.run.dt:g}); shares with their "
               f"Wilson 95 % intervals, statistics among bounded with their n")
    paths = write_tables(numeric, display, out_dir / "comparison", caption, step=plan.step)
    scatter = tuning_scatter(ranked, out_dir / "scatter.png",
                             title=f"{example}: rms z_1 against TV of u, every bounded candidate")
    return [(paths["md"], f"{example}: proposed against multi_nussbaum, both tuned by the same search (spec §12); "
                          ".csv / .tex beside it"),
            (scatter, f"{example}: rms z_1 against the control's total variation, every bounded candidate")]


# ----------------------------------------------------------------------------------------------- index
def write_index(out: Path, steps: list[Step], settings: ReproduceSettings, *, quick: bool, seed: int,
                wall_s: float, choices: dict | None = None) -> Path:
    """Write ``<out>/README.md``: each table and figure linked, one line on what it shows.

    Args:
        choices: example -> the StepChoice of its studies (None: the studies' default steps, not estimated).
    """
    from ..design._examples import get_example
    from ..studies._sweep import STUDY_DT

    mode = "quick (CI: small populations, short horizons)" if quick else "full"
    horizons = ", ".join(f"{ex} T = {settings.horizons.get(ex) or get_example(ex).t_end:g}" for ex in EXAMPLES)
    if choices:
        rel = next(iter(choices.values())).rel
        step_text = ("steps: " + ", ".join(f"{ex} dt = {c.dt:g}" for ex, c in choices.items())
                     + f", each the largest grid-compatible step whose error bound (twice the largest relative "
                       f"change of a reported metric between dt and dt/2) is at most {rel:g} "
                       "(`studies._accuracy`); where none is, the largest step of a measured error floor "
                       "(the metrics stop converging: Example 1 is chaotic), else the study's default step; "
                       "each table's caption states its numerical error")
    else:
        step_text = ("dt = " + " and ".join(f"{STUDY_DT[ex]:g} on {ex}" for ex in EXAMPLES)
                     + " (the studies' defaults, spec §7; numerical error not estimated)")
    lines = [
        "# torch_adaptive: reproduced results",
        "",
        f"Generated by `torch-adaptive reproduce{' --quick' if quick else ''}` ({mode}; seed {seed}) in "
        f"{wall_s / 60:.1f} min. The method and the paper's reference: [docs/method.md](../docs/method.md).",
        "",
        f"Studies: populations of {settings.plants} plants (plant 0 nominal; plant parameters +-20 %, random "
        "initial states, tau in [0.5, 1.5] x nominal, random signs of g1 and b2 on Example 1) under every variant "
        f"of spec §8, and {settings.samples} candidates a design (log-uniform in the ranges of spec §12, scrambled "
        "Sobol, candidate 0 = the example's set; proposed and multi_nussbaum take identical draws of the "
        f"parameters they share). Horizons: {horizons}; {step_text}. The per-plant and "
        "per-candidate tables, manifests (manifest.json with the step probe's record; config.toml: "
        "`torch-adaptive ablate --config ...` repeats a study) and chunk files sit beside each summary; rerunning "
        "this command reuses finished chunks.",
        "",
        *[f"* {example}: {choice.caption()}" for example, choice in (choices or {}).items()],
        *([""] if choices else []),
        "| step | status | wall time |",
        "|---|---|---|",
    ]
    for step in steps:
        note = f" ({step.note})" if step.note else ""
        wall = "-" if step.wall_s is None else f"{step.wall_s:.0f} s"
        lines.append(f"| {step.name} | {step.status}{note} | {wall} |")
    for step in steps:
        lines += ["", f"## {step.name[0].upper()}{step.name[1:]}", ""]
        lines += [f"- {line}" for line in step.details]
        if not step.entries and not step.details:
            lines.append(f"_Nothing written ({step.status}{': ' + step.note if step.note else ''})._")
        for path, description in step.entries:
            rel = Path(path).relative_to(out).as_posix() if Path(path).is_relative_to(out) else str(path)
            lines.append(f"- [{rel}]({rel}): {description}")
    lines.append("")
    index = out / "README.md"
    index.write_text("\n".join(lines))
    return index
