"""``torch-adaptive ablate``: every variant of spec §8 over one random population of plants.

    torch-adaptive ablate {example1,example2} [--variants V ...] [--plants N] [--seed S | --seeds S ...]
                          [--config FILE] [--set NAME=VALUE ...] [--tuned DIR] [--chunk-size C]
                          [--executor {process,thread,serial,dask}] [--workers W] [--T T] [--dt DT]
                          [--accuracy REL] [--record-every DT] --out DIR

Population (``torch_adaptive.design._population``): plant 0 is the nominal plant; plants 1..N-1
have their plant parameters scaled by U(0.8, 1.2), random initial states, tau in [0.5, 1.5] x
nominal, and on Example 1 random signs of g1 and b2 (unknown control directions).
Defaults: N = 64, seed 0, T = the example's (20 s / 40 min), transient = the example's (T/4 for
short horizons), dt = the largest grid-compatible step whose metrics (``proposed``, or the first
variant, on plant 0 and 3 population plants) change by at most REL = ``--accuracy`` (default 1e-3)
between dt and dt/2, tau >= dt for every plant (``torch_adaptive.studies._accuracy``); where none does, 1e-3 s
(Example 1) / 1e-2 min (Example 2, spec §7). ``--dt`` overrides the choice; its error is still
estimated. The step and its error are in the summary's caption and the manifest.

Study options may also come from --config: ``[ablation]`` variants and seed (flags win).
Writes DIR/per_plant.csv, DIR/summary.{md,csv,tex}, DIR/figures/*.png, DIR/manifest.json and
DIR/config.toml; finished chunks are kept in DIR/chunks/<variant>/ and a rerun with the same
arguments skips them. ``--tuned DIR2`` runs each variant with the design set in
DIR2/<variant>/best.toml written by ``torch-adaptive tune`` (variants without one keep the
example's set). Exit status 1 if a chunk raised (listed in DIR/failures.txt).

``--seeds S1 S2 ...`` runs the same study for several populations, one sweep over all their chunks at
one step (chosen for the delays of every population): each seed's files (the outputs above, its own
chunks) go to DIR/seed_<S>/, and DIR/seed_variability.{md,csv,tex} shows how much each summary
statistic (failure rate, means and standard deviations among bounded, CVaR) moves between the
populations: per variant and statistic, the value of each seed, mean ± std and [min, max] across seeds.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from . import (
    add_accuracy_argument,
    add_example_argument,
    add_parameter_arguments,
    add_record_argument,
    check_output_dir,
    check_study_args,
    complete_help,
    nonnegative_float,
    positive_float,
    positive_int,
    ready_study,
    variant_names,
)
from .tune import add_sweep_arguments, resolve_study, study_table

EXAMPLES = ("example1", "example2")


def register(subparsers) -> None:
    """Add the ``ablate`` parser."""
    parser = subparsers.add_parser("ablate", help="run every variant over a random population of plants",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    complete_help(parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                                      help="variants of spec §8 (default: all 13)"), variant_names)
    parser.add_argument("--plants", type=positive_int, default=None, metavar="N",
                        help="population size N, plant 0 nominal (default: the config's [run] plants, else 64)")
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, default=None,
                       help="seed of the population (default: [ablation] seed of --config, else 0)")
    seeds.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                       help="run the study for each of these population seeds (DIR/seed_<S>/) and write "
                            "DIR/seed_variability.{md,csv,tex}: how much each summary statistic moves between "
                            "the populations")
    add_parameter_arguments(parser)
    parser.add_argument("--tuned", default=None, metavar="DIR",
                        help="use the best set of DIR/<variant>/best.toml (torch-adaptive tune) for each variant")
    parser.add_argument("--T", dest="T", type=positive_float, default=None, help="horizon (default: the example's)")
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the one --accuracy chooses); its error is still estimated")
    parser.add_argument("--transient", type=nonnegative_float, default=None, metavar="T_TR",
                        help="T_tr of the metrics (default: the config's, else the example's, or T/4 when that "
                             "leaves less than half of T)")
    add_accuracy_argument(parser, default=1e-3)
    add_record_argument(parser)
    add_sweep_arguments(parser, default_chunk=64)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate everything, run the sweep, write tables, figures and the manifest; 0, or 1 if a chunk failed."""
    from ..design._variants import VARIANTS
    from ..studies._ablation import DEFAULT_PLANTS, plan_ablation, population_delays, probe_variant
    from ..studies._tuning import load_tuned

    check_output_dir(args.out, "--out")  # before any work: an unwritable --out must not fail every chunk
    setup = resolve_study(args, EXAMPLES)
    plants = args.plants or setup.config.get("run", {}).get("plants") or DEFAULT_PLANTS
    if isinstance(plants, bool) or int(plants) != plants or int(plants) < 1:
        raise ValueError(f"--plants {plants!r}: expected an integer >= 1")
    table = study_table(setup.config, "ablation", args.config)
    variants = args.variants or table.get("variants") or list(VARIANTS)
    if not all(isinstance(v, str) for v in variants):
        raise ValueError(f"--config {args.config}: [ablation] variants must be a list of names, got {variants!r}")
    seeds = study_seeds(getattr(args, "seeds", None))
    seed = args.seed if args.seed is not None else table.get("seed", 0)
    tuned = load_tuned(args.tuned, setup.example, variants) if args.tuned else {}
    out = Path(args.out)
    settings = dict(variants=variants, n_plants=int(plants), base=setup.overrides, tuned=tuned,
                    chunk_size=args.chunk_size)
    folders = {s: out / f"seed_{s}" for s in seeds} if seeds else {seed: out}
    check_study_args(None, args, rows=int(plants) * len(folders), variants=len(variants),
                     rows_flag="--plants")  # before planning
    checked = [plan_ablation(setup.example, folder, run=setup.run, seed=s, **settings)  # validates
               for s, folder in folders.items()]
    check_study_args([task for plan in checked for task in plan.all_tasks], args)  # sizes before work
    probed = probe_variant(variants)
    probed_design = {**setup.overrides, **tuned.get(probed, {})}
    delays = [tau for s in folders for tau in population_delays(setup.example, int(plants), s, setup.overrides)]
    setup.check_step(probed_design, delays)
    # --- every input is valid: the work starts here
    step = setup.choose_step(probed, probed_design, delays)
    plans = [plan_ablation(setup.example, folder, run=setup.run_at(step), step=step, seed=s, **settings)
             for s, folder in folders.items()]
    plans = ready_study(plans, args)  # sizes at the chosen step; --allow-large
    command = getattr(args, "command_line", None)
    if not seeds:
        return execute_ablation(plans[0], args.executor, args.workers, command=command)
    return execute_seed_study(plans, out, args.executor, args.workers, command=command)


