"""``torch-adaptive tune``: batched random design search for one variant (spec §11.1, §12).

    torch-adaptive tune EXAMPLE --samples N [--seed S] [--variant V] [--method {sobol,lhs}]
                        [--objective {nominal,mean,qP,cvarP}] [--population M] [--population-seed S]
                        [--max-frac-sat F] [--max-tv X]
                        [--refine adam --refine-steps N [--refine-starts K] [--refine-lr LR]]
                        [--config FILE] [--set NAME=VALUE ...] [--T T] [--dt DT] [--transient T_TR]
                        [--accuracy REL] [--chunk-size C] [--executor {process,thread,serial,dask}]
                        [--workers W] --out DIR

EXAMPLE: example1, example2, a registered example or MODULE:ATTR (an ExampleSpec of any order n, which
declares its ranges, ExampleSpec.tuning_ranges, where n != 2, and its population, ExampleSpec.population; a
missing one is named before any work). Study options may also come from --config: ``[tune]`` samples,
seed, method, objective, plants, population_seed, max_frac_sat, max_tv (flags win).
Candidate 0 is the example's own set; candidates 1..N-1 are drawn log-uniformly (scrambled Sobol
or Latin hypercube) in the example's ranges, by default (n = 2) K, K_2 in [0.5, 200], C_i in [0.05, 20],
pi_2 in [0.01, 1], sigma in [0.01, 10], gammas in [0.002, 2], beta in [0.2, 10], vartheta in [0.1, 5]
-- only the parameters the variant uses; parameters shared by two designs take identical draws for the
same seed and method, so e.g. the proposed and multi_nussbaum searches are paired.

Objective (--objective): nominal (default), rms_z1 after the transient on the nominal plant; or mean,
qP (the P % quantile, e.g. q90) or cvarP (the mean of the worst P %, e.g. cvar10) of rms_z1_late over
M = --population plants (default 16; plant 0 nominal; seed --population-seed, default --seed) of the
example's population, a diverged plant counted as +inf. Constraints: --max-frac-sat F (0..1) and
--max-tv X limit frac_sat and tv_u (a population: the largest over the bounded plants); a candidate
that violates one is infeasible and ranks after the feasible ones (marked in the status column);
candidates with a diverged plant rank last. A winner that saturates more than half of the time
(frac_sat > 0.5) is flagged bang-bang: a warning on stderr, in the caption and in best.toml. The winner
alone is re-run at dt/2 (on the same workers, stored in chunks/winner/) and compared with its run at dt: its own
numerical error is in the caption and best.toml.

Refinement (--refine adam): after the search, the K = --refine-starts (default 4) best feasible candidates are
refined by N = --refine-steps Adam steps (rate --refine-lr in log space, default 0.05) on a smooth surrogate of
the objective on the same plants (mean; a smooth maximum for qP, cvarP), through simulate(grad=True); each
refined set is re-scored exactly as the search's candidates and ranked with them (column refined; a refined set
that violates a constraint is infeasible). The plant-steps of the search, the refinement (a gradient counted as
the forward passes it costs) and the re-scoring are in the caption and the manifest (docs/gradients.md).

Step: the largest grid-compatible step whose metrics (candidate 0, the example's set, on plant 0 and
7 population plants) change by at most REL = ``--accuracy`` (default 1e-3) between dt and dt/2
(``torch_adaptive.studies._accuracy``); ``--dt`` overrides the choice (its error estimated with
``--estimate-error`` or ``--accuracy``). The probe's record is in the manifest; the ranked table's caption gives
the winner's own error.

The objective's T_tr is ``--transient``, else the config's, else the example's T_tr or T/4 where that leaves
less than half of T; config.toml records it with T, dt, the recording interval and the simulator path.
``--out`` is checked before any work.

Writes DIR/<variant>/ranked.csv (every candidate, every column), ranked.md (the best 20: the searched
parameters, the objective, the constraint metrics, the bounded share, the status), population.csv (a
population objective: every run), best.toml (the best set in the config layout, accepted by
``simulate --config`` and ``ablate --tuned DIR``), the manifest, and the chunks under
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
                                   description="\n\n".join(__doc__.split("\n\n")[i] for i in (0, 2, 3)),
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
    parser.add_argument("--objective", default=None, metavar="NAME",
                        help="nominal (default: rms_z1 on the nominal plant), mean, qP (e.g. q90) or cvarP (e.g. "
                             "cvar10) of rms_z1_late over the population")
    parser.add_argument("--population", type=int, default=None, metavar="M",
                        help="plants of a population objective, plant 0 nominal (default 16)")
    parser.add_argument("--population-seed", dest="population_seed", type=int, default=None, metavar="S",
                        help="seed of the objective's population (default: --seed)")
    parser.add_argument("--max-frac-sat", dest="max_frac_sat", type=float, default=None, metavar="F",
                        help="constraint: frac_sat <= F (0..1); violators rank after the feasible candidates")
    parser.add_argument("--max-tv", dest="max_tv", type=float, default=None, metavar="X",
                        help="constraint: tv_u <= X (>= 0); violators rank after the feasible candidates")
    parser.add_argument("--refine", default=None, metavar="METHOD",
                        help="after the search, refine the best feasible candidates by gradient: adam")
    parser.add_argument("--refine-steps", dest="refine_steps", type=int, default=None, metavar="N",
                        help="Adam steps a refined candidate (with --refine; default 10)")
    parser.add_argument("--refine-starts", dest="refine_starts", type=int, default=None, metavar="K",
                        help="best feasible candidates refined (with --refine; default 4)")
    parser.add_argument("--refine-lr", dest="refine_lr", type=float, default=None, metavar="LR",
                        help="Adam's learning rate in log space (with --refine; default 0.05)")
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
    from ..studies._tuning import check_declarations, plan_tuning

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
    objective, constraints = study_objective(args, setup.config, cfg, int(seed))
    refinement = study_refinement(args)
    workers = default_workers() if args.workers is None else args.workers
    check_declarations(setup.example, objective)  # every declaration the example lacks, named at once
    check_study_args(None, args, rows=int(samples) * objective.plants, variants=1, rows_flag="--samples")
    search = dict(seed=int(seed), method=method, base=setup.overrides, chunk_size=args.chunk_size, workers=workers,
                  objective=objective, constraints=constraints)
    checked = plan_tuning(setup.example, variant, int(samples), out, run=setup.run, **search)  # validates
    check_study_args(checked.tasks, args)  # sizes before work
    delays = [] if checked.population is None else [float(t) for t in checked.population["tau"]]
    setup.check_step(setup.overrides, delays)
    check_output(args, out / variant, figures=False, subfolders=("chunks",))  # what could fail late
    # --- every input is valid: the work starts here
    from ..studies._sweep import open_executor, run_sweep

    step, run_at_step = study_step(setup, args, variant, setup.overrides, delays)  # candidate 0, the example's set
    plan = plan_tuning(setup.example, variant, int(samples), out, run=run_at_step, step=step, **search)
    plan = ready_study([plan], args)[0]  # sizes at the chosen step; --allow-large
    plan.refinement = refinement  # applied after the search (collect_tuning)
    claim_output(args, out / variant, figures=False, subfolders=("chunks",),  # one run a variant folder
                 settings=study_settings("tune", plan.tasks, plan.run))

    started = time.perf_counter()
    with open_executor(args.executor, workers) as executor:
        outcome = run_sweep(plan.tasks, executor, desc=f"tune {setup.example}/{variant}")
        return finish_tuning(plan, outcome, started, command=getattr(args, "command_line", None),
                             executor=executor)[0]  # the winner's dt/2 re-run on the pool too




def study_refinement(args: argparse.Namespace):
    """The :class:`~torch_adaptive.studies._tuning.Refinement` of ``--refine`` and its flags (None without it),
    checked before any work.

    Raises:
        ValueError: naming the flag: an unknown method, steps or starts < 1, a rate <= 0, a --refine-* flag
            without --refine.
    """
    from ..studies._tuning import Refinement

    flags = {"steps": ("--refine-steps", getattr(args, "refine_steps", None)),
             "starts": ("--refine-starts", getattr(args, "refine_starts", None)),
             "lr": ("--refine-lr", getattr(args, "refine_lr", None))}
    method = getattr(args, "refine", None)
    if method is None:
        given_flags = [flag for flag, value in flags.values() if value is not None]
        if given_flags:
            raise ValueError(f"{', '.join(given_flags)}: only with --refine adam")
        return None
    return Refinement(method=str(method), **{key: value for key, (_, value) in flags.items() if value is not None})


def study_objective(args: argparse.Namespace, config: dict, cfg: str, seed: int):
    """The objective and constraints of a search: ``--objective``, ``--population``, ``--population-seed``,
    ``--max-frac-sat``, ``--max-tv``, else the config's ``[tune]`` objective, plants, population_seed,
    max_frac_sat, max_tv (the record tune writes), checked before any work.

    Returns:
        (:class:`~torch_adaptive.studies._tuning.Objective`, :class:`~torch_adaptive.studies._tuning.Constraints`).

    Raises:
        ValueError: naming the flag or key: an unknown objective, M < 1 or M with ``nominal``, a share outside
            [0, 1], a negative or infinite TV, a value of the wrong type.
    """
    from ..studies._tuning import Constraints, parse_objective

    table = config.get("tune", {}) if isinstance(config.get("tune", {}), dict) else {}
    name, where = given((args.objective, "--objective"), (table.get("objective"), f"{cfg}[tune] objective"),
                        ("nominal", "--objective"))
    plants, plants_where = given((args.population, "--population"), (table.get("plants"), f"{cfg}[tune] plants"))
    pop_seed, seed_where = given((args.population_seed, "--population-seed"),
                                 (table.get("population_seed"), f"{cfg}[tune] population_seed"), (seed, "--seed"))
    if isinstance(pop_seed, bool) or not isinstance(pop_seed, int):
        raise ValueError(f"{seed_where} = {pop_seed!r}: expected an integer")
    objective = parse_objective(name, plants, pop_seed, where=where, plants_where=plants_where)
    limits = {}
    for key, flag in (("max_frac_sat", "--max-frac-sat"), ("max_tv", "--max-tv")):
        value, source = given((getattr(args, key), flag), (table.get(key), f"{cfg}[tune] {key}"))
        if value is not None:
            try:
                Constraints(**{key: value})
            except ValueError as err:  # the message names the flag; name where the value came from
                raise ValueError(str(err).replace(flag, source, 1)) from None
        limits[key] = value
    return objective, Constraints(**limits)
