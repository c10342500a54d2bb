"""Defaults that track for the order-n benchmark chain (issue 15 item 2): the search and the evidence.

Modes (every candidate set of a search runs as *one* batch of the simulator, T = 10, dt = 5e-3):

* ``--search N``: ``--candidates`` design sets for chain``N``, log-uniform in the chain's
  ``ExampleSpec.tuning_ranges`` plus the observer pole p of k from (s + p)^n (design step 1) and W_H(0),
  candidate 0 the defaults, on the nominal plant; ``--around CSV``: a local search (log-normal spread 0.5)
  around the best 4 rows of an earlier table; ``--screen P``: each set on the first P plants of the population,
  ranked by its worst rms_z1 among sets bounded on all P. Writes ``reports/chains/chainN_search[TAG].csv``.
* ``--population-of CSV --top K``: the K best rows of a search table on the 64-plant population
  (``chainN_population[TAG].csv``: bounded share, Wilson 95 % interval, rms_z1 quantiles).
* neither: each order's defaults (and ``CHAIN_BEST_FOUND``'s set where there is one) on the nominal plant
  (figure ``chain3_tracking.png``: y vs y_r, z_1, u) and on the 64 plants of the chain's population rule
  (``chains.md`` / ``chains.csv``, per-plant CSVs).

What produced reports/chains/ (issue 15 item 2; load average 7-10 on 2 cores, about 1.5 to 15 minutes a run)::

    python experiments/chain_defaults.py --search 3 --candidates 256 --seed 0
    python experiments/chain_defaults.py --search 3 --candidates 256 --seed 1 --around SEARCH.csv --tag _local1
    python experiments/chain_defaults.py --search 3 --candidates 256 --seed 2 --around LOCAL1.csv --tag _local2
    python experiments/chain_defaults.py --population-of chain3_merged.csv --top 8
    python experiments/chain_defaults.py --search 3 --candidates 48 --seed 3 --around BY_SHARE.csv --screen 8 \\
        --tag _screen1
    python experiments/chain_defaults.py --orders 3 2

(SEARCH, LOCAL1: reports/chains/chain3_search.csv, chain3_search_local1.csv; chain3_merged.csv: the local1 and
local2 tables sorted by score; BY_SHARE: chain3_population.csv sorted by its bounded share.) Orders 4 and 5
(load average 4-8 on 2 cores, 3 to 10 minutes a run; ``C``: reports/chains/)::

    torch-adaptive check chain4 > C/chain4_check.txt      # and chain5: (76) infeasible
    python experiments/chain_defaults.py --orders 4 5     # keeps chains.csv's rows of orders 2 and 3 (rerun
                                                          # as --orders 3 2 elsewhere: identical)
    python experiments/chain_defaults.py --search 4 --candidates 128 --seed 0
    python experiments/chain_defaults.py --search 4 --candidates 96 --seed 1 --around C/chain4_search.csv \\
        --tag _local1
    python experiments/chain_defaults.py --search 4 --candidates 64 --seed 2 --around C/chain4_search_local1.csv \\
        --tag _local2
    python experiments/chain_defaults.py --population-of C/chain4_search_local1.csv --top 4
    python experiments/chain_defaults.py --step-check 4 --sets-from C/chain4_population.csv --top 2
    python experiments/chain_defaults.py --search 4 --candidates 48 --seed 3 --around C/chain4_population.csv \\
        --screen 8 --tag _screen1
    python experiments/chain_defaults.py --search 5 --candidates 96 --seed 0
    python experiments/chain_defaults.py --search 5 --candidates 64 --seed 1 --around C/chain5_search.csv \\
        --tag _local1
    python experiments/chain_defaults.py --population-of C/chain5_search_local1.csv --top 2
    python experiments/chain_defaults.py --step-check 5 --sets-from C/chain5_population.csv --top 1
    python experiments/chain_defaults.py --polarity 4     # and 5: chainN_best_searched_per_plant.csv

``--step-check N``: chainN's defaults (and ``CHAIN_BEST_FOUND``'s and the ``--top`` first rows of
``--sets-from``) on the nominal plant at ``--dt`` and ``--dt``/2 (``chainN_step_check.csv``). Run with
``OMP_NUM_THREADS=1`` from the repository root.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

import torch_adaptive as ta

OUT = Path(__file__).resolve().parents[1] / "reports" / "chains"
POLE_RANGE = (1.0, 30.0)  # the observer pole p of (s + p)^n searched (design step 1, eq. (16))
W_H_RANGE = (0.05, 3.0)  # W_H(0), every weight: Hhat(0), the controller's first guess of the input gain H


def observer_gains(order: int, pole) -> dict:
    """k_i of (s + p)^n: k_i = binom(n, i) p^i (design step 1, (16)); p a float or a (B,) tensor."""
    return {f"k_{i}": math.comb(order, i) * pole**i for i in range(1, order + 1)}


def draw_candidates(order: int, count: int, seed: int) -> pd.DataFrame:
    """Candidate 0: the chain's defaults; 1..count-1 log-uniform in its tuning ranges and POLE_RANGE."""
    spec = ta.get_example(f"chain{order}")
    ranges = dict(spec.tuning_ranges)
    ranges["pole"] = POLE_RANGE
    ranges["W_H_0"] = W_H_RANGE
    rng = np.random.default_rng(seed)
    unit = rng.random((count, len(ranges)))
    rows = {}
    defaults = spec.defaults()
    for j, (name, (lo, hi)) in enumerate(ranges.items()):
        col = np.exp(np.log(lo) + (np.log(hi) - np.log(lo)) * unit[:, j])
        col[0] = defaults[name] if name != "pole" else defaults["k_1"] / order  # (s + p)^n: k_1 = n p
        rows[name] = col
    return pd.DataFrame(rows)


