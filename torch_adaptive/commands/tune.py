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
(``torch_adaptive.studies._accuracy``); ``--dt`` overrides the choice and its error is still estimated. The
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
import math
import sys
import time
from dataclasses import dataclass

from . import (
    accuracy_request,
    add_accuracy_argument,
    add_allow_large_argument,
    add_example_argument,
    add_parameter_arguments,
    check_output_dir,
    check_study_args,
    complete_help,
    nonnegative_float,
    positive_float,
    positive_int,
    ready_study,
    required_unless,
    variant_names,
)

EXAMPLES = ("example1", "example2")


def add_sweep_arguments(parser: argparse.ArgumentParser, *, default_chunk: int | None) -> None:
    """``--chunk-size``, ``--executor`` and ``--workers`` (shared by ablate and tune)."""
    from ..studies._sweep import EXECUTORS

    chunk_help = f"rows a chunk (default {default_chunk})" if default_chunk else \
        "rows a chunk (default: N / workers, at most 128)"
    parser.add_argument("--chunk-size", type=positive_int, default=default_chunk, metavar="C", help=chunk_help)
    parser.add_argument("--executor", choices=EXECUTORS, default="process",
                        help="where chunks run: process pool (default), thread pool, serial, or a local dask cluster")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="W",
                        help="workers (default: one a core)")
    add_allow_large_argument(parser)


@dataclass
class StudySetup:
    """The validated inputs of a study command.

    Attributes:
        example: the example. config: the loaded ``--config`` ({} without). sets: parsed ``--set``.
        overrides: the parameters that differ from the example's defaults (config, then --set).
        run: horizon, step and transient of the study (the step is provisional until :meth:`run_at`).
        accuracy: REL of the step choice (``--accuracy``, ``[accuracy] rel``, else 1e-3).
        dt_given: a step from ``--dt`` or the config's ``[run] dt`` (None: chosen by the probe).
        record_every_given: a recording interval from ``--record-every`` or the config (None: from dt).
    """

    example: str
    config: dict
    sets: dict
    overrides: dict
    run: object
    accuracy: float = 1e-3
    dt_given: float | None = None
    record_every_given: float | None = None

    def check_step(self, overrides: dict, delays=()) -> None:
        """Validate the step request before any work (a given dt grid compatible, else some candidate).

        Args:
            overrides: the probed design (spec name -> value). delays: tau of every plant of the study.
        """
        from ..studies._accuracy import check_request

        check_request(self.example, overrides, self.run.t_end, self.run.transient, self.accuracy,
                      dt=self.dt_given, record_every=self.record_every_given, delays=delays)

    def choose_step(self, variant: str, overrides: dict, delays=(), *, log=print):
        """The probe (:func:`~torch_adaptive.studies._accuracy.choose_step`): the study's StepChoice, falling back to
        an error floor's largest step, else the study's default step (:data:`~torch_adaptive.studies._sweep.STUDY_DT`),
        where none meets REL."""
        from ..studies._accuracy import choose_step
        from ..studies._sweep import STUDY_DT

        return choose_step(self.example, variant, overrides, self.run.t_end, self.run.transient, self.accuracy,
                           dt=self.dt_given, record_every=self.record_every_given, delays=delays,
                           fallback_dt=STUDY_DT.get(self.example), log=log,
                           out_of_reach_stops=False)  # a study's probe costs far less than the study: find a floor

    def run_at(self, step):
        """The study's :class:`~torch_adaptive.studies._sweep.StudyRun` at a StepChoice's dt."""
        from ..studies._sweep import run_with_step

        return run_with_step(self.run, step.dt, self.record_every_given)


