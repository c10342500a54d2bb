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
from pathlib import Path

from ..studies._pipeline import execute_margins
from . import (
    add_accuracy_argument,
    add_example_argument,
    add_overwrite_argument,
    add_parameter_arguments,
    check_output,
    check_output_dir,
    check_study_args,
    claim_output,
    complete_help,
    positive_float,
    positive_int,
    ready_study,
    study_settings,
    variant_names,
)
from ._common import add_sweep_arguments, check_count, check_names, config_source, given, resolve_study, study_step

EXAMPLES = ("example1", "example2")


def register(subparsers) -> None:
    """Add the ``margins`` parser."""
    parser = subparsers.add_parser("margins", help="failure rate and tracking over a delay x actuator-limit grid",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    complete_help(parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                                      help="variants of the registry or MODULE:ATTR (a Design) (default: proposed)"),
                  variant_names)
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
                        help="RK4 step (default: the one --accuracy chooses); its error is estimated with "
                             "--estimate-error or --accuracy")
    add_accuracy_argument(parser, default=1e-3)
    add_sweep_arguments(parser, default_chunk=128)
    parser.add_argument("--no-figures", action="store_true", help="skip the heatmaps")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    add_overwrite_argument(parser)
    parser.set_defaults(func=run)


def plan_from_args(args: argparse.Namespace):
    """(setup, plan settings) validated from the arguments, before any work."""
    from ..design._registry import design_name
    from ..studies._margins import DEFAULT_PLANTS, MarginGrid, default_grid, parse_axis, plan_margins

    check_output_dir(args.out, "--out")
    setup = resolve_study(args, EXAMPLES)
    table = setup.config.get("margins", {})  # a config.toml written by margins repeats its map
    scales, limits = default_grid(setup.example, given=args.tau_scale is not None and args.u_max is not None)
    axes = {}
    for key, text, flag, default in (("tau_scales", args.tau_scale, "--tau-scale", scales),
                                     ("u_limits", args.u_max, "--u-max", limits)):  # flag > config > default
        from_table = None if text is not None else _axis_of(table, key, args.config)
        axes[key] = from_table if from_table is not None else parse_axis(default if text is None else text, flag)
    tau_scales, u_limits = axes["tau_scales"], axes["u_limits"]
    cfg = config_source(args)
    seed, where = given((args.seed, "--seed"), (table.get("seed"), f"{cfg}[margins] seed"), (0, "seed"))
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{where} = {seed!r}: expected an integer")
    variants, where = given((args.variants, "--variants"), (table.get("variants"), f"{cfg}[margins] variants"),
                            (["proposed"], "variants"))
    n_plants = check_count(*given((args.plants, "--plants"), (table.get("plants"), f"{cfg}[margins] plants"),
                                  (DEFAULT_PLANTS, "plants")))
    chunk_size = check_count(*given((args.chunk_size, "--chunk-size"), (128, "chunk size")))
    settings = dict(variants=[design_name(v) for v in check_names(variants, where)],  # MODULE:ATTR -> its name
                    grid=MarginGrid(tau_scales, u_limits),
                    n_plants=n_plants, seed=seed, base=setup.overrides, chunk_size=chunk_size)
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
    check_output(args, figures=not args.no_figures, subfolders=("chunks",))  # what could fail late
    # --- every input is valid: the work starts here
    step, run_at_step = study_step(setup, args, probed, setup.overrides, delays)  # no probe for a given --dt
    plan = plan_margins(setup.example, Path(args.out), run=run_at_step, step=step, **settings)
    plan = ready_study([plan], args)[0]  # sizes at the chosen step; --allow-large
    claim_output(args, figures=not args.no_figures, subfolders=("chunks",),  # another run's folder refused
                 settings=study_settings("margins", plan.all_tasks, plan.run))
    return execute_margins(plan, args.executor, args.workers, command=getattr(args, "command_line", None),
                           figures=not args.no_figures)