def draw_around(order: int, previous: pd.DataFrame, count: int, seed: int, top: int = 4,
                spread: float = 0.5) -> pd.DataFrame:
    """A local search: candidate 0 is the best of ``previous`` (a ranked search table), 1..count-1 the ``top``
    best rows in turn, each parameter times exp(N(0, spread^2)), clipped to the tuning ranges."""
    spec = ta.get_example(f"chain{order}")
    ranges = dict(spec.tuning_ranges)
    ranges["pole"] = POLE_RANGE
    ranges.setdefault("W_H_0", W_H_RANGE)
    best = previous[previous["bounded"].astype(bool)].head(top).reset_index(drop=True)
    defaults = spec.defaults()
    base = pd.DataFrame({name: best[name] if name in best else defaults[name] for name in ranges})
    rng = np.random.default_rng(seed)
    rows = [base.iloc[0].to_numpy()]
    for i in range(1, count):
        row = base.iloc[(i - 1) % len(base)].to_numpy() * np.exp(spread * rng.standard_normal(len(ranges)))
        rows.append(row)
    frame = pd.DataFrame(np.array(rows), columns=list(ranges))
    for name, (lo, hi) in ranges.items():
        frame[name] = frame[name].clip(lo, hi)
    return frame


def run_candidates(order: int, frame: pd.DataFrame, t_end: float, dt: float, transient: float) -> pd.DataFrame:
    """Every row of ``frame`` as one plant of one batch (nominal plant), with its metrics."""
    batch = len(frame)
    over = {name: torch.tensor(frame[name].to_numpy(), dtype=torch.float64) for name in frame if name != "pole"}
    over.update(observer_gains(order, torch.tensor(frame["pole"].to_numpy(), dtype=torch.float64)))
    loop = ta.build_example(f"chain{order}", batch=batch, overrides=over)
    result = ta.simulate(loop, t_end, dt, transient=transient, record_every=None)
    metrics = result.metrics_frame()
    return pd.concat([frame.reset_index(drop=True), metrics[["bounded", "t_div", "rms_z1", "max_z1", "frac_sat",
                                                             "n_sign_N", "peak_v"]]], axis=1)