def resolve_transient(config: dict, t_end: float, spec_transient: float, given: float | None = None, *,
                      source: str = "--config") -> tuple[float, str]:
    """T_tr of a run of horizon T (flag > configuration > the studies' rule), and how it was chosen.

    1. ``given`` (``--transient``);
    2. the configuration's recorded T_tr (:func:`~torch_adaptive.design._config.recorded_transient`) where it was
       recorded for this horizon (the file's ``[run] T`` is T, or absent): a file records T_tr together with
       its T, and a horizon changed on the command line takes the rule instead;
    3. :func:`~torch_adaptive.studies._sweep.study_transient`: the example's T_tr, or T / 4 where that leaves
       less than half of T (the rule of ``ablate`` and ``tune``).

    Returns:
        (T_tr, one line for the output, e.g. ``"T_tr = 0.05 = T/4 (the example's 10 leaves less than half of
        T = 0.2)"``).

    Raises:
        ValueError: if T_tr >= T (no sample after the transient: every metric after it would be NaN), naming
            where it came from; or a recorded T_tr that is not a finite number >= 0.
    """
    from ..design._config import recorded_transient
    from ..studies._sweep import study_transient

    t_end = float(t_end)
    recorded = recorded_transient(config, source)
    file_horizon = config.get("run", {}).get("T")
    for_this_horizon = file_horizon is None or math.isclose(float(file_horizon), t_end, rel_tol=1e-12)
    if given is not None:
        transient, origin, how = float(given), "--transient", " (--transient)"
    elif recorded is not None and for_this_horizon:
        transient, key = recorded
        origin = f"{source}: {key}"
        how = f" ({origin})"
    else:
        transient = study_transient(float(spec_transient), t_end)
        origin = "the example's T_tr"
        if transient == spec_transient:
            why, how = ["the example's"], ""
        else:
            why, how = [f"the example's {spec_transient:g} leaves less than half of T = {t_end:g}"], " = T/4"
        if recorded is not None:
            why.append(f"the {recorded[1]} {recorded[0]:g} of {source} was recorded for T = {float(file_horizon):g}")
        how += f" ({'; '.join(why)})"
    if not (math.isfinite(transient) and 0 <= transient < t_end):
        raise ValueError(f"{origin} {transient:g}: expected a transient T_tr < T = {t_end:g} (no sample after "
                         "the transient: every metric after it would be NaN)")
    return transient, f"T_tr = {transient:g}{how}"


def resolve_study(args: argparse.Namespace, examples=EXAMPLES) -> StudySetup:
    """Validate example, --config, --set, --T, --dt, --record-every, --transient and --accuracy (flags > config >
    defaults).

    T_tr is :func:`resolve_transient`'s (``--transient`` where the command has it, else the
    config's ``[run] transient`` or study record recorded for this T, else the example's T_tr or T/4); the
    simulator path is the config's (:func:`~torch_adaptive.design._config.recorded_path`), else ``"fused"``.

    The step of the returned run is provisional (the given one, else the study's default, else the finest
    candidate compatible with the grid); the probe that chooses it runs later (:meth:`StudySetup.choose_step`).

    Raises:
        ValueError: naming the offending value.
    """
    from ..design._config import load_config, parse_set
    from ..design._examples import get_example
    from ..design._examples import resolve_config as resolve
    from ..studies._sweep import default_run

    config = load_config(args.config) if getattr(args, "config", None) else {}
    sets = parse_set(getattr(args, "sets", None) or [])
    example = args.example or config.get("example")
    if example is None:
        raise ValueError(f"example: expected one of {list(examples)} (positional or 'example' in --config)")
    if example not in examples:
        raise ValueError(f"example: unknown example {example!r}; expected one of {list(examples)}")
    if args.example and config.get("example") and config["example"] != args.example:
        raise ValueError(f"example: {args.example!r} on the command line but {config['example']!r} in "
                         f"--config {args.config}")
    params = resolve(example, config, sets)
    defaults = get_example(example).defaults()
    overrides = {k: v for k, v in params.items() if v is not None and v != defaults[k]}
    run_table = config.get("run", {})
    t_end = getattr(args, "T", None) or run_table.get("T")
    dt = getattr(args, "dt", None) or run_table.get("dt")
    record_every = getattr(args, "record_every", None) or run_table.get("record_every")
    for name, value in (("T", t_end), ("dt", dt), ("record_every", record_every)):
        if value is not None and (isinstance(value, bool) or not float(value) > 0 or not math.isfinite(value)):
            raise ValueError(f"--{name.replace('_', '-')} {value!r}: expected a finite number > 0")
    from ..design._config import recorded_path
    from ..studies._accuracy import DEFAULT_REL, check_request
    from ..studies._sweep import STUDY_DT, run_with_step

    accuracy = accuracy_request(args, config, default=DEFAULT_REL)
    spec = get_example(example)
    horizon = float(spec.t_end if t_end is None else t_end)
    transient, _ = resolve_transient(config, horizon, spec.transient, getattr(args, "transient", None),
                                     source=f"--config {args.config}" if getattr(args, "config", None) else "--config")
    from ..sim._budget import step_count

    step_count(horizon, float(dt or STUDY_DT.get(example, spec.dt)), "T")  # T / dt overflowing: named, before work
    provisional = dt
    if dt is None:  # the study's default step if the grid allows it, else the finest compatible candidate
        rules = check_request(example, overrides, horizon, transient, accuracy, record_every=record_every)
        default = STUDY_DT.get(example, spec.dt)
        provisional = default if rules.violation(default) is None else rules.compatible()[-1]
    run = default_run(example, t_end=t_end, dt=provisional, transient=transient, path=recorded_path(config) or "fused")
    if record_every is not None:
        run = run_with_step(run, run.dt, float(record_every))
    return StudySetup(example, config, sets, overrides, run, accuracy=accuracy,
                      dt_given=None if dt is None else float(dt),
                      record_every_given=None if record_every is None else float(record_every))


