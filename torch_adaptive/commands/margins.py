"""``torch-adaptive margins``: where the method works, over a grid of delay scale x actuator limit.

    torch-adaptive margins {example1,example2} [--variants V ...] [--tau-scale LO:HI:N] [--u-max LO:HI:N]
                           [--plants N] [--seed S] [--config FILE] [--set NAME=VALUE ...] [--T T] [--dt DT]
                           [--accuracy REL] [--chunk-size C] [--executor {process,thread,serial,dask}]
                           [--workers W] [--no-figures] --out DIR

Each cell (s, u) runs the study's population (plant 0 nominal; plants 1..N-1 as in ablate) with
every delay scaled by s and the actuator limit set to u (Example 1: u in [-u, u]; Example 2:
u in [0, u]). Axes are geometric: LO:HI:N gives N values from LO to HI with equal ratios. Defaults:
Example 1 s in 0.125:2:5 and u in 10:1000:3, Example 2 s in 0.5:8:5 and u in 10:80:4, 16 plants a
cell, variant proposed. The step is chosen as in ablate (--accuracy, default 1e-3; every cell's
delays must be >= dt). All cells and plants run in one chunked, resumable sweep (DIR/chunks/).

Writes DIR/margins.md (a grid a variant: failure rate with its Wilson 95 % interval, median
rms_z1_late among the bounded plants), DIR/margins.png (heatmaps, the paper's operating point
starred), DIR/cells.csv, DIR/per_plant.csv, DIR/manifest.json and DIR/config.toml. Exit status 1
if a chunk raised.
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
    check_output_dir,
    check_study_args,
    complete_help,
    positive_float,
    positive_int,
    ready_study,
    variant_names,
)

EXAMPLES = ("example1", "example2")


def register(subparsers) -> None:
    """Add the ``margins`` parser."""
    parser = subparsers.add_parser("margins", help="failure rate and tracking over a delay x actuator-limit grid",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    complete_help(parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                                      help="variants of the registry (default: proposed)"), variant_names)
    parser.add_argument("--tau-scale", default=None, metavar="LO:HI:N",
                        help="delay scales, N geometric values from LO to HI (default: example1 0.125:2:5, "
                             "example2 0.5:8:5)")
    parser.add_argument("--u-max", default=None, metavar="LO:HI:N",
                        help="actuator limits, N geometric values (default: example1 10:1000:3, example2 10:80:4)")
    parser.add_argument("--plants", type=positive_int, default=None, metavar="N",
                        help="plants a cell, plant 0 nominal (default 16)")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the population (default: [margins] seed of --config, else 0)")
    add_parameter_arguments(parser)
    parser.add_argument("--T", dest="T", type=positive_float, default=None, help="horizon (default: the example's)")
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the one --accuracy chooses); its error is still estimated")
    add_accuracy_argument(parser, default=1e-3)
    from .tune import add_sweep_arguments

    add_sweep_arguments(parser, default_chunk=128)
    parser.add_argument("--no-figures", action="store_true", help="skip the heatmaps")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    parser.set_defaults(func=run)


def plan_from_args(args: argparse.Namespace):
    """(setup, plan settings) validated from the arguments, before any work."""
    from ..studies._margins import DEFAULT_GRIDS, DEFAULT_PLANTS, MarginGrid, parse_axis, plan_margins
    from .tune import resolve_study

    check_output_dir(args.out, "--out")
    setup = resolve_study(args, EXAMPLES)
    table = setup.config.get("margins", {})  # a config.toml written by margins repeats its map
    scales, limits = DEFAULT_GRIDS[setup.example]
    tau_scales = parse_axis(args.tau_scale, "--tau-scale") if args.tau_scale else (
        _axis_of(table, "tau_scales", args.config) or parse_axis(scales, "--tau-scale"))
    u_limits = parse_axis(args.u_max, "--u-max") if args.u_max else (
        _axis_of(table, "u_limits", args.config) or parse_axis(limits, "--u-max"))
    seed = args.seed if args.seed is not None else table.get("seed", 0)
    settings = dict(variants=args.variants or table.get("variants") or ["proposed"],
                    grid=MarginGrid(tau_scales, u_limits),
                    n_plants=args.plants or table.get("plants") or DEFAULT_PLANTS,
                    seed=seed, base=setup.overrides, chunk_size=args.chunk_size or 128)
    if isinstance(settings["n_plants"], int) and isinstance(settings["variants"], list):  # before planning
        check_study_args(None, args, rows=settings["n_plants"] * len(settings["grid"].cells),
                         variants=len(settings["variants"]), rows_flag="--plants")
    plan = plan_margins(setup.example, Path(args.out), run=setup.run, **settings)  # validates
    return setup, settings, plan


def _axis_of(table: dict, key: str, config) -> tuple[float, ...] | None:
    """A grid axis from a ``[margins]`` table (a list of numbers > 0), None when absent."""
    import math

    values = table.get(key)
    if values is None:
        return None
    if not isinstance(values, list) or not values or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"--config {config}: [margins] {key} must be a list of numbers > 0, got {values!r}")
    return tuple(float(v) for v in values)


def run(args: argparse.Namespace) -> int:
    """Validate, choose the step, run the sweep, write the map; 0, or 1 if a chunk failed."""
    from ..studies._margins import plan_margins

    setup, settings, plan = plan_from_args(args)
    check_study_args(plan.all_tasks, args)  # sizes before work
    delays = plan.rows["tau"].tolist()
    probed = settings["variants"][0]
    setup.check_step(setup.overrides, delays)
    # --- every input is valid: the work starts here
    step = setup.choose_step(probed, setup.overrides, delays)
    plan = plan_margins(setup.example, Path(args.out), run=setup.run_at(step), step=step, **settings)
    plan = ready_study([plan], args)[0]  # sizes at the chosen step; --allow-large
    return execute_margins(plan, args.executor, args.workers, command=getattr(args, "command_line", None),
                           figures=not args.no_figures)


def execute_margins(plan, executor_kind: str, workers: int | None, *, command=None, figures: bool = True,
                    progress: bool = True) -> int:
    """Run a planned margin map on a fresh executor and write it; return the exit status."""
    from ..studies._sweep import open_executor, run_sweep

    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plan.all_tasks, executor, progress=progress, desc=f"margins {plan.example}")
    return finish_margins(plan, outcome, started, command=command, figures=figures)[0]


def finish_margins(plan, outcome, started: float, *, command=None, figures: bool = True,
                   quiet: bool = False) -> tuple[int, list]:
    """Write the map and the manifest of a finished sweep; (exit status, [(path, description)])."""
    from ..design._config import write_manifest
    from ..studies._margins import collect_margins, write_margins
    from ..studies._summary import mark_not_applicable

    frame = collect_margins(plan, outcome)
    if len(frame):
        frame = mark_not_applicable(frame)  # n/a metrics: NaN, never 0 (spec §8(c), §9)
    keys = {task.key for task in plan.all_tasks}
    failures = [f for f in outcome.failures if f[0].key in keys]
    written = write_margins(plan, frame, figures=figures) if len(frame) else []
    layout = {"example": plan.example,
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "transient": plan.run.transient},
              "parameters": dict(plan.base),
              "margins": {"variants": list(plan.variants), "tau_scales": list(plan.grid.tau_scales),
                          "u_limits": list(plan.grid.u_limits), "plants": plan.n_plants, "seed": plan.seed}}
    if plan.step is not None:
        layout["accuracy"] = plan.step.config_table()
    write_manifest(plan.out_dir, layout, seed=plan.seed, command=command,
                   accuracy=plan.step.describe() if plan.step is not None else None)
    if failures:
        lines = [f"{t.variant} rows {t.start}..{t.stop - 1}: {message}" for t, message, _ in failures]
        (plan.out_dir / "failures.txt").write_text("\n".join(lines) + "\n")
    if not quiet:
        cells = len(plan.grid.cells)
        print(f"margins {plan.example}: {len(plan.variants)} variant(s) x {cells} cells x {plan.n_plants} plants, "
              f"{outcome.computed} chunks computed, {outcome.skipped} reused, {time.perf_counter() - started:.1f} s")
        if plan.step is not None:
            print(plan.step.caption())
        for path, _ in written:
            print(f"wrote {path}")
        if failures:
            print(f"{len(failures)} chunk(s) failed, see {plan.out_dir / 'failures.txt'}", file=sys.stderr)
    return (1 if failures or not written else 0), written