def screen_candidates(order: int, frame: pd.DataFrame, plants: int, t_end: float, dt: float) -> pd.DataFrame:
    """Every row of ``frame`` on the first ``plants`` plants of the population (seed 0), one batch of
    rows x plants; per candidate the nominal metrics, the bounded count and the worst rms_z1."""
    spec = ta.get_example(f"chain{order}")
    pop = population_overrides(order, plants, 0)
    over = {name: value.repeat(len(frame)) for name, value in pop.items()}  # (rows * plants,)
    for name in frame:
        col = torch.tensor(frame[name].to_numpy(), dtype=torch.float64).repeat_interleave(plants)
        over.update(observer_gains(order, col) if name == "pole" else {name: col})
    loop = ta.build_example(spec, batch=len(frame) * plants, overrides=over)
    metrics = ta.simulate(loop, t_end, dt, transient=min(spec.transient, t_end / 2), record_every=None).metrics_frame()
    metrics["candidate"] = np.repeat(np.arange(len(frame)), plants)
    grouped = metrics.groupby("candidate")
    summary = pd.DataFrame({"bounded": grouped["bounded"].first(), "rms_z1": grouped["rms_z1"].first(),
                            "n_bounded": grouped["bounded"].sum(),
                            "worst_rms_z1": grouped["rms_z1"].max(), "t_div": grouped["t_div"].min()})
    return pd.concat([frame.reset_index(drop=True), summary.reset_index(drop=True)], axis=1)


def search(order: int, count: int, seed: int, t_end: float, dt: float, around: str | None = None,
           plants: int = 1) -> pd.DataFrame:
    spec = ta.get_example(f"chain{order}")
    if around:
        frame = draw_around(order, pd.read_csv(around), count, seed)
    else:
        frame = draw_candidates(order, count, seed)
    start = time.perf_counter()
    if plants > 1:  # the objective: every screened plant bounded, then the worst rms_z1
        out = screen_candidates(order, frame, plants, t_end, dt)
        out["score"] = np.where(out["n_bounded"] == plants, out["worst_rms_z1"], np.inf)
        out["score2"] = -out["n_bounded"]
        out = out.sort_values(["score", "score2"], kind="stable")
        print(f"chain{order}: {count} candidates x {plants} plants, T = {t_end}, dt = {dt}: "
              f"{time.perf_counter() - start:.0f} s")
        return out
    out = run_candidates(order, frame, t_end, dt, min(spec.transient, t_end / 2))
    out["score"] = np.where(out["bounded"], out["rms_z1"], np.inf)
    out = out.sort_values(["score"], kind="stable")
    print(f"chain{order}: {count} candidates, T = {t_end}, dt = {dt}: {time.perf_counter() - start:.0f} s; "
          f"{int(out['bounded'].sum())} bounded")
    return out


def population_overrides(order: int, n_plants: int, seed: int, design: dict | None = None) -> dict:
    """The plants of the chain's population rule (``ExampleSpec.population``; plant 0 nominal) as (N,)
    overrides, around the defaults updated by ``design``."""
    spec = ta.get_example(f"chain{order}")
    nominal = spec.defaults()
    nominal.update(design or {})
    plants = ta.sample_population(spec.name, n_plants, seed, nominal, dt=0.0)
    return {name: torch.tensor(plants[name].to_numpy(), dtype=torch.float64) for name in plants if name != "plant"}