STUDY_KEYS = {"ablation": {"variants": list, "seed": int}, "tune": {"samples": int, "seed": int, "method": str}}


def study_table(config: dict, name: str, path) -> dict:
    """The study options of a configuration file: ``[ablation]`` (variants, seed) or ``[tune]``
    (samples, seed, method); the other keys of the table are the record the commands write
    (:data:`~torch_adaptive.design._config.TABLE_KEYS`; :func:`~torch_adaptive.design._config.load_config` refuses
    unknown ones).

    Raises:
        ValueError: naming the file, if the table or a known key has the wrong type.
    """
    table = config.get(name, {})
    if not isinstance(table, dict):
        raise ValueError(f"--config {path}: '{name}' must be a table ([{name}])")
    for key, kind in STUDY_KEYS[name].items():
        if key in table and (isinstance(table[key], bool) or not isinstance(table[key], kind)):
            raise ValueError(f"--config {path}: [{name}] {key} must be of type {kind.__name__}, got {table[key]!r}")
    return {k: table[k] for k in STUDY_KEYS[name] if k in table}


def _check_int(value, name: str, minimum: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
        bound = f" >= {minimum}" if minimum is not None else ""
        raise ValueError(f"--{name} {value!r}: expected an integer{bound}")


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
                                      help="variant of spec §8 (default: the config's, else proposed)"), variant_names)
    parser.add_argument("--method", choices=("sobol", "lhs"), default=None,
                        help="scrambled Sobol sequence (default) or Latin hypercube")
    add_parameter_arguments(parser)
    parser.add_argument("--T", dest="T", type=positive_float, default=None, help="horizon (default: the example's)")
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the one --accuracy chooses); its error is still estimated")
    parser.add_argument("--transient", type=nonnegative_float, default=None,
                        help="T_tr of the objective, < T (default: the config's [run] transient, else the "
                             "example's, or T/4 where that leaves less than half of T)")
    add_accuracy_argument(parser, default=1e-3)
    add_sweep_arguments(parser, default_chunk=None)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder; results in DIR/<variant>/")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate, search, write the ranked table and best.toml; 0, or 1 if a chunk failed."""
    from ..design._variants import DESIGNS
    from ..studies._sweep import default_workers
    from ..studies._tuning import plan_tuning

    setup = resolve_study(args)
    out = check_output_dir(args.out, "--out")
    variant = args.variant or setup.config.get("variant") or "proposed"
    if variant not in DESIGNS:
        raise ValueError(f"--variant {variant!r}: unknown variant; expected one of {list(DESIGNS)}")
    table = study_table(setup.config, "tune", args.config)
    samples = args.samples or table.get("samples")
    if samples is None:
        raise ValueError("--samples: expected the number of candidate sets (or 'samples' in [tune] of --config)")
    _check_int(samples, "samples", minimum=1)
    seed = args.seed if args.seed is not None else table.get("seed", 0)
    _check_int(seed, "seed")
    method = args.method or table.get("method", "sobol")
    if method not in ("sobol", "lhs"):
        raise ValueError(f"--method {method!r}: expected 'sobol' or 'lhs'")
    workers = args.workers or default_workers()
    check_study_args(None, args, rows=int(samples), variants=1, rows_flag="--samples")  # before planning
    checked = plan_tuning(setup.example, variant, int(samples), out, seed=int(seed), method=method,
                          base=setup.overrides, run=setup.run, chunk_size=args.chunk_size, workers=workers)  # validates
    check_study_args(checked.tasks, args)  # sizes before work
    setup.check_step(setup.overrides)
    # --- every input is valid: the work starts here
    from ..studies._sweep import open_executor, run_sweep

    step = setup.choose_step(variant, setup.overrides)  # probed on candidate 0, the example's set
    plan = plan_tuning(setup.example, variant, int(samples), out, seed=int(seed), method=method,
                       base=setup.overrides, run=setup.run_at(step), chunk_size=args.chunk_size, workers=workers,
                       step=step)
    plan = ready_study([plan], args)[0]  # sizes at the chosen step; --allow-large

    started = time.perf_counter()
    with open_executor(args.executor, workers) as executor:
        outcome = run_sweep(plan.tasks, executor, desc=f"tune {setup.example}/{variant}")
    return finish_tuning(plan, outcome, started, command=getattr(args, "command_line", None))[0]


