"""A delay-robust design for Example 1, eq. (89): tuned against the paper's design with the same budget.

Design: docs/delay_robust_design.md (variant ``delay_robust``, :mod:`torch_adaptive.control._delay_robust`); the
paper's design is ``proposed`` (spec §4-§6). Notation as in the paper and the spec.

Protocol (spec §12 "Tuned comparison", issue 10 item 2):

1. Search: N candidate sets per design, one batched run each on the nominal plant (T = 20 s, T_tr = 5 s).
   Candidate 0 is the example's set (spec §11.1) with, for ``delay_robust``, the defaults of its new
   parameters. The parameters both designs have (K, C_1, C_2, pi_2, sigma, the gammas, beta, vartheta)
   take *identical* draws (the scrambled Sobol sample of :mod:`torch_adaptive.studies._tuning`, same seed,
   log-uniform over its SEARCH_SPACE); the new parameters (kappa log-uniform in [0.1, 10], rho uniform in
   [0, 1]) come from a second Sobol stream. Score: rms_z1 after 5 s among bounded runs.
2. Population: the best set of each design on the Example 1 population (64 plants, seed 0: random signs of
   g_1 and G_2, +-20 % constants, x(0) offsets, tau in [0.5, 1.5] x 0.35 s; plant 0 nominal), one batch each.

Run headless::

    python experiments/delay_robust_example1.py --out runs/delay_robust [--samples 256] [--dt 5e-3]

Output: search_<design>.csv (every candidate), population_<design>.csv, summary.md (the figures below) and
summary.json.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from torch_adaptive.design._examples import EXAMPLE1, build_example, resolve_parameters
from torch_adaptive.design._population import sample_population
from torch_adaptive.design._variants import DELAY_ROBUST, design_of
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies._summary import share_text
from torch_adaptive.studies._tuning import draw_candidates

# ---------------------------------------------------------------------- Parameters
T, T_TR = 20.0, 5.0  # horizon and transient of the metrics (s), spec §11.1
NEW_SPACE = {"kappa": ("log", 0.1, 10.0), "rho": ("lin", 0.0, 1.0)}  # the delay-robust step 1's parameters
TRACKS_BELOW = 0.5  # a plant "tracks" when bounded with rms_z1 below this (the 1e6 bound alone says little)
METRICS = ("rms_z1", "rms_z1_late", "max_z1", "tv_u", "frac_sat", "n_sign_N", "peak_zeta", "peak_lam")


def new_parameter_draws(n: int, seed: int) -> dict[str, np.ndarray]:
    """Candidates 1..n-1 of the new parameters (a Sobol stream of its own, seed + 1); row 0: the defaults."""
    engine = torch.quasirandom.SobolEngine(len(NEW_SPACE), scramble=True, seed=int(seed) + 1)
    unit = engine.draw(max(n - 1, 0), dtype=torch.float64).numpy()
    out = {}
    for j, (name, (kind, lo, hi)) in enumerate(NEW_SPACE.items()):
        drawn = lo * (hi / lo) ** unit[:, j] if kind == "log" else lo + (hi - lo) * unit[:, j]
        out[name] = np.concatenate([[float(DELAY_ROBUST.extras[name])], drawn])
    return out


def design_with(name: str, extras: dict | None):
    """The registered design. Its new parameters (rho, rho_r, c_0, kappa) are example-table parameters, so their
    per-candidate values travel with the other overrides (``extras`` only says whether there are any)."""
    return design_of(name)


def run_batch(design, overrides: dict, batch: int, dt: float):
    loop = build_example("example1", design, batch=batch, overrides=overrides)
    return simulate(loop, T, dt, path="fused", transient=T_TR, record_every=None, workers=1, progress=False)


def metric_frame(result):
    import pandas as pd

    data = {"bounded": result.bounded.numpy()}
    data.update({m: result.metrics[m].numpy() for m in METRICS})
    return pd.DataFrame(data)


# ---------------------------------------------------------------------- Run
def search(name: str, n: int, seed: int, dt: float):
    """Step 1 of the protocol for one design: the candidate table with its metrics, ranked."""
    nominal = resolve_parameters(EXAMPLE1)
    table = draw_candidates("proposed", n, seed, nominal)  # the shared draws (same columns for both designs)
    extras = None
    if design_of(name).outer.name == "delay_robust":
        extras = new_parameter_draws(n, seed)
        for key, values in extras.items():
            table[key] = values
    overrides = {c: torch.tensor(table[c].to_numpy()) for c in table.columns if c in nominal}
    started = time.perf_counter()
    result = run_batch(design_with(name, extras), overrides, n, dt)
    frame = table.join(metric_frame(result))
    score = np.where(frame["bounded"] & np.isfinite(frame["rms_z1"]), frame["rms_z1"], math.inf)
    frame = frame.assign(score=score).sort_values(["score", "candidate"], kind="mergesort").reset_index(drop=True)
    return frame, time.perf_counter() - started


def population(name: str, best_row, n_plants: int, seed: int, dt: float):
    """Step 2: the best set of ``name`` on the Example 1 population (plant 0 nominal)."""
    nominal = resolve_parameters(EXAMPLE1)
    plants = sample_population("example1", n_plants, seed, nominal, dt)
    overrides = {c: torch.tensor(plants[c].to_numpy()) for c in plants.columns if c != "plant"}
    for key in ("K", "C_1", "C_2", "pi_2", "sigma", "gamma_s1", "gamma_1", "gamma_2", "gamma_S", "gamma_H", "beta",
                "vartheta"):
        overrides[key] = float(best_row[key])
    extras = {k: float(best_row[k]) for k in NEW_SPACE if k in best_row.index}
    overrides.update(extras)  # the new parameters are table parameters too (examples._COMMON)
    result = run_batch(design_with(name, extras or None), overrides, n_plants, dt)
    return plants.join(metric_frame(result))


# ---------------------------------------------------------------------- Report
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Delay-robust design vs the paper's, Example 1, tuned alike.")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--samples", type=int, default=256, help="candidates per design (default 256)")
    parser.add_argument("--seed", type=int, default=0, help="search seed (default 0)")
    parser.add_argument("--plants", type=int, default=64, help="population size (default 64)")
    parser.add_argument("--population-seed", type=int, default=0)
    parser.add_argument("--dt", type=float, default=5e-3, help="RK4 step (default 5e-3 s)")
    parser.add_argument("--designs", nargs="+", default=["proposed", "delay_robust", "delay_robust_hold"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {"dt": args.dt, "samples": args.samples, "seed": args.seed, "plants": args.plants,
               "population_seed": args.population_seed, "designs": {}}
    lines = []
    for name in args.designs:
        ranked, wall = search(name, args.samples, args.seed, args.dt)
        ranked.to_csv(args.out / f"search_{name}.csv", index=False, float_format="%.17g")
        best = ranked.iloc[0]
        pop = population(name, best, args.plants, args.population_seed, args.dt)
        pop.to_csv(args.out / f"population_{name}.csv", index=False, float_format="%.17g")
        n_bounded = int(pop["bounded"].sum())
        n_tracks = int((pop["bounded"] & (pop["rms_z1"] < TRACKS_BELOW)).sum())  # bounded is only |state| <= 1e6
        n_ok = int(np.isfinite(ranked["score"]).sum())
        entry = {
            "search_wall_s": wall, "search_bounded": n_ok, "best_candidate": int(best["candidate"]),
            "best_parameters": {k: float(best[k]) for k in ranked.columns
                                if k in resolve_parameters(EXAMPLE1) or k in NEW_SPACE},
            "nominal": {m: float(best[m]) for m in METRICS},
            "population_bounded": n_bounded, "population_share": share_text(n_bounded, len(pop)),
            "population_tracks": n_tracks, "population_tracks_share": share_text(n_tracks, len(pop)),
            "population_median_rms_z1_bounded": float(np.nanmedian(pop.loc[pop["bounded"], "rms_z1"]))
            if n_bounded else math.nan,
            "population_plant0_rms_z1": float(pop["rms_z1"].iloc[0]),
        }
        summary["designs"][name] = entry
        lines.append(f"| {name} | {share_text(n_ok, len(ranked))} | {entry['nominal']['rms_z1']:.4f} | "
                     f"{entry['nominal']['rms_z1_late']:.4f} | {entry['nominal']['tv_u']:.0f} | "
                     f"{entry['nominal']['frac_sat']:.2f} | {entry['population_share']} | "
                     f"{entry['population_median_rms_z1_bounded']:.3f} | {entry['population_tracks_share']} |")
        print(f"{name}: best candidate {entry['best_candidate']} rms_z1 {entry['nominal']['rms_z1']:.4f}; "
              f"population bounded {entry['population_share']}; search {wall:.0f} s", flush=True)
    header = (f"Example 1, tuned vs tuned: {args.samples} candidates per design (Sobol seed {args.seed}, shared "
              f"parameters drawn identically), nominal plant, T = {T:g} s, dt = {args.dt:g} s (RK4 3/8), rms_z1 "
              f"after {T_TR:g} s; population: the best set of each design on {args.plants} plants (seed "
              f"{args.population_seed}), bounded share with its Wilson 95 % interval.\n\n"
              "| design | search bounded | best rms_z1 | rms_z1_late | TV u | frac sat | population bounded | "
              "median rms_z1 (bounded plants) | tracks (rms_z1 < 0.5) |\n|---|---|---|---|---|---|---|---|---|\n")
    (args.out / "summary.md").write_text(header + "\n".join(lines) + "\n")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(header + "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