def population_of(order: int, table: pd.DataFrame, top: int, n_plants: int, seed: int, t_end: float,
                  dt: float) -> pd.DataFrame:
    """The ``top`` bounded rows of a search table, each on the same ``n_plants`` plants: one batch of
    top x n_plants; per candidate the bounded share and the rms_z1 quantiles."""
    best = table[table["bounded"].astype(bool)].head(top).reset_index(drop=True)
    names = [c for c in best if c in ta.get_example(f"chain{order}").defaults() or c == "pole"]
    plants = population_overrides(order, n_plants, seed)
    over = {name: plants[name].repeat(len(best)) for name in plants}  # (top * N,)
    for name in names:
        col = torch.tensor(best[name].to_numpy(), dtype=torch.float64).repeat_interleave(n_plants)
        if name == "pole":
            over.update(observer_gains(order, col))
        else:
            over[name] = col
    spec = ta.get_example(f"chain{order}")
    start = time.perf_counter()
    loop = ta.build_example(spec, batch=len(best) * n_plants, overrides=over)
    result = ta.simulate(loop, t_end, dt, transient=min(spec.transient, t_end / 2), record_every=None)
    metrics = result.metrics_frame()
    metrics["candidate"] = np.repeat(np.arange(len(best)), n_plants)
    print(f"chain{order}: {len(best)} candidates x {n_plants} plants: {time.perf_counter() - start:.0f} s")
    rows = []
    for c, group in metrics.groupby("candidate"):
        rows.append(dict(candidate=c, **population_row(group), nominal_rms_z1=float(group["rms_z1"].iloc[0])))
    return pd.concat([best[names], pd.DataFrame(rows)], axis=1)


def population_row(metrics: pd.DataFrame) -> dict:
    """Bounded share with its Wilson 95 % interval and the rms_z1 quantiles among the bounded plants."""
    from torch_adaptive.studies._summary import wilson_interval

    bounded = metrics["bounded"].astype(bool)
    k, n = int(bounded.sum()), len(metrics)
    lo, hi = wilson_interval(k, n)
    rms = metrics.loc[bounded, "rms_z1"]
    q = rms.quantile([0.5, 0.9, 1.0]) if k else pd.Series([np.nan] * 3, index=[0.5, 0.9, 1.0])
    return dict(plants=n, bounded=k, share=k / n, wilson_lo=lo, wilson_hi=hi, rms_z1_median=float(q[0.5]),
                rms_z1_q90=float(q[0.9]), rms_z1_max=float(q[1.0]))