def study_seeds(seeds) -> list[int] | None:
    """The population seeds of ``--seeds`` (None without it), checked: integers, no repeats."""
    if seeds is None:
        return None
    seeds = list(seeds)
    if any(isinstance(s, bool) or not isinstance(s, int) for s in seeds) or not seeds:
        raise ValueError(f"--seeds {seeds!r}: expected one or more integers")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ValueError(f"--seeds: seed(s) {repeated} given more than once")
    return seeds


def execute_ablation(plan, executor_kind: str, workers: int | None, *, command=None, progress: bool = True) -> int:
    """Run a planned ablation on a fresh executor and write its outputs; return the exit status."""
    from ..studies._sweep import open_executor, run_sweep

    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plan.all_tasks, executor, progress=progress, desc=f"ablate {plan.example}")
    return finish_ablation(plan, outcome, started, command=command)[0]


def execute_seed_study(plans, out: Path, executor_kind: str, workers: int | None, *, command=None,
                       progress: bool = True) -> int:
    """Run the ablations of several population seeds in one sweep, write each and the variability table.

    Returns:
        0, or 1 if a chunk of any seed failed.
    """
    from ..studies._sweep import open_executor, run_sweep

    started = time.perf_counter()
    tasks = [task for plan in plans for task in plan.all_tasks]
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(tasks, executor, progress=progress,
                            desc=f"ablate {plans[0].example}, {len(plans)} seeds")
    code, failures = 0, []
    for plan in plans:
        keys = {task.key for task in plan.all_tasks}
        own = replace(outcome, failures=[f for f in outcome.failures if f[0].key in keys])  # this seed's failures
        code = max(code, finish_ablation(plan, own, started, command=command, quiet=True)[0])
        if own.failures:
            failures.append(f"seed {plan.seed}: {len(own.failures)} chunk(s), see {plan.out_dir / 'failures.txt'}")
    written = write_seed_variability(plans, outcome, out)
    first = plans[0]
    print(f"ablate {first.example}: {len(first.variants)} variants x {len(first.population)} plants x "
          f"{len(plans)} seeds, {outcome.computed} chunks computed, {outcome.skipped} reused, "
          f"{time.perf_counter() - started:.1f} s")
    if first.step is not None:
        print(first.step.caption())
    for plan in plans:
        if (plan.out_dir / "summary.md").exists():
            print(f"wrote {plan.out_dir / 'summary.md'}")
    for path, _ in written:
        print(f"wrote {path}")
    for line in failures:
        print(f"chunks failed, {line}", file=sys.stderr)
    return code


