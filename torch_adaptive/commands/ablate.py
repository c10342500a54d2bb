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
variant, on plant 0 and 7 population plants) change by at most REL = ``--accuracy`` (default 1e-3)
between dt and dt/2, tau >= dt for every plant (``torch_adaptive.studies._accuracy``); where none does, 1e-3 s
(Example 1) / 1e-2 min (Example 2, spec §7). ``--dt`` overrides the choice; its error is estimated
only with ``--estimate-error`` or an explicit ``--accuracy`` (probe runs are cached on disk). The step and its
error are in the summary's caption and the manifest.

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
from pathlib import Path

from ..studies._pipeline import execute_ablation, execute_seed_study
from . import (
    add_accuracy_argument,
    add_example_argument,
    add_overwrite_argument,
    add_parameter_arguments,
    add_record_argument,
    check_output,
    check_output_dir,
    check_study_args,
    claim_output,
    complete_help,
    nonnegative_float,
    positive_float,
    positive_int,
    ready_study,
    study_settings,
    variant_names,
)
from ._common import (
    add_sweep_arguments,
    check_count,
    check_names,
    config_source,
    given,
    resolve_study,
    study_step,
    study_table,
)

EXAMPLES = ("example1", "example2")


def register(subparsers) -> None:
    """Add the ``ablate`` parser."""
    parser = subparsers.add_parser("ablate", help="run every variant over a random population of plants",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    complete_help(parser.add_argument("--variants", nargs="+", default=None, metavar="VARIANT",
                                      help="variants of spec §8 or MODULE:ATTR (a Design) (default: all 13)"),
                  variant_names)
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
                        help="RK4 step (default: the one --accuracy chooses); its error is estimated with "
                             "--estimate-error or --accuracy")
    parser.add_argument("--transient", type=nonnegative_float, default=None, metavar="T_TR",
                        help="T_tr of the metrics (default: the config's, else the example's, or T/4 when that "
                             "leaves less than half of T)")
    add_accuracy_argument(parser, default=1e-3)
    add_record_argument(parser)
    add_sweep_arguments(parser, default_chunk=64)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    add_overwrite_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate everything, run the sweep, write tables, figures and the manifest; 0, or 1 if a chunk failed."""
    from ..design._registry import design_name
    from ..design._variants import VARIANTS
    from ..studies._ablation import DEFAULT_PLANTS, plan_ablation, population_delays, probe_variant
    from ..studies._tuning import load_tuned

    check_output_dir(args.out, "--out")  # before any work: an unwritable --out must not fail every chunk
    setup = resolve_study(args, EXAMPLES)
    cfg = config_source(args)
    plants = check_count(*given((args.plants, "--plants"), (setup.config.get("run", {}).get("plants"),
                                                             f"{cfg}[run] plants"), (DEFAULT_PLANTS, "plants")))
    table = study_table(setup.config, "ablation", args.config)
    variants, where = given((args.variants, "--variants"), (table.get("variants"), f"{cfg}[ablation] variants"),
                            (list(VARIANTS), "variants"))
    variants = [design_name(v) for v in check_names(variants, where)]  # MODULE:ATTR (a Design) -> its name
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
    check_output(args, subfolders=("chunks", "figures"))  # what could fail late: checked before the work
    # --- every input is valid: the work starts here
    step, run_at_step = study_step(setup, args, probed, probed_design, delays)  # no probe for a given --dt
    plans = [plan_ablation(setup.example, folder, run=run_at_step, step=step, seed=s, **settings)
             for s, folder in folders.items()]
    plans = ready_study(plans, args)  # sizes at the chosen step; --allow-large
    claim_output(args, subfolders=("chunks", "figures"),  # another run's folder refused (before the sweep)
                 settings=study_settings("ablate", [t for plan in plans for t in plan.all_tasks], plans[0].run))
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


