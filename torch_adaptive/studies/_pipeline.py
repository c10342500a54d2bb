"""The study commands' pipeline below the command line: a study's validated setup and step choice
(:class:`StudySetup`), the transient rule of a run (:func:`resolve_transient`), and what follows a sweep: rank or
collect, write the tables, figures and manifest, report (``finish_*``; ``execute_*`` run a planned study on a fresh
executor first). ``torch-adaptive tune``, ``ablate``, ``margins`` and ``reproduce`` call these; nothing here reads
argparse.

Nothing here imports torch at import time.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..design._parameters import RunSettings

EXAMPLES = ("example1", "example2")


@dataclass
class StudySetup:
    """The validated inputs of a study command.

    Attributes:
        example: the example. config: the loaded ``--config`` ({} without). sets: parsed ``--set``.
        overrides: the parameters that differ from the example's defaults (config, then --set).
        run: horizon, step and transient of the study, the one run-settings record
            (:class:`~torch_adaptive.design._parameters.RunSettings`; the step is provisional until :meth:`run_at`).
        accuracy: REL of the step choice (``--accuracy``, ``[accuracy] rel``, else 1e-3).
        dt_given: a step from ``--dt`` or the config's ``[run] dt`` (None: chosen by the probe).
        record_every_given: a recording interval from ``--record-every`` or the config (None: from dt).
    """

    example: str
    config: dict
    sets: dict
    overrides: dict
    run: RunSettings
    accuracy: float = 1e-3
    dt_given: float | None = None
    record_every_given: float | None = None

    def check_step(self, overrides: dict, delays=()) -> None:
        """Validate the step request before any work (a given dt grid compatible, else some candidate).

        Args:
            overrides: the probed design (spec name -> value). delays: tau of every plant of the study.
        """
        from ._accuracy import check_request

        check_request(self.example, overrides, self.run.t_end, self.run.transient, self.accuracy,
                      dt=self.dt_given, record_every=self.record_every_given, delays=delays)

    def choose_step(self, variant: str, overrides: dict, delays=(), *, log=print):
        """The probe (:func:`~torch_adaptive.studies._accuracy.choose_step`): the study's StepChoice, falling back to
        an error floor's largest step, else the study's default step (:data:`~torch_adaptive.studies._sweep.STUDY_DT`),
        where none meets REL."""
        from ._accuracy import choose_step
        from ._sweep import STUDY_DT

        return choose_step(self.example, variant, overrides, self.run.t_end, self.run.transient, self.accuracy,
                           dt=self.dt_given, record_every=self.record_every_given, delays=delays,
                           fallback_dt=STUDY_DT.get(self.example), log=log,
                           out_of_reach_stops=False)  # a study's probe costs far less than the study: find a floor

    def run_at(self, step):
        """The study's :class:`~torch_adaptive.studies._sweep.StudyRun` at a StepChoice's dt."""
        from ._sweep import run_with_step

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
    from ..base._checks import check_transient
    from ..design._config import recorded_transient
    from ._sweep import study_transient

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
    transient = check_transient(transient, t_end, origin)  # the API's rule (simulate, default_run)
    return transient, f"T_tr = {transient:g}{how}"


def finish_tuning(plan, outcome, started: float, *, command=None, quiet: bool = False, ranked=None,
                  winners=None, executor=None) -> tuple[int, list]:
    """Rank, write the outputs and the manifest of a finished search.

    Args:
        plan, outcome: the search and its sweep. started: its start (perf_counter).
        ranked: the ranked frame when the caller has it (:func:`collect_tuning`, run once: it refines).
        winners: a sweep outcome holding the winner's dt/2 re-run (:func:`winner_tasks`), e.g. the winners of
            several searches run side by side; None: it runs here, on ``executor`` (None: this process).

    Returns:
        (0, or 1 if a chunk failed; [(path, description)] of the files written).
    """
    from ..design._config import write_manifest
    from ..design._registry import config_text
    from ._tuning import collect_tuning, winner_error, winner_warnings, write_tuning

    failures = outcome.write_failures(plan.out_dir / "failures.txt")
    if not outcome.frames:
        print(f"tune {plan.example}/{plan.variant}: every chunk failed, see {failures}", file=sys.stderr)
        return 1, []
    ranked = collect_tuning(plan, outcome) if ranked is None else ranked
    if not len(ranked):  # a population objective's candidates all lost a chunk
        print(f"tune {plan.example}/{plan.variant}: no candidate has all its runs, see {failures}", file=sys.stderr)
        return 1, []
    try:  # the winner at dt and re-run at dt/2: its own error; a failed re-run loses none of the search's outputs
        error = winner_error(plan, ranked, winners, executor=executor)
    except Exception as err:  # noqa: BLE001 - reported; the caption says the error was not measured
        error = None
        print(f"tune {plan.example}/{plan.variant}: the winner's re-run at dt/2 failed ({type(err).__name__}: "
              f"{' '.join(str(err).split())[:300]}); its numerical error is not measured", file=sys.stderr)
    warnings = winner_warnings(ranked, plan.objective)
    for warning in warnings:  # also in ranked.md's caption and best.toml
        print(f"tune {plan.example}/{plan.variant}: WARNING: {warning}", file=sys.stderr)
    written = write_tuning(plan, ranked, error=error, warnings=warnings)
    layout = {"example": config_text("example", plan.example), "variant": config_text("design", plan.variant),
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "record_every": plan.run.record_every,
                      "transient": plan.run.transient, "path": plan.run.path},
              "parameters": dict(plan.base),
              "tune": plan.record()}
    if plan.step is not None:
        layout["accuracy"] = plan.step.config_table()
    write_manifest(plan.out_dir, layout, seed=plan.seed, command=command,
                   accuracy={**(plan.step.describe() if plan.step is not None else {}),  # the probe (candidate 0)
                             **({"winner": {"candidate": error.candidate, **error.record()}}  # the winner's own
                                if error is not None else {})})
    if not quiet:
        best = ranked.iloc[0]
        print(f"tune {plan.example}/{plan.variant}: {len(ranked)} candidates, {outcome.computed} chunks computed, "
              f"{outcome.skipped} reused, {time.perf_counter() - started:.1f} s; best candidate "
              f"{int(best['candidate'])}: {plan.objective.column} = {best['score']:.4g} ({best['status']})")
        if error is not None:
            print(error.caption())
        for path, _ in written:
            print(f"wrote {path}")
        if failures:
            print(f"{len(outcome.failures)} chunk(s) failed, see {failures}", file=sys.stderr)
    return (0 if outcome.ok else 1), written


def execute_ablation(plan, executor_kind: str, workers: int | None, *, command=None, progress: bool = True) -> int:
    """Run a planned ablation on a fresh executor and write its outputs; return the exit status."""
    from ._sweep import open_executor, run_sweep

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
    from ._sweep import open_executor, run_sweep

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
    from ._ablation import collect_ablation
    from ._summary import MAIN_METRICS, seed_variability, summarize_population, write_tables
    from ._table_text import table_labels, table_notes

    summaries, missing = {}, []
    for plan in plans:
        frame = collect_ablation(plan, outcome)
        if len(frame):
            summaries[plan.seed] = summarize_population(frame)
        else:
            missing.append(plan.seed)
    if not summaries:
        return []
    numeric, display = seed_variability(summaries, labels=table_labels())
    first = plans[0]
    caption = (f"Population variability on {first.example}: the ablation summary for {len(summaries)} populations "
               f"of {len(first.population)} plants each (seeds {', '.join(str(s) for s in summaries)}; each in "
               f"seed_<seed>/), T = {first.run.t_end:g}, dt = {first.run.dt:g}, transient {first.run.transient:g}"
               f"{' (tuned sets)' if first.tuned else ''}: per variant and statistic its value for each seed, "
               "mean ± std (ddof = 1) and [min, max] across the seeds; means among the bounded plants, CVaR over "
               "all plants (a diverged plant counted as +inf); the standard deviations among bounded are in the "
               "CSV; n/a: the design has no such signal"
               + (f"; seeds without any result: {missing}" if missing else ""))
    notes = table_notes(first.example, display["variant"], MAIN_METRICS, out)
    paths = write_tables(numeric, display, out / "seed_variability", caption, step=first.step, notes=notes)
    return [(paths["md"], f"{first.example}: how much each summary statistic moves between the populations "
                          f"of seeds {list(summaries)}; .csv / .tex beside it")]


def finish_ablation(plan, outcome, started: float, *, command=None, quiet: bool = False) -> tuple[int, list]:
    """Write the outputs of a finished ablation sweep and report.

    Returns:
        (0, or 1 if a chunk failed; [(path, description)] of the files written).
    """
    from ..design._config import write_manifest
    from ..design._registry import config_text
    from ._ablation import collect_ablation, write_ablation
    from ._summary import mark_not_applicable

    frame = mark_not_applicable(collect_ablation(plan, outcome))  # n/a metrics: NaN, never 0 (spec §8(c), §9)
    written = write_ablation(plan, frame)
    layout = {"example": config_text("example", plan.example),  # MODULE:ATTR where it came from one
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


def execute_margins(plan, executor_kind: str, workers: int | None, *, command=None, figures: bool = True,
                    progress: bool = True) -> int:
    """Run a planned margin map on a fresh executor and write it; return the exit status."""
    from ._sweep import open_executor, run_sweep

    started = time.perf_counter()
    with open_executor(executor_kind, workers) as executor:
        outcome = run_sweep(plan.all_tasks, executor, progress=progress, desc=f"margins {plan.example}")
    return finish_margins(plan, outcome, started, command=command, figures=figures)[0]


def finish_margins(plan, outcome, started: float, *, command=None, figures: bool = True,
                   quiet: bool = False) -> tuple[int, list]:
    """Write the map and the manifest of a finished sweep; (exit status, [(path, description)])."""
    from ..design._config import write_manifest
    from ..design._files import remove_stale_failures, write_text_atomic
    from ..design._registry import config_text
    from ._margins import collect_margins, write_margins
    from ._summary import mark_not_applicable

    frame = collect_margins(plan, outcome)
    if len(frame):
        frame = mark_not_applicable(frame)  # n/a metrics: NaN, never 0 (spec §8(c), §9)
    keys = {task.key for task in plan.all_tasks}
    failures = [f for f in outcome.failures if f[0].key in keys]
    written = write_margins(plan, frame, figures=figures) if len(frame) else []
    layout = {"example": config_text("example", plan.example),  # MODULE:ATTR where it came from one
              "run": {"T": plan.run.t_end, "dt": plan.run.dt, "transient": plan.run.transient},
              "parameters": dict(plan.base),
              "margins": {"variants": [config_text("design", v) for v in plan.variants],
                          "tau_scales": list(plan.grid.tau_scales),
                          "u_limits": list(plan.grid.u_limits), "plants": plan.n_plants, "seed": plan.seed}}
    if plan.step is not None:
        layout["accuracy"] = plan.step.config_table()
    write_manifest(plan.out_dir, layout, seed=plan.seed, command=command,
                   accuracy=plan.step.describe() if plan.step is not None else None)
    if failures:
        lines = [f"{t.variant} rows {t.start}..{t.stop - 1}: {message}" for t, message, _ in failures]
        write_text_atomic(plan.out_dir / "failures.txt", "\n".join(lines) + "\n")
    else:
        remove_stale_failures(plan.out_dir)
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
