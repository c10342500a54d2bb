"""``torch-adaptive simulate``: one run of an example, written as CSV, metrics, manifest and figures.

    torch-adaptive simulate {example1,example2} [--variant NAME] [--dt DT] [--T T] [--plants N]
                            [--record-every DT] [--transient T_TR] [--accuracy REL] [--set NAME=VALUE ...]
                            [--config FILE] --out DIR

writes ``DIR/<example>.csv`` (plant 0, every ``record_every`` time units, by default the smallest
multiple of dt >= 0.05: t, y, y_ref, v, u, x1..xn, xhat1..xhatn, X1..Xn, zeta, nussbaum, lambda, z1,
h_hat, I), ``DIR/<example>_metrics.csv`` (spec §9, one row a plant), ``DIR/manifest.json`` +
``DIR/config.toml`` and the paper's figures (Figs 1-5 or 7-11) as PNGs.

The step is the example's (spec §7) unless ``--dt`` or ``--accuracy REL`` is given: the latter chooses
the largest grid-compatible step whose metrics change by at most REL between dt and dt/2
(``torch_adaptive.studies._accuracy``; with ``--dt`` too, that step's error is estimated); ``--estimate-error``
alone estimates the error of the run's step at REL = 1e-3. The choice and the error go into the manifest and
config.toml, so ``simulate --config DIR/config.toml`` repeats the run. Probe runs are cached on disk
(``~/.cache/torch_adaptive/probe``; ``$TORCH_ADAPTIVE_CACHE`` moves it, ``off`` turns it off).

The metrics are taken after T_tr: ``--transient``, else the config's ``[run] transient`` (recorded with
its T), else the rule of ``ablate`` and ``tune`` (the example's T_tr, or T/4 where that leaves less than
half of T); the output says which, and config.toml records it with the simulator path, so that
``simulate --config DIR/config.toml`` reproduces the metrics bit for bit. ``--out`` is checked before any
work and created only once the simulation has finished.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from . import (
    RunSetup,
    add_example_argument,
    add_overwrite_argument,
    add_parameter_arguments,
    add_run_arguments,
    check_output_dir,
    choose_run_step,
    claim_output,
    nonnegative_float,
    resolve_run,
)

PROGRESS_MIN_STEPS = 2000  # show a progress bar on runs at least this long
SUMMARY_METRICS = ("bounded", "rms_z1", "rms_z1_late", "z1_final", "tv_u", "frac_sat", "n_sign_N",
                   "peak_zeta",
                   "rms_obs_err_tr")


def register(subparsers) -> None:
    """Add the ``simulate`` parser."""
    parser = subparsers.add_parser("simulate", help="simulate an example; write CSV, metrics, manifest, "
                                                    "figures",
                                   description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    add_run_arguments(parser)
    add_parameter_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    add_overwrite_argument(parser)
    parser.add_argument("--transient", type=nonnegative_float, default=None,
                        help="T_tr of the metrics, < T (default: the config's [run] transient, else the example's, "
                             "5 s / 10 min, or T/4 where that leaves less than half of T, as in ablate and tune)")
    parser.add_argument("--no-figures", dest="figures", action="store_false", help="skip the PNG figures")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    parser.set_defaults(func=run)


def resolve_simulation(args: argparse.Namespace) -> tuple[RunSetup, str]:
    """:func:`~torch_adaptive.commands.resolve_run` with the run's T_tr.

    T_tr is :func:`~torch_adaptive.studies._pipeline.resolve_transient`'s: ``--transient``, else the config's, else the
    studies' rule.

    Returns:
        (the setup, one line saying which T_tr and why, e.g. ``"T_tr = 0.05 = T/4 (...)"``).

    Raises:
        ValueError: as ``resolve_run``, or for a T_tr >= T.
    """
    from ..design._examples import get_example
    from ..studies._pipeline import resolve_transient

    given = getattr(args, "transient", None)
    # T_tr = 0 has no window of its own in the step rules: resolve T (and everything else) first
    setup = resolve_run(_with(args, transient=0.0 if given is None else given))
    transient, note = resolve_transient(setup.config, setup.T, get_example(setup.example).transient, given,
                                        source=f"--config {args.config}" if getattr(args, "config", None) else
                                        "--config")
    if transient != setup.transient:  # the same setup at this T_tr (its parameters are not resolved again)
        setup = setup.with_run(transient=transient)
        setup.check_step()  # the accuracy request checked with this T_tr
    if getattr(args, "estimate_error", False) and setup.accuracy is None:  # the error of the run's own step
        from ..studies._accuracy import DEFAULT_REL

        setup = replace(setup, accuracy=DEFAULT_REL, dt_given=True)
        setup.check_step()
    return setup, note


def _with(args: argparse.Namespace, **values) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), **values})


def run(args: argparse.Namespace) -> int:
    """Validate everything, simulate, write the outputs; return 0."""
    setup, transient_note = resolve_simulation(args)
    out = check_output_dir(args.out, "--out")
    from ..studies._sizes import check_run

    check_run(setup.example, setup.variant, setup.params, plants=setup.plants, t_end=setup.T, dt=setup.dt,
              record_every=setup.record_every, allow_large=args.allow_large)  # sizes before work
    from ..design._config import recorded_path

    path = recorded_path(setup.config) or "auto"

    from ..design._examples import build_example, record_for

    system = build_example(setup.example, setup.variant, batch=setup.plants, overrides=setup.params)
    if path == "compiled" and not system.compilable:
        raise ValueError(f"--config {args.config}: path 'compiled' is not available for {setup.variant} "
                         "(it cannot be traced by torch.compile); use 'fused' or 'auto'")
    claim_output(args, figures=getattr(args, "figures", True))  # another run's folder refused; checks of late failures
    # --- all inputs valid: the work starts here
    from ..design._config import write_manifest
    from ..design._files import atomic_target
    from ..sim._simulate import simulate
    from ..studies import _report as report

    setup = choose_run_step(setup)  # the accuracy probe (nothing without --accuracy)
    progress = getattr(args, "progress", True) and setup.steps >= PROGRESS_MIN_STEPS
    result = simulate(system, setup.T, setup.dt, record_every=setup.record_every, transient=setup.transient,
                      record=record_for(setup.variant), progress=progress, path=path, allow_large=args.allow_large)
    out.mkdir(parents=True, exist_ok=True)  # only now: an error in the run leaves no empty folder behind
    frame = result.to_frame(plant=0)
    csv_path = out / f"{setup.example}.csv"
    with atomic_target(csv_path) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.10g")
    metrics = result.metrics_frame()
    metrics.insert(1, "example", setup.example)
    metrics.insert(2, "variant", setup.variant)
    metrics_path = out / f"{setup.example}_metrics.csv"
    with atomic_target(metrics_path) as tmp:
        metrics.to_csv(tmp, index=False, float_format="%.10g")
    figures = {}
    if getattr(args, "figures", True):
        actuator = setup.params.actuator  # the records resolve_run built
        figures = report.write_example_figures(frame, out, setup.example, u_min=float(actuator.u_min),
                                               u_max=float(actuator.u_max))
    write_manifest(out, run_layout(setup, result.info["path"]), command=getattr(args, "command_line", None),
                   accuracy=setup.step.describe() if setup.step is not None else None)  # last: the run is complete
    wall = result.info.get("wall_s", float("nan"))
    print(f"{setup.example} / {setup.variant}: {setup.plants} plant(s), T = {setup.T:g}, dt = {setup.dt:g} "
          f"({setup.steps} steps) in {wall:.1f} s; metrics after {transient_note}")
    shown = [m for m in SUMMARY_METRICS if m in metrics.columns]
    print(metrics[["plant", *shown]].head(8).to_markdown(index=False, tablefmt="simple", floatfmt=".4g"))
    if setup.plants > 8:
        print(f"... {setup.plants - 8} more plants in {metrics_path.name}")
    if setup.step is not None:
        print(setup.step.caption())
    print(f"wrote {csv_path} ({len(frame)} rows), {metrics_path.name}, manifest.json, config.toml"
          + (f", {len(figures)} figures" if figures else ""))
    sys.stdout.flush()
    return 0


def run_layout(setup: RunSetup, path: str) -> dict:
    """The run's configuration for config.toml and the manifest: ``setup.layout()`` with the numbers it leaves
    out, ``[run] transient`` (T_tr) and ``[run] path`` (the simulator path taken: fused and compiled differ in
    the last bits), so that ``simulate --config`` reproduces the metrics bit for bit."""
    layout = setup.layout()
    run = replace(setup.run, transient=float(setup.transient), path=str(path))  # checked again: RunSettings
    layout["run"] = run.table()
    return layout
