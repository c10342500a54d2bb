"""``torch-adaptive ablate``: every variant of spec §8 over one random population of plants.

    torch-adaptive ablate {example1,example2} [--variants V ...] [--plants N] [--seed S]
                          [--config FILE] [--set NAME=VALUE ...] [--tuned DIR] [--chunk-size C]
                          [--executor {process,thread,serial,dask}] [--workers W] [--T T] [--dt DT]
                          [--accuracy REL] [--record-every DT] --out DIR

Population (``torch_adaptive.studies.population``): plant 0 is the nominal plant; plants 1..N-1
have their plant parameters scaled by U(0.8, 1.2), random initial states, tau in [0.5, 1.5] x
nominal, and on Example 1 random signs of g1 and b2 (unknown control directions).
Defaults: N = 64, seed 0, T = the example's (20 s / 40 min), transient = the example's (T/4 for
short horizons), dt = the largest grid-compatible step whose metrics (``proposed``, or the first
variant, on plant 0 and 3 population plants) change by at most REL = ``--accuracy`` (default 1e-3)
between dt and dt/2, tau >= dt for every plant (``torch_adaptive.accuracy``); where none does, 1e-3 s
(Example 1) / 1e-2 min (Example 2, spec §7). ``--dt`` overrides the choice; its error is still
estimated. The step and its error are in the summary's caption and the manifest.

Study options may also come from --config: ``[ablation]`` variants and seed (flags win).
Writes DIR/per_plant.csv, DIR/summary.{md,csv,tex}, DIR/figures/*.png, DIR/manifest.json and
DIR/config.toml; finished chunks are kept in DIR/chunks/<variant>/ and a rerun with the same
arguments skips them. ``--tuned DIR2`` runs each variant with the design set in
DIR2/<variant>/best.toml written by ``torch-adaptive tune`` (variants without one keep the
example's set). Exit status 1 if a chunk raised (listed in DIR/failures.txt).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import (
    add_accuracy_argument,
    add_example_argument,
    add_parameter_arguments,
    add_record_argument,
    positive_float,
    positive_int,
)
from .tune import add_sweep_arguments, resolve_study, study_table

EXAMPLES = ("example1", "example2")


def register(subparsers) -> None:
    """Add the ``ablate`` parser."""
    parser = subparsers.add_parser("ablate", help="run every variant over a random population of plants",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[1],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                        help="variants of spec §8 (default: all 13)")
    parser.add_argument("--plants", type=positive_int, default=None, metavar="N",
                        help="population size N, plant 0 nominal (default: the config's [run] plants, else 64)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the population (default: [ablation] seed of --config, else 0)")
    add_parameter_arguments(parser)
    parser.add_argument("--tuned", default=None, metavar="DIR",
                        help="use the best set of DIR/<variant>/best.toml (torch-adaptive tune) for each variant")
    parser.add_argument("--T", dest="T", type=positive_float, default=None, help="horizon (default: the example's)")
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the one --accuracy chooses); its error is still estimated")
    add_accuracy_argument(parser, default=1e-3)
    add_record_argument(parser)
    add_sweep_arguments(parser, default_chunk=64)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate everything, run the sweep, write tables, figures and the manifest; 0, or 1 if a chunk failed."""
    from ..studies.ablation import DEFAULT_PLANTS, plan_ablation, population_delays, probe_variant
    from ..studies.tuning import load_tuned
    from ..variants import VARIANTS

    setup = resolve_study(args, EXAMPLES)
    plants = args.plants or setup.config.get("run", {}).get("plants") or DEFAULT_PLANTS
    if isinstance(plants, bool) or int(plants) != plants or int(plants) < 1:
        raise ValueError(f"--plants {plants!r}: expected an integer >= 1")
    table = study_table(setup.config, "ablation", args.config)
    variants = args.variants or table.get("variants") or list(VARIANTS)
    if not all(isinstance(v, str) for v in variants):
        raise ValueError(f"--config {args.config}: [ablation] variants must be a list of names, got {variants!r}")
    seed = args.seed if args.seed is not None else table.get("seed", 0)
    tuned = load_tuned(args.tuned, setup.example, variants) if args.tuned else {}
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    settings = dict(variants=variants, n_plants=int(plants), seed=seed, base=setup.overrides, tuned=tuned,
                    chunk_size=args.chunk_size)
    plan_ablation(setup.example, out, run=setup.run, **settings)  # validates
    probed = probe_variant(variants)
    probed_design = {**setup.overrides, **tuned.get(probed, {})}
    delays = population_delays(setup.example, int(plants), seed, setup.overrides)
    setup.check_step(probed_design, delays)
    # --- every input is valid: the work starts here
    step = setup.choose_step(probed, probed_design, delays)
    plan = plan_ablation(setup.example, out, run=setup.run_at(step), step=step, **settings)
    return execute_ablation(plan, args.executor, args.workers, command=getattr(args, "command_line", None))


def execute_ablation(plan, executor_kind: str, workers: int | None, *, command=None, progress: bool = True) -> int:
    """Run a planned ablation on a fresh executor and write its outputs; return the exit status."""
    from ..studies.sweep import open_executor, run_sweep

    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plan.all_tasks, executor, progress=progress, desc=f"ablate {plan.example}")
    return finish_ablation(plan, outcome, started, command=command)[0]


def finish_ablation(plan, outcome, started: float, *, command=None, quiet: bool = False) -> tuple[int, list]:
    """Write the outputs of a finished ablation sweep and report.

    Returns:
        (0, or 1 if a chunk failed; [(path, description)] of the files written).
    """
    from ..config import write_manifest
    from ..studies.ablation import collect_ablation, write_ablation

    frame = collect_ablation(plan, outcome)
    written = write_ablation(plan, frame)
    layout = {"example": plan.example,
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                      "plants": len(plan.population)},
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