def write_seed_variability(plans, outcome, out: Path) -> list[tuple[Path, str]]:
    """DIR/seed_variability.{md,csv,tex} of the finished ablations ``plans`` (one a seed); [(path, description)].

    A seed whose chunks all failed is left out of the table (and named in its caption).
    """
    from ..design._variants import ROW_LABELS
    from ..studies._ablation import collect_ablation
    from ..studies._summary import seed_variability, summarize_population, write_tables

    summaries, missing = {}, []
    for plan in plans:
        frame = collect_ablation(plan, outcome)
        if len(frame):
            summaries[plan.seed] = summarize_population(frame)
        else:
            missing.append(plan.seed)
    if not summaries:
        return []
    numeric, display = seed_variability(summaries, labels=ROW_LABELS)
    first = plans[0]
    caption = (f"Population variability on {first.example}: the ablation summary for {len(summaries)} populations "
               f"of {len(first.population)} plants each (seeds {', '.join(str(s) for s in summaries)}; each in "
               f"seed_<seed>/), T = {first.run.t_end:g}, dt = {first.run.dt:g}, transient {first.run.transient:g}"
               f"{' (tuned sets)' if first.tuned else ''}: per variant and statistic its value for each seed, "
               "mean ± std (ddof = 1) and [min, max] across the seeds; means among the bounded plants, CVaR over "
               "all plants (a diverged plant counted as +inf); the standard deviations among bounded are in the "
               "CSV; n/a: the design has no such signal"
               + (f"; seeds without any result: {missing}" if missing else ""))
    paths = write_tables(numeric, display, out / "seed_variability", caption, step=first.step)
    return [(paths["md"], f"{first.example}: how much each summary statistic moves between the populations "
                          f"of seeds {list(summaries)}; .csv / .tex beside it")]


def finish_ablation(plan, outcome, started: float, *, command=None, quiet: bool = False) -> tuple[int, list]:
    """Write the outputs of a finished ablation sweep and report.

    Returns:
        (0, or 1 if a chunk failed; [(path, description)] of the files written).
    """
    from ..design._config import write_manifest
    from ..studies._ablation import collect_ablation, write_ablation
    from ..studies._summary import mark_not_applicable

    frame = mark_not_applicable(collect_ablation(plan, outcome))  # n/a metrics: NaN, never 0 (spec §8(c), §9)
    written = write_ablation(plan, frame)
    layout = {"example": plan.example,
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                      "transient": plan.run.transient, "path": plan.run.path, "plants": len(plan.population)},
              "parameters": dict(plan.overrides),
              "ablation": plan.describe()}
    if plan.step is not None:
        layout["accuracy"] = plan.step.config_table()
    write_manifest(plan.out_dir, layout, seed=plan.seed, command=command,
                   accuracy=plan.step.describe() if plan.step is not None else None)
    failures = outcome.write_failures(plan.out_dir / "failures.txt")
    if not quiet:
        wall = time.perf_counter() - started
        print(f"ablate {plan.example}: {len(plan.variants)} variants x {len(plan.population)} plants, "
              f"{outcome.computed} chunks computed, {outcome.skipped} reused, {wall:.1f} s")
        if plan.step is not None:
            print(plan.step.caption())
        for path, _ in written[:2]:
            print(f"wrote {path}")
        if failures:
            print(f"{len(outcome.failures)} chunk(s) failed, see {failures}", file=sys.stderr)
    return (0 if outcome.ok else 1), written
