"""Search alone against a small search + gradient refinement, at a fixed simulation budget (``tune --refine``).

The statistic is the objective of ``tune --objective q90``: the 90 % quantile (the k-th smallest, k = ceil(0.9 M))
of rms_z1_late (spec §9, t in [0.75 T, T]) over the M plants of the example's population (plant 0 nominal, seed
0), a diverged plant counted as +inf (a failure). Two arms for each example:

* ``search``: a scrambled-Sobol search of N candidates (candidate 0 = the example's set), its best feasible one;
* ``search+refine``: a search of n candidates, then ``--refine adam`` of its best feasible candidate (S Adam steps,
  :func:`~torch_adaptive.studies._tuning.refine_candidates`: the smooth maximum of the same per-plant values on the
  same plants), the refined set re-scored as the search's candidates; the arm's best is rank 1 of the n + 1 rows.

Budget in plant-steps (plants x RK4 steps of plain forward passes; a gradient counted as
:data:`~torch_adaptive.studies._refine.GRADIENT_COST` forward passes, docs/gradients.md): the second arm's search,
descent (S gradients + its final evaluation) and re-scoring together stay within ``FRACTION`` = 1/4 of the first's
N M K; S is the largest number of steps that fits. The goal (issue 15): the second arm's statistic at least 2 x
better (lower) than the first's.

The rows of examples not named in ``--examples`` are kept from an existing refinement.csv.

Example 2 runs over T = 20 min at dt = 0.04 (the 256-candidate search of reports/tuning/example2 used T = 40; the
horizon is halved to fit the loaded development machine); Example 1 over T = 3 s at dt = 0.01, where its gradients
are still informative (docs/gradients.md: |grad| grows until about 5 s, its signs flip after); the tutorial's
plant (docs/your_own_plant.md) over T = 4 s at dt = 0.01.

Run::

    python experiments/refine_vs_search.py --out reports/tuning [--examples example2,example1] [--quick]
    python experiments/refine_vs_search.py --out reports/tuning --examples experiments.your_own_plant:PLANT

Output in --out: refinement.csv (one row an example and arm) and refinement.md (the table and its caption).
``--quick``: a CI-sized protocol (T short, M = 3, N = 48 against n = 4 + 1 step; under a minute), written to
--out as well (a test runs it in a temporary folder).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

FRACTION = 0.25  # the second arm's share of the first arm's plant-steps
TUTORIAL = "experiments.your_own_plant:PLANT"  # the tutorial's plant (docs/your_own_plant.md), as the CLI names it
OBJECTIVE = "q90"
FULL = {  # example -> protocol
    "example2": dict(T=20.0, dt=0.04, plants=16, big=256, small=16, starts=1, lr=0.1),
    "example1": dict(T=3.0, dt=0.01, plants=16, big=256, small=16, starts=1, lr=0.1),
    TUTORIAL: dict(T=4.0, dt=0.01, plants=16, big=256, small=16, starts=1, lr=0.1),
}
QUICK = {
    "example2": dict(T=1.6, dt=0.04, plants=3, big=48, small=4, starts=1, lr=0.1),
    "example1": dict(T=0.4, dt=0.01, plants=3, big=48, small=4, starts=1, lr=0.1),
    TUTORIAL: dict(T=0.4, dt=0.01, plants=3, big=48, small=4, starts=1, lr=0.1),
}


def refine_steps(big: int, small: int, starts: int, fraction: float = FRACTION) -> int:
    """S, the most Adam steps that keep n + starts (GRADIENT_COST S + 1) + starts candidate-runs <= fraction N.

    A candidate-run is M K plant-steps; the descent of a start costs S gradients and one final plain evaluation,
    its re-scoring one more run.
    """
    from torch_adaptive.studies._refine import GRADIENT_COST

    left = fraction * big - small - 2 * starts  # candidate-runs left for the gradients
    return max(0, math.floor(left / (GRADIENT_COST * starts) + 1e-9))


def run_arm(example: str, samples: int, protocol: dict, root: Path, refinement=None):
    """One search (and refinement): (the ranked table, the plan, wall seconds)."""
    from torch_adaptive.studies._sweep import default_run, open_executor, run_sweep
    from torch_adaptive.studies._tuning import collect_tuning, parse_objective, plan_tuning

    objective = parse_objective(OBJECTIVE, protocol["plants"], 0)
    run = default_run(example, t_end=protocol["T"], dt=protocol["dt"])
    rows = samples * protocol["plants"]
    plan = plan_tuning(example, "proposed", samples, root / f"{example}_{samples}", seed=0, run=run,
                       objective=objective, chunk_size=min(rows, 2048))
    plan.refinement = refinement
    started = time.perf_counter()
    with open_executor("serial", 1) as executor:
        outcome = run_sweep(plan.tasks, executor, progress=False, desc=f"{example} {samples}")
    ranked = collect_tuning(plan, outcome)  # the search's ranking, then the refinement (plan.budget)
    return ranked, plan, time.perf_counter() - started


def compare(example: str, protocol: dict, root: Path) -> list[dict]:
    """The two arms of one example: one row each."""
    from torch_adaptive.studies._tuning import Refinement, run_steps

    steps = refine_steps(protocol["big"], protocol["small"], protocol["starts"])
    if steps < 1:
        raise ValueError(f"{example}: the protocol leaves no budget for a refinement step ({protocol})")
    big, big_plan, big_wall = run_arm(example, protocol["big"], protocol, root)
    refinement = Refinement(steps=steps, starts=protocol["starts"], lr=protocol["lr"])
    small, small_plan, small_wall = run_arm(example, protocol["small"], protocol, root, refinement)
    per_run = protocol["plants"] * run_steps(big_plan.run)
    reference = big_plan.budget["search"] if big_plan.budget else len(big_plan.candidates) * per_run
    rows = []
    for arm, ranked, plan, wall in (("search", big, big_plan, big_wall),
                                    ("search+refine", small, small_plan, small_wall)):
        best = ranked.iloc[0]
        budget = plan.budget or {"search": len(plan.candidates) * per_run, "refine": 0, "rescore": 0}
        total = budget["search"] + budget["refine"] + budget["rescore"]
        start_score = math.nan
        if "refined" in ranked.columns and ranked["refined"].any():
            start = int(ranked.loc[ranked["refined"].astype(bool), "refined_from"].iloc[0])
            start_score = float(ranked.loc[ranked["candidate"] == start, "score"].iloc[0])
        rows.append(dict(example=example, arm=arm, T=protocol["T"], dt=protocol["dt"], plants=protocol["plants"],
                         candidates=len(plan.candidates), refine_steps=steps if plan.refinement else 0,
                         lr=protocol["lr"] if plan.refinement else math.nan,
                         plant_steps=total, budget_share=total / reference,
                         best_candidate=int(best["candidate"]),
                         best_refined=bool(best.get("refined", False)), status=str(best["status"]),
                         q90_rms_z1_late=float(best["score"]), refined_start_q90=start_score, wall_s=wall,
                         load_avg=os.getloadavg()[0]))
    rows[1]["ratio_to_search"] = rows[0]["q90_rms_z1_late"] / rows[1]["q90_rms_z1_late"]
    rows[0]["ratio_to_search"] = 1.0
    return rows


def write(rows: list[dict], out: Path, quick: bool) -> None:
    import pandas as pd

    frame = pd.DataFrame(rows)
    out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out / "refinement.csv", index=False, float_format="%.10g")
    lines = []
    for example, part in frame.groupby("example", sort=False):
        a, b = part.iloc[0], part.iloc[1]
        met = b["ratio_to_search"] >= 2 and b["budget_share"] <= FRACTION + 1e-12
        lines.append(f"{example}: search {int(a['candidates'])} -> q90 {a['q90_rms_z1_late']:.4g}; search "
                     f"{int(b['candidates'])} + {int(b['refine_steps'])} Adam steps (lr {b['lr']:g}) at "
                     f"{100 * b['budget_share']:.1f} % of its plant-steps -> q90 {b['q90_rms_z1_late']:.4g} "
                     f"(refined start {b['refined_start_q90']:.4g}): {b['ratio_to_search']:.3g} x the search's "
                     f"value; goal (>= 2 x at <= 25 %) {'met' if met else 'not met'}.")
    caption = ("Search alone against a small search + gradient refinement (experiments/refine_vs_search.py"
               + (" --quick" if quick else "") + "). Statistic: the 90 % quantile of rms_z1_late (t in "
               "[0.75 T, T]) over M plants of the example's population (seed 0, plant 0 nominal), a diverged plant "
               "+inf; lower is better. plant_steps: plants x RK4 steps of plain forward passes, a gradient counted "
               "as 3.1 (forward with tape + backward, measured on Example 1, docs/gradients.md); budget_share: of "
               "the search arm's. ratio_to_search: the search arm's q90 / this arm's (> 1: better). Wall times on "
               "a loaded 2-core machine (5 jobs for Examples 1 and 2; load_avg: the 1-min load average after the "
               "arm, where recorded), one thread, not comparable across arms (batch sizes differ). "
               "Each value measured at the step dt of its row (Example 2's step error at dt = 0.04, T = 40: "
               "5.7e-4 relative, reports/tuning/example2).")
    table = frame.to_markdown(index=False, floatfmt=".4g")
    (out / "refinement.md").write_text(caption + "\n\n" + "\n".join(f"- {line}" for line in lines)
                                       + "\n\n" + table + "\n")
    print(lines[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder of refinement.csv and refinement.md")
    parser.add_argument("--examples", default="example2,example1", help="comma-separated examples")
    parser.add_argument("--quick", action="store_true", help="the CI-sized protocol")
    parser.add_argument("--lr", type=float, default=None, help="Adam's rate (default: the protocol's, 0.1)")
    args = parser.parse_args(argv)
    protocols = QUICK if args.quick else FULL
    if args.lr is not None:
        if not (args.lr > 0 and math.isfinite(args.lr)):
            parser.error(f"--lr {args.lr}: expected a finite number > 0")
        protocols = {name: {**protocol, "lr": args.lr} for name, protocol in protocols.items()}
    examples = [e.strip() for e in args.examples.split(",") if e.strip()]
    unknown = [e for e in examples if e not in protocols]
    if unknown:
        parser.error(f"--examples: {unknown} unknown; expected some of {list(protocols)}")
    rows = []
    earlier = args.out / "refinement.csv"
    if earlier.exists():  # the rows of examples not rerun are kept
        import pandas as pd

        kept = pd.read_csv(earlier)
        rows = [row for row in kept.to_dict("records") if row["example"] not in examples]
    with tempfile.TemporaryDirectory() as tmp:  # the chunk files
        for example in examples:
            rows += compare(example, protocols[example], Path(tmp))
            write(rows, args.out, args.quick)  # what is done so far
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