def finish_tuning(plan, outcome, started: float, *, command=None, quiet: bool = False) -> tuple[int, list]:
    """Rank, write the outputs and the manifest of a finished search.

    Returns:
        (0, or 1 if a chunk failed; [(path, description)] of the files written).
    """
    from ..design._config import write_manifest
    from ..studies._tuning import collect_tuning, write_tuning

    failures = outcome.write_failures(plan.out_dir / "failures.txt")
    if not outcome.frames:
        print(f"tune {plan.example}/{plan.variant}: every chunk failed, see {failures}", file=sys.stderr)
        return 1, []
    ranked = collect_tuning(plan, outcome)
    written = write_tuning(plan, ranked)
    layout = {"example": plan.example, "variant": plan.variant,
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                      "transient": plan.run.transient, "path": plan.run.path},
              "parameters": dict(plan.base),
              "tune": {"samples": len(plan.candidates), "method": plan.method, "seed": plan.seed,
                       "parameters": list(plan.parameters), "transient": plan.run.transient}}
    if plan.step is not None:
        layout["accuracy"] = plan.step.config_table()
    write_manifest(plan.out_dir, layout, seed=plan.seed, command=command,
                   accuracy=plan.step.describe() if plan.step is not None else None)
    if not quiet:
        best = ranked.iloc[0]
        print(f"tune {plan.example}/{plan.variant}: {len(ranked)} candidates, {outcome.computed} chunks computed, "
              f"{outcome.skipped} reused, {time.perf_counter() - started:.1f} s; best candidate "
              f"{int(best['candidate'])}: rms_z1 = {best['score']:.4g}")
        if plan.step is not None:
            print(plan.step.caption())
        for path, _ in written:
            print(f"wrote {path}")
        if failures:
            print(f"{len(outcome.failures)} chunk(s) failed, see {failures}", file=sys.stderr)
    return (0 if outcome.ok else 1), written
