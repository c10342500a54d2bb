"""``torch-adaptive tune``: batched random design search for one variant (spec §11.1, §12).

    torch-adaptive tune {example1,example2} --samples N [--seed S] [--variant V] [--method {sobol,lhs}]
                        [--config FILE] [--set NAME=VALUE ...] [--T T] [--dt DT] [--transient T_TR]
                        [--accuracy REL] [--chunk-size C] [--executor {process,thread,serial,dask}]
                        [--workers W] --out DIR

Study options may also come from --config: ``[tune]`` samples, seed, method (flags win).
Candidate 0 is the example's own set; candidates 1..N-1 are drawn log-uniformly (scrambled Sobol
or Latin hypercube) in K, K_2 in [0.5, 200], C_i in [0.05, 20], pi_2 in [0.01, 1], sigma in
[0.01, 10], gammas in [0.002, 2], beta in [0.2, 10], vartheta in [0.1, 5] -- only the parameters
the variant uses; parameters shared by two designs take identical draws for the same seed and
method, so e.g. the proposed and multi_nussbaum searches are paired. Objective: rms_z1 after
the transient, diverged runs ranked last.

Step: the largest grid-compatible step whose metrics (candidate 0, the example's set, on plant 0 and
3 population plants) change by at most REL = ``--accuracy`` (default 1e-3) between dt and dt/2
(``torch_adaptive.studies._accuracy``); ``--dt`` overrides the choice (its error estimated with ``--estimate-error`` or ``--accuracy``). The
step and the error are in the ranked table's caption and the manifest.

The objective's T_tr is ``--transient``, else the config's, else the example's T_tr or T/4 where that leaves
less than half of T; config.toml records it with T, dt, the recording interval and the simulator path.
``--out`` is checked before any work.

Writes DIR/<variant>/ranked.{csv,md}, DIR/<variant>/best.toml (the best set in the config layout,
accepted by ``simulate --config`` and ``ablate --tuned DIR``), the manifest, and the chunks under
DIR/<variant>/chunks/ (a rerun with the same arguments reuses them).
"""

from __future__ import annotations

import argparse
import time

from ..studies._pipeline import finish_tuning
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
    nonnegative_float,
    positive_float,
    positive_int,
    ready_study,
    required_unless,
    study_settings,
    variant_names,
)
from ._common import (
    add_sweep_arguments,
    check_count,
    config_source,
    design_argument,
    given,
    resolve_study,
    study_step,
    study_table,
)


def register(subparsers) -> None:
    """Add the ``tune`` parser."""
    parser = subparsers.add_parser("tune", help="batched random design search for one variant",
                                   description=__doc__.split("\n\n")[0] + "\n\n" + __doc__.split("\n\n")[2],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    required_unless(parser.add_argument("--samples", type=positive_int, default=None, metavar="N",
                                        help="candidate sets, candidate 0 = the example's own"),
                    "[tune] samples in --config")
    parser.add_argument("--seed", type=int, default=None, help="seed of the sample (default: [tune] seed, else 0)")
    complete_help(parser.add_argument("--variant", default=None,
                                      help="variant of spec §8, or MODULE:ATTR: a Design (default: the config's, "
                                           "else proposed)"), variant_names)
    parser.add_argument("--method", choices=("sobol", "lhs"), default=None,
                        help="scrambled Sobol sequence (default) or Latin hypercube")
    add_parameter_arguments(parser)
    parser.add_argument("--T", dest="T", type=positive_float, default=None, help="horizon (default: the example's)")
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the one --accuracy chooses); its error is estimated with "
                             "--estimate-error or --accuracy")
    parser.add_argument("--transient", type=nonnegative_float, default=None,
                        help="T_tr of the objective, < T (default: the config's [run] transient, else the "
                             "example's, or T/4 where that leaves less than half of T)")
    add_accuracy_argument(parser, default=1e-3)
    add_sweep_arguments(parser, default_chunk=None)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder; results in DIR/<variant>/")
    add_overwrite_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate, search, write the ranked table and best.toml; 0, or 1 if a chunk failed."""
    from ..studies._sweep import default_workers
    from ..studies._tuning import plan_tuning

    setup = resolve_study(args)
    out = check_output_dir(args.out, "--out")
    cfg = config_source(args)
    variant, where = given((args.variant, "--variant"), (setup.config.get("variant"), f"{cfg}variant"),
                           ("proposed", "variant"))
    variant = design_argument(variant, where)  # a registered name, or MODULE:ATTR (a Design)
    table = study_table(setup.config, "tune", args.config)
    samples, where = given((args.samples, "--samples"), (table.get("samples"), f"{cfg}[tune] samples"))
    if samples is None:
        raise ValueError("--samples: expected the number of candidate sets (or 'samples' in [tune] of --config)")
    check_count(samples, where, minimum=1)
    seed, where = given((args.seed, "--seed"), (table.get("seed"), f"{cfg}[tune] seed"), (0, "seed"))
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{where} = {seed!r}: expected an integer")
    method, where = given((args.method, "--method"), (table.get("method"), f"{cfg}[tune] method"),
                          ("sobol", "method"))
    if method not in ("sobol", "lhs"):
        raise ValueError(f"{where} {method!r}: expected 'sobol' or 'lhs'")
    workers = default_workers() if args.workers is None else args.workers
    check_study_args(None, args, rows=int(samples), variants=1, rows_flag="--samples")  # before planning
    checked = plan_tuning(setup.example, variant, int(samples), out, seed=int(seed), method=method,
                          base=setup.overrides, run=setup.run, chunk_size=args.chunk_size, workers=workers)  # validates
    check_study_args(checked.tasks, args)  # sizes before work
    setup.check_step(setup.overrides)
    check_output(args, out / variant, figures=False, subfolders=("chunks",))  # what could fail late
    # --- every input is valid: the work starts here
    from ..studies._sweep import open_executor, run_sweep

    step, run_at_step = study_step(setup, args, variant, setup.overrides)  # candidate 0, the example's set
    plan = plan_tuning(setup.example, variant, int(samples), out, seed=int(seed), method=method,
                       base=setup.overrides, run=run_at_step, chunk_size=args.chunk_size, workers=workers,
                       step=step)
    plan = ready_study([plan], args)[0]  # sizes at the chosen step; --allow-large
    claim_output(args, out / variant, figures=False, subfolders=("chunks",),  # one run a variant folder
                 settings=study_settings("tune", plan.tasks, plan.run))

    started = time.perf_counter()
    with open_executor(args.executor, workers) as executor:
        outcome = run_sweep(plan.tasks, executor, desc=f"tune {setup.example}/{variant}")
    return finish_tuning(plan, outcome, started, command=getattr(args, "command_line", None))[0]


