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
from pathlib import Path

from ..design._files import write_text_atomic
from ..studies._reproduce import (
    EXAMPLES,
    FULL,
    QUICK,
    ReproduceSettings,
    Step,
    choose_steps,
    plan_studies,
    step_requests,
    studies_step,
    tuned_population_step,
)
from . import add_accuracy_argument, add_overwrite_argument, check_output_dir, claim_output, positive_int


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


def run(args: argparse.Namespace) -> int:
    """Run every step, write ``<out>/README.md``; return 0, or 1 if a step failed."""
    out = Path(args.out)
    settings = QUICK if args.quick else FULL
    from ..studies._accuracy import DEFAULT_REL
    from ..studies._sweep import default_workers

    workers = default_workers() if args.workers is None else args.workers
    accuracy = DEFAULT_REL if args.accuracy is None else args.accuracy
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
    write_text_atomic(path, json.dumps(record, indent=1) + "\n")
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
    write_text_atomic(index, "\n".join(lines))
    return index
