"""Margin map of Example 1: where the paper's design works, over (input delay x actuator limit).

Example 1 of the paper (eq. (89), y_r = cos t, tau = 0.35 s, |u| <= 10) is not reproduced with the
paper's design (docs/method.md, Findings): the integral term I(t) of (26) compensates the
delay only in the last (observer) loop, so the outer loop carries the full delay tau and goes
unstable once its gain g' N(zeta) (C_1 + 5) exceeds about 1/tau, while the Nussbaum tuning law (40)
keeps integrating the error the saturated actuator cannot remove. §12 predicts that the method

* tracks for tau <= ~0.05 s without active saturation (large actuator limit), and
* fails at the paper's tau = 0.35 s, |u| <= 10.

This script measures that boundary. Each cell (s, u) of the grid runs a population of plants
(plant 0 nominal; the others with random signs of g_1 and G_2, +-20 % plant constants and
tau in [0.5, 1.5] x nominal, torch_adaptive.design._population) with every delay scaled,
tau_b -> s tau_b, and the actuator limit set to |u| <= u. Every cell and plant of every variant is
one row of one chunked, resumable sweep (torch_adaptive.studies._sweep): a rerun into the same
--out reuses the finished chunks. The design values are the library's
(``get_example("example1").defaults()``); change one through ``overrides`` in the Parameters block.

Run headless (no window is opened)::

    python experiments/margins_example1.py --out runs/margins_example1 [--plants 16] [--T 20] [--dt 5e-3]
        [--tau-scale LO:HI:N] [--u-max LO:HI:N] [--workers W]

Output in --out: margins.md (a grid a variant: failure rate with its Wilson 95 % interval, median
rms_z1_late among the bounded plants), margins.png (heatmaps, the paper's operating point
starred), cells.csv (one row a variant and cell), per_plant.csv (every plant), plan.json (the
study's settings) and chunks/. The same map, with the step's numerical error estimated and a
manifest, is ``torch-adaptive margins example1 --out DIR``; this script takes --dt as given.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from torch_adaptive.design._examples import get_example, resolve_parameters
from torch_adaptive.design._variants import VARIANTS
from torch_adaptive.studies._margins import (
    DEFAULT_GRIDS,
    DEFAULT_PLANTS,
    MarginGrid,
    collect_margins,
    parse_axis,
    plan_margins,
    summarize_cells,
    write_margins,
)
from torch_adaptive.studies._summary import mark_not_applicable, wilson_interval
from torch_adaptive.studies._sweep import StudyRun, default_run, open_executor, run_sweep

EXAMPLE = "example1"
SMALL_DELAY = 0.05  # s: spec §12, "tracks for tau <= ~0.05 without active saturation"

READING = """\
How to read the map. A row is a delay scale s (the nominal plant's delay is s x {tau:g} s; the
population's delays span [{lo:g}, {hi:g}] x that), a column an actuator limit |u| <= u. An entry gives
the share of the {plants} plants that diverged, with its Wilson 95 % interval (with few plants the
interval is wide: 0 of {plants} failed still allows up to {upper:.0f} %), and the median rms of
z_1 = y - y_r over the last quarter of the run among the plants that stayed bounded (bounded is
not tracking: look at the median too). The star in margins.png is the paper's operating point, s = 1, u = {u_max:g}.
Spec §12 predicts a working corner at small delay and large limit (tau <= ~{small:g} s, the
saturation inactive: see the median time saturated) and failure at s = 1, u = {u_max:g}. Failure
there has two faces: with the limit at {u_max:g} the loop may stay bounded but not track (the input
bang-bang, saturated most of the time: §12 found rms z_1 ~ 0.3 at ~94 % saturation for the best of
~1,000 sets), and with the limit raised the outer loop's instability shows as divergence (§12:
tau = 0.1 .. 0.35 s diverge by t ~ 3 s unsaturated). The design values were chosen for the nominal
plant (spec §11.1), so compare the nominal column with the population's."""