def tracking_figure(order: int, dt: float, sets: dict, path: Path) -> pd.DataFrame:
    """y vs y_r, z_1 and u of the nominal chain under each named set of ``sets`` (label -> overrides) at
    ``dt``; returns the runs' metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = ta.get_example(f"chain{order}")
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    rows = []
    for label, over in sets.items():
        r = ta.simulate(ta.build_example(spec, overrides=over), spec.t_end, dt, transient=spec.transient,
                        record_every=max(dt, 0.01))
        t = r.t.numpy()
        axes[0].plot(t, r.series["y"][:, 0].numpy(), label=f"y ({label})")
        axes[1].plot(t, r.series["z1"][:, 0].numpy(), label=label)
        axes[2].plot(t, r.series["u"][:, 0].numpy(), label=label)
        rows.append(r.metrics_frame().assign(set=label, dt=dt))
    axes[0].plot(t, r.series["y_ref"][:, 0].numpy(), "k--", lw=0.8, label="y_r = 0.5 sin(0.5 t)")
    for ax, label in zip(axes, ("y = x_1", "z_1 = y - y_r", "u = sat(v)")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].set_ylim(-1.5, 1.5)
    axes[1].axvspan(0, spec.transient, color="0.9", zorder=0)
    axes[2].set_xlabel("t")
    fig.suptitle(f"chain{order}, nominal plant (proposed design, dt = {dt:g}); grey: the transient; "
                 "a diverged run stops", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return pd.concat(rows, ignore_index=True)


def best_found(order: int) -> dict:
    """The most robust set the search found for chain``order`` (``CHAIN_BEST_FOUND`` of the examples module),
    with the observer gains of its pole; {} where none was searched."""
    from torch_adaptive.design._examples import CHAIN_BEST_FOUND

    found = dict(CHAIN_BEST_FOUND.get(order, {}))
    if "pole" in found:
        found.update(observer_gains(order, found.pop("pole")))
    return found


def step_check(order: int, dt: float, sets: dict) -> pd.DataFrame:
    """The numerical error: each named set of ``sets`` (label -> overrides) on the nominal plant at ``dt`` and
    ``dt``/2 (RK4), with the change of rms_z1 between the two."""
    spec = ta.get_example(f"chain{order}")
    rows = []
    for label, over in sets.items():
        for step in (dt, dt / 2):
            r = ta.simulate(ta.build_example(spec, overrides=over), spec.t_end, step, transient=spec.transient,
                            record_every=None)
            m = r.metrics_frame().iloc[0]
            rows.append(dict(example=spec.name, set=label, dt=step, bounded=bool(m["bounded"]),
                             t_div=float(m["t_div"]), rms_z1=float(m["rms_z1"]), max_z1=float(m["max_z1"]),
                             frac_sat=float(m["frac_sat"])))
    out = pd.DataFrame(rows)
    out["rms_z1_change"] = out.groupby("set")["rms_z1"].transform(lambda v: abs(v.iloc[-1] - v.iloc[0]))
    return out


def polarity_split(order: int, n_plants: int, seed: int, dt: float) -> pd.DataFrame:
    """The first row of ``chainN_population.csv`` (the searched set, most robust first) on the ``n_plants``
    plants, per plant (``chainN_best_searched_per_plant.csv``); returns bounded count and median rms_z1 by
    the sign of b."""
    spec = ta.get_example(f"chain{order}")
    row = pd.read_csv(OUT / f"chain{order}_population.csv").sort_values("bounded", ascending=False,
                                                                          kind="stable").iloc[0]
    over = population_overrides(order, n_plants, seed)
    for name in (c for c in row.index if c in spec.defaults()):
        over[name] = torch.full((n_plants,), float(row[name]), dtype=torch.float64)  # (N,)
    over.update(observer_gains(order, torch.full((n_plants,), float(row["pole"]), dtype=torch.float64)))
    r = ta.simulate(ta.build_example(spec, batch=n_plants, overrides=over), spec.t_end, dt,
                    transient=spec.transient, record_every=None)
    metrics = r.metrics_frame().assign(b=over["b"].numpy(), example=spec.name, set="best searched")
    metrics.to_csv(OUT / f"chain{order}_best_searched_per_plant.csv", index=False)
    rows = []
    for positive, group in metrics.groupby(metrics["b"] > 0):
        bounded = group["bounded"].astype(bool)
        rows.append(dict(example=spec.name, sign_b="+" if positive else "-", plants=len(group),
                         bounded=int(bounded.sum()), rms_z1_median=float(group.loc[bounded, "rms_z1"].median()),
                         t_div_min=float(group.loc[~bounded, "t_div"].min())))
    return pd.DataFrame(rows)


def report(orders, n_plants: int, seed: int, dt: float) -> pd.DataFrame:
    """For each order: the nominal rms_z1 and the population table of its defaults, and of the best set
    found where there is one."""
    rows = []
    for order in orders:
        spec = ta.get_example(f"chain{order}")
        sets = {"defaults": {}}
        if best_found(order):
            sets["best found"] = best_found(order)
        if order == 3:
            nominal = tracking_figure(order, dt, sets, OUT / "chain3_tracking.png")
            print(nominal[["set", "dt", "bounded", "t_div", "rms_z1", "max_z1", "frac_sat", "n_sign_N"]].to_string())
        for label, design in sets.items():
            start = time.perf_counter()
            over = population_overrides(order, n_plants, seed)
            over.update(design)
            r = ta.simulate(ta.build_example(spec, batch=n_plants, overrides=over), spec.t_end, dt,
                            transient=spec.transient, record_every=None)
            metrics = r.metrics_frame()
            metrics.assign(example=spec.name, set=label).to_csv(OUT / f"chain{order}_{label.replace(' ', '_')}"
                                                                f"_per_plant.csv", index=False)
            row = dict(example=spec.name, set=label, dt=dt, nominal_bounded=bool(metrics["bounded"].iloc[0]),
                       nominal_rms_z1=float(metrics["rms_z1"].iloc[0]), **population_row(metrics))
            rows.append(row)
            print(f"chain{order} {label}: {time.perf_counter() - start:.0f} s: {row}", flush=True)
    return pd.DataFrame(rows)


def searched_lines() -> list[str]:
    """One line per order 4, 5 with a ``chainN_population.csv``: its most robust set's bounded share and nominal
    rms_z1 (the search's best, not the defaults)."""
    lines = []
    for order in (4, 5):
        path = OUT / f"chain{order}_population.csv"
        if path.exists():
            best = pd.read_csv(path).sort_values("bounded", ascending=False, kind="stable").iloc[0]
            met = "met" if best["nominal_rms_z1"] <= 0.1 and best["share"] >= 0.9 else "not met"
            lines.append(f"* chain{order}, the most robust set of `{path.name}`: {int(best['bounded'])}/"
                         f"{int(best['plants'])} bounded ({100 * best['share']:.1f} %, [{100 * best['wilson_lo']:.1f}, "
                         f"{100 * best['wilson_hi']:.1f}] %), nominal rms_z1 {best['nominal_rms_z1']:.4g}, median "
                         f"{best['rms_z1_median']:.4g} among the bounded plants (goal rms_z1 <= 0.1 and >= 90 % "
                         f"bounded: {met}).")
    return lines


def write_table(frame: pd.DataFrame, path: Path) -> None:
    """``path``.csv and ``path``.md (the table with its caption and the figure)."""
    frame.to_csv(path.with_suffix(".csv"), index=False)
    shown = frame.assign(share=frame["share"].map(lambda v: f"{100 * v:.1f} %"),
                         wilson=[f"[{100 * lo:.1f}, {100 * hi:.1f}] %" for lo, hi in
                                 zip(frame["wilson_lo"], frame["wilson_hi"])])
    shown = shown[["example", "set", "dt", "nominal_bounded", "nominal_rms_z1", "plants", "bounded", "share", "wilson",
                   "rms_z1_median", "rms_z1_q90", "rms_z1_max"]]
    text = ["# The chains' defaults on their population", "",
            "Written by `experiments/chain_defaults.py`. Each order's defaults (`torch_adaptive.design._examples."
            "chain_example`, proposed design) on the nominal plant and on 64 plants of the chain population rule "
            "(plant 0 nominal; g, b, a, dist +-20 %, sign(b) drawn, x_1(0) = 0.2 + U(-0.2, 0.2), "
            "tau = 0.05 U(0.5, 1.5); seed 0). rms_z1 after the transient t = 2 (spec §9); quantiles among the "
            "bounded plants; share of bounded plants with its Wilson 95 % interval.", "",
            shown.to_markdown(index=False, floatfmt=".4g"), "",
            "`best found`: `CHAIN_BEST_FOUND[3]`, the most robust set of the searches in "
            "`chain3_search*.csv` (nominal plant; `_screen1`: 8 plants a set) and `chain3_population.csv` (the 8 "
            "best on 64 plants); no set met rms_z1 <= 0.1 on the nominal plant together with >= 90 % bounded, so "
            "the defaults are unchanged (see `chain_example`'s docstring). Orders 4 and 5: "
            "`chain4_search*.csv`, `chain5_search*.csv` (random and local sets on the nominal plant; "
            "`chain4_search_screen1.csv`: 8 plants a set, none bounded on all 8), `chain4_population.csv`, "
            "`chain5_population.csv` (the best of them on the 64 plants), `chain4_step_check.csv`, "
            "`chain5_step_check.csv` (nominal plant at dt and dt/2), `chain4_check.txt`, `chain5_check.txt` "
            "(`torch-adaptive check`: (76) infeasible). Rows of orders not rerun are kept from the previous "
            "`chains.csv`. Per-plant metrics: `chainN_defaults_per_plant.csv`, `chain3_best_found_per_plant.csv`, "
            "`chain4_best_searched_per_plant.csv`, `chain5_best_searched_per_plant.csv` (the sets below).",
            ""] + searched_lines() + ["", "![chain3 tracking](chain3_tracking.png)", ""]
    path.with_suffix(".md").write_text("\n".join(text))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--search", type=int, default=None, metavar="N", help="search chainN's defaults")
    parser.add_argument("--candidates", type=int, default=128)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--T", type=float, default=10.0)
    parser.add_argument("--dt", type=float, default=5e-3)
    parser.add_argument("--tag", default="")
    parser.add_argument("--around", default=None, metavar="CSV", help="a local search around a search table's best")
    parser.add_argument("--population-of", dest="population_of", default=None, metavar="CSV",
                        help="run the best rows of a search table on the population")
    parser.add_argument("--top", type=int, default=4)
    parser.add_argument("--screen", type=int, default=1, metavar="P", help="score each candidate on P plants")
    parser.add_argument("--orders", type=int, nargs="+", default=[2, 3, 4, 5])
    parser.add_argument("--plants", type=int, default=64)
    parser.add_argument("--step-check", dest="step_check", type=int, default=None, metavar="N",
                        help="chainN's defaults and the given sets on the nominal plant at dt and dt/2")
    parser.add_argument("--polarity", type=int, default=None, metavar="N",
                        help="chainN_population.csv's most robust set per plant, split by sign(b)")
    parser.add_argument("--sets-from", dest="sets_from", default=None, metavar="CSV",
                        help="with --step-check: the --top first rows of a table as further sets")
    args = parser.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    if args.population_of is not None:
        order = int(Path(args.population_of).name.split("_")[0][5:])
        out = population_of(order, pd.read_csv(args.population_of), args.top, args.plants, args.seed, args.T, args.dt)
        out.to_csv(OUT / f"chain{order}_population{args.tag}.csv", index=False)
        with pd.option_context("display.width", 250, "display.max_columns", 40):
            print(out.to_string(float_format=lambda v: f"{v:.4g}"))
        return
    if args.polarity is not None:
        split = polarity_split(args.polarity, args.plants, args.seed, args.dt)
        print(split.to_string(float_format=lambda v: f"{v:.4g}"))
        return
    if args.step_check is not None:
        order = args.step_check
        sets = {"defaults": {}}
        if best_found(order):
            sets["best found"] = best_found(order)
        if args.sets_from:
            table = pd.read_csv(args.sets_from)
            names = [c for c in table if c in ta.get_example(f"chain{order}").defaults() or c == "pole"]
            for i, row in table.head(args.top).iterrows():
                over = {name: float(row[name]) for name in names if name != "pole"}
                over.update(observer_gains(order, float(row["pole"])))
                sets[f"row {i}"] = over
        out = step_check(order, args.dt, sets)
        out.to_csv(OUT / f"chain{order}_step_check{args.tag}.csv", index=False)
        print(out.to_string(float_format=lambda v: f"{v:.4g}"))
        return
    if args.search is not None:
        out = search(args.search, args.candidates, args.seed, args.T, args.dt, args.around, args.screen)
        path = OUT / f"chain{args.search}_search{args.tag}.csv"
        out.to_csv(path, index=False)
        with pd.option_context("display.width", 250, "display.max_columns", 40):
            print(out.head(15).to_string(float_format=lambda v: f"{v:.4g}"))
        return
    frame = report(args.orders, args.plants, args.seed, args.dt)
    previous = OUT / "chains.csv"
    if previous.exists():  # keep the rows of the orders not rerun, in their order, then the new ones
        kept = pd.read_csv(previous)
        kept = kept[~kept["example"].isin(frame["example"])]
        frame = pd.concat([kept, frame], ignore_index=True)
    frame = frame.sort_values("example", kind="stable", ignore_index=True)  # chain2 .. chain5, defaults first
    write_table(frame, OUT / "chains")
    print(frame.to_string(float_format=lambda v: f"{v:.4g}"))


if __name__ == "__main__":
    main()