def main(argv: list[str] | None = None) -> int:
    scales, limits = DEFAULT_GRIDS[EXAMPLE]
    spec = get_example(EXAMPLE)
    parser = argparse.ArgumentParser(description="Margin map of Example 1 (delay scale x actuator limit).")
    parser.add_argument("--out", required=True, type=Path, help="output folder (a rerun reuses its chunks)")
    parser.add_argument("--plants", type=int, default=DEFAULT_PLANTS,
                        help=f"plants a cell, plant 0 nominal (default {DEFAULT_PLANTS})")
    parser.add_argument("--T", type=float, default=spec.t_end, help=f"horizon in seconds (default {spec.t_end:g})")
    parser.add_argument("--dt", type=float, default=5e-3, help="RK4 step in seconds (default 5e-3)")
    parser.add_argument("--tau-scale", default=scales, metavar="LO:HI:N",
                        help=f"delay scales s, N geometric values from LO to HI (default {scales})")
    parser.add_argument("--u-max", default=limits, metavar="LO:HI:N",
                        help=f"actuator limits u, |u| <= u, N geometric values (default {limits})")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: one a core; 1 runs in this process)")
    args = parser.parse_args(argv)

    # ------------------------------------------------------------------ Parameters
    # Design values: the library's (spec §11.1); change one here, by spec name, e.g. {"K": 5.0}.
    overrides: dict = {}
    seed = 0  # of the population (plant b's draws depend only on (seed, b))
    variants = ["proposed"] + [v for v in ("delay_robust",) if v in VARIANTS]  # the new design, once registered
    grid = MarginGrid(parse_axis(args.tau_scale, "--tau-scale"), parse_axis(args.u_max, "--u-max"))
    run: StudyRun = default_run(EXAMPLE, t_end=args.T, dt=args.dt)  # T, dt, transient of the metrics (spec §9)
    nominal = resolve_parameters(spec, overrides)
    print(spec.description)
    print(f"grid: delay scale s in {list(grid.tau_scales)} (tau = s x {nominal['tau']:g} s) x actuator limit "
          f"u in {list(grid.u_limits)}; {args.plants} plants a cell; variants {variants}; "
          f"T = {run.t_end:g} s, dt = {run.dt:g} s")

    # ------------------------------------------------------------------ Plan
    # Rows: cell c = (s, u) in scale-major order, plant b; row r = c N + b. No work yet: every
    # parameter is validated here (e.g. a step longer than the shortest scaled delay is refused).
    plan = plan_margins(EXAMPLE, args.out, variants=variants, grid=grid, n_plants=args.plants, seed=seed,
                        base=overrides, run=run)
    print(f"population: {plan.describe()['population']}")
    print(f"{len(plan.rows)} rows a variant in {len(plan.all_tasks)} chunks")

    # ------------------------------------------------------------------ Run
    started = time.perf_counter()
    with open_executor("serial" if args.workers == 1 else "process", args.workers) as executor:
        outcome = run_sweep(plan.all_tasks, executor, desc=f"margins {EXAMPLE}")
    print(f"{outcome.computed} chunks computed, {outcome.skipped} reused, {time.perf_counter() - started:.1f} s")

    # ------------------------------------------------------------------ Report
    frame = collect_margins(plan, outcome)  # one row a (variant, plant of a cell)
    if not len(frame):
        print("no chunk finished: nothing to write")
        return 1
    frame = mark_not_applicable(frame)  # a metric the variant has no signal for is NaN, never 0
    written = write_margins(plan, frame)
    (args.out / "plan.json").write_text(json.dumps(plan.describe(), indent=2) + "\n")
    for path, _ in written:
        print(f"wrote {path}")
    if outcome.failures:
        for task, message, _ in outcome.failures:
            print(f"chunk {task.variant} rows {task.start}..{task.stop - 1} failed: {message}")

    # ------------------------------------------------------------------ Read the map
    cells = summarize_cells(frame)
    saturated = summarize_cells(frame, metric="frac_sat")[["variant", "cell", "median_frac_sat"]]
    cells = cells.merge(saturated, on=["variant", "cell"])
    table = cells.assign(
        tau=cells["tau_scale"] * nominal["tau"],
        failed=[f"{f}/{n}" for f, n in zip(cells["failed"], cells["plants"])],
        failure=[f"{100 * r:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"
                 for r, lo, hi in zip(cells["failure_rate"], cells["failure_lo"], cells["failure_hi"])],
        saturated=[f"{100 * v:.0f} %" if v == v else "n/a" for v in cells["median_frac_sat"]],
    )[["variant", "tau_scale", "tau", "u_limit", "failed", "failure", "median_rms_z1_late", "n_bounded",
       "nominal_rms_z1_late", "saturated"]]
    print()
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print()
    lo, hi = plan.describe()["population"]["delay_range"]
    upper = 100 * wilson_interval(0, plan.n_plants)[1]  # the Wilson upper bound when no plant failed
    print(READING.format(tau=nominal["tau"], lo=lo, hi=hi, plants=plan.n_plants, upper=upper,
                         u_max=nominal["u_max"], small=SMALL_DELAY))
    print()
    for label, part in (
            (f"small delay (nominal tau <= {SMALL_DELAY:g} s), largest limit u = {max(grid.u_limits):g}",
             cells[(cells["tau_scale"] * nominal["tau"] <= SMALL_DELAY * (1 + 1e-9))
                   & (cells["u_limit"] == max(grid.u_limits))]),
            (f"the paper's operating point (s = 1, u = {nominal['u_max']:g})",
             cells[(cells["tau_scale"] == 1.0) & (cells["u_limit"] == nominal["u_max"])])):
        if not len(part):
            print(f"{label}: not on this grid")
        for c in part.itertuples():
            nominal_text = "diverged" if c.nominal_rms_z1_late != c.nominal_rms_z1_late else (
                f"rms_z1_late {c.nominal_rms_z1_late:.3g}")  # NaN: plant 0 did not stay bounded
            print(f"{label}, {c.variant}: s = {c.tau_scale:g}: nominal plant {nominal_text}; "
                  f"{c.failed} of {c.plants} plants diverged, "
                  f"median rms_z1_late {c.median_rms_z1_late:.3g} (n = {c.n_bounded}), "
                  f"median time saturated {100 * c.median_frac_sat:.0f} %")
    return 1 if outcome.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
