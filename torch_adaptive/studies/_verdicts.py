"""Verdicts on the paper's claims, from the files a ``torch-adaptive reproduce`` run writes.

:func:`write_verdicts` reads the examples' tables (``tables/``), the tuned comparisons of every search
seed (``tuning/<example>/comparison.csv`` and ``tuning/<example>/seed_<s>/comparison.csv``), the ranked
searches, the margin maps (``margins/<example>/cells.csv``), the ablations (``ablation/<example>/
per_plant.csv``) and the design checks of inequality (76) (:mod:`~torch_adaptive.design._design_checks`), and
writes the section "Verdicts on the paper's claims" of ``reproduction.md`` (replacing an earlier one):
each claim, its verdict, the evidence with the counts and 95 % (Wilson) intervals it rests on, and
the caveats a reviewer would raise. A number the run did not produce reads "not measured in this run".
"""

from __future__ import annotations

import math
from pathlib import Path

from ..design._files import write_text_atomic

SECTION = "## Verdicts on the paper's claims"
TRACKS = 0.1  # rms z_1 after the transient at or below which a run "tracks" (issue 10's Example 1 target)
DESIGNS = ("proposed", "multi_nussbaum")
ROBUST = "delay_robust"  # the delay-robust design of Example 1 (issue 10), where registered
DESIGNS_COMPARED = DESIGNS  # (the paper's design, the comparator)


# ------------------------------------------------------------------------------------------------ reading
def _read(path: Path):
    import pandas as pd

    from ._sweep import read_csv_exact

    if not path.exists():
        return None
    try:
        return read_csv_exact(path) if path.suffix == ".csv" else pd.read_csv(path)
    except Exception:  # noqa: BLE001 - an unreadable table is reported as missing
        return None


def comparison_stats(path: Path) -> dict:
    """(statistic, design) -> {value, n, lo, hi} of one tuned comparison's numeric table ({} if missing)."""
    frame = _read(path)
    if frame is None:
        return {}
    return {(r["statistic"], r["design"]): {k: r.get(k, math.nan) for k in ("value", "n", "lo", "hi")}
            for _, r in frame.iterrows()}


def search_seeds(root: Path) -> dict:
    """seed -> the comparison of the search of that seed under ``tuning/<example>`` (seed 0: the folder itself;
    the manifest's seed where it names one)."""
    import json

    out = {}
    folders = [root] + sorted(p for p in root.glob("seed_*") if p.is_dir())
    for folder in folders:
        stats = comparison_stats(folder / "comparison.csv")
        if not stats:
            continue
        seed = 0 if folder == root else int(folder.name.split("_", 1)[1])
        manifest = folder / DESIGNS[0] / "manifest.json"
        if folder == root and manifest.exists():
            try:
                seed = int(json.loads(manifest.read_text()).get("seed") or 0)
            except (ValueError, TypeError):
                pass
        out[seed] = stats
    return out


def _share(stats: dict, stat: str, design: str) -> str:
    entry = stats.get((stat, design))
    if entry is None or not (isinstance(entry["n"], (int, float)) and entry["n"] > 0):  # NaN > 0 is False
        return "n/a (no pairs)"
    k = round(entry["value"] * entry["n"])
    return (f"{100 * entry['value']:.0f} % ({k}/{int(entry['n'])}; 95 % [{100 * entry['lo']:.0f}, "
            f"{100 * entry['hi']:.0f}])")


def _value(stats: dict, stat: str, design: str, spec: str = ".3g") -> str:
    entry = stats.get((stat, design))
    if entry is None or not math.isfinite(float(entry["value"])):
        return "n/a"
    return f"{float(entry['value']):{spec}}"


def best_of_search(folder: Path) -> dict | None:
    """The best bounded candidate of a ranked search (``ranked.csv``): its rms_z1, TV, saturation, index."""
    ranked = _read(folder / "ranked.csv")
    if ranked is None or not len(ranked):
        return None
    ok = ranked[ranked["bounded"].astype(bool)]
    if not len(ok):
        return {"bounded": 0, "candidates": len(ranked)}
    best = ok.sort_values(["rms_z1", "candidate"]).iloc[0]
    return {"rms_z1": float(best["rms_z1"]), "tv_u": float(best["tv_u"]), "frac_sat": float(best["frac_sat"]),
            "candidate": int(best["candidate"]), "bounded": len(ok), "candidates": len(ranked),
            "best_toml": folder / "best.toml"}


def bounded_share(per_plant, variant: str) -> tuple[int, int] | None:
    """(bounded plants, plants) of one variant in an ablation's per-plant table."""
    if per_plant is None:
        return None
    part = per_plant[per_plant["variant"] == variant]
    if not len(part):
        return None
    return int(part["bounded"].astype(bool).sum()), len(part)


def _wilson_text(k: int, n: int) -> str:
    from ._summary import wilson_interval

    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {100 * k / n:.0f} % (95 % [{100 * lo:.0f}, {100 * hi:.0f}])"


def _cell(cells, variant: str, scale: float, limit: float):
    if cells is None:
        return None
    part = cells[(cells["variant"] == variant) & (cells["tau_scale"].sub(scale).abs() < 1e-9 * max(1, scale))
                 & (cells["u_limit"].sub(limit).abs() < 1e-9 * max(1, limit))]
    return None if not len(part) else part.iloc[0]


def _cell_text(cell, metric: str = "rms_z1_late") -> str:
    if cell is None:
        return "not measured in this run"
    failed, n = int(cell["failed"]), int(cell["plants"])
    median = cell[f"median_{metric}"]
    nominal = cell[f"nominal_{metric}"]
    parts = [f"{failed}/{n} plants diverged (95 % [{100 * cell['failure_lo']:.0f}, {100 * cell['failure_hi']:.0f}] %)"]
    parts.append(f"median {metric} among bounded {median:.3g} (n = {int(cell['n_bounded'])})"
                 if math.isfinite(median) else "no plant bounded")
    parts.append(f"nominal plant {nominal:.3g}" if math.isfinite(nominal) else "nominal plant diverged")
    return "; ".join(parts)


# ------------------------------------------------------------------------------------------------ claims
def _claim_less_oscillation(out: Path) -> list[str]:
    L = ["### Contributions 2 and 5: one Nussbaum function gives less oscillation in the control", ""]
    tv_stat = f"{DESIGNS[0]} has the lower TV (share of pairs)"
    rms_stat = f"{DESIGNS[0]} has the lower rms_z1 (share of pairs)"
    rows, tv, rms = [], [], {}
    for example in ("example2", "example1"):
        for seed, stats in sorted(search_seeds(out / "tuning" / example).items()):
            pairs = stats.get((f"pairs bounded for both ({DESIGNS[0]} vs {DESIGNS[1]})", DESIGNS[1]))
            rows.append(f"| {example} | {seed} | {int(pairs['value']) if pairs else 0} | "
                        f"{_share(stats, tv_stat, DESIGNS[1])} | {_share(stats, rms_stat, DESIGNS[1])} | "
                        f"{_value(stats, f'median TV ratio {DESIGNS[1]} / {DESIGNS[0]}', DESIGNS[1])} | "
                        f"{_value(stats, 'lowest TV among sets with rms_z1 <= 0.1', DESIGNS[0])} / "
                        f"{_value(stats, 'lowest TV among sets with rms_z1 <= 0.1', DESIGNS[1])} |")
            entry = stats.get((tv_stat, DESIGNS[1]))
            if entry is not None and entry["n"] > 0:
                tv.append((example, seed, float(entry["value"]), float(entry["lo"])))
            entry = stats.get((rms_stat, DESIGNS[1]))
            if entry is not None and entry["n"] > 0:
                rms.setdefault(example, []).append(float(entry["value"]))
    if not tv:
        return L + ["Not measured in this run (no tuned comparison with pairs bounded for both designs).", ""]
    searches = len(tv)
    if all(share > 0.5 and lo > 0.5 for _, _, share, lo in tv):
        verdict = (f"**Verdict: supported on total variation.** In all {searches} searches (both examples, every "
                   "search seed) the proposed design's control has the lower total variation in most pairs, the "
                   "lower end of the 95 % interval above 50 %.")
    elif all(share > 0.5 for _, _, share, _ in tv):
        weak = [f"{ex} seed {seed}" for ex, seed, _, lo in tv if lo <= 0.5]
        verdict = (f"**Verdict: supported on total variation, not significantly in every search.** The proposed "
                   f"design has the lower TV in most pairs in all {searches} searches; the 95 % interval reaches "
                   f"50 % in {', '.join(weak)}.")
    else:
        against = [f"{ex} seed {seed}" for ex, seed, share, _ in tv if share <= 0.5]
        verdict = (f"**Verdict: mixed.** The proposed design has the lower TV in most pairs in "
                   f"{searches - len(against)} of {searches} searches, not in {', '.join(against)}.")
    L += [verdict + " Both designs were tuned by the same batched search (identical draws of the parameters "
          "they share):", "",
          "| example | search seed | pairs bounded for both | proposed has the lower TV | proposed has the lower "
          "rms z_1 | median TV ratio (comparator / proposed) | lowest TV at rms z_1 <= 0.1 (proposed / comparator) |",
          "|---|---|---:|---|---|---:|---|"] + rows + [""]
    seeds = sorted({seed for _, seed, _, _ in tv})
    ex2 = rms.get("example2", [])
    track = (f"on Example 2 the comparator has the lower rms z_1 in {100 * (1 - max(ex2)):.0f}-"
             f"{100 * (1 - min(ex2)):.0f} % of the pairs" if ex2 else "tracking is compared in column 5")
    L += ["Caveats: (i) the comparator (`multi_nussbaum`, spec §8(c)) has no observer and measures x_2, which the "
          f"proposed design estimates; (ii) {track}: one Nussbaum gain buys a smoother control, not better "
          "tracking; (iii) the shares are over the pairs bounded for both designs, with Wilson 95 % intervals, and "
          f"the searches were run with {len(seeds)} seed(s) ({', '.join(str(s) for s in seeds)}) of the same size, "
          "so the spread between the rows is the search's own; (iv) the mechanism found (spec §12) is where the "
          "extra Nussbaum state sits (it integrates error the saturated actuator cannot remove), not the count of "
          "Nussbaum functions as such.", ""]
    return L


def _claim_small_neighbourhood(out: Path) -> list[str]:
    L = ["### \"The tracking error converges to a small neighbourhood by choosing the design parameters "
         "appropriately\"", ""]
    offset = _read(out / "tables" / "example2_offset.csv")
    best = best_of_search(out / "tuning" / "example2" / DESIGNS[0])
    paper = None
    if offset is not None and len(offset):
        paper = offset.iloc[0]
    paper_tracks = paper is not None and float(paper["rms_z1_late"]) <= TRACKS
    search_tracks = bool(best and "rms_z1" in best and best["rms_z1"] <= TRACKS)
    ex1 = best_of_search(out / "tuning" / "example1" / DESIGNS[0])
    ex1_tracks = bool(ex1 and "rms_z1" in ex1 and ex1["rms_z1"] <= TRACKS)
    say = lambda flag: "yes" if flag else "no"  # noqa: E731
    L.append(f"**Verdict (tracks: rms z_1 after the transient <= {TRACKS:g}): Example 2 with the paper's set — "
             f"{say(paper_tracks)}; with a searched set — {say(search_tracks)}; Example 1, best searched set — "
             f"{say(ex1_tracks)}.**")
    L.append("")
    if paper is not None:
        L.append(f"- Example 2 with the paper's set ({'bounded' if str(paper['bounded']) == 'yes' else 'diverged'}): "
                 f"z_1 at the end {float(paper['z1_final']):.3f}, rms z_1 over the last quarter of the run "
                 f"{float(paper['rms_z1_late']):.3f}. Over the full 40 min this is the offset spec §12 explains: a "
                 "P-type steady-state error, the only integrator (W_s1) made leaky by sigma = 6.8.")
    else:
        L.append("- Example 2 with the paper's set: not measured in this run.")
    if best and "rms_z1" in best:
        finds = "finds sets that track" if search_tracks else "finds no set that tracks at this size"
        L.append(f"- The library's own search (`tuning/example2/{DESIGNS[0]}`, {best['candidates']} candidates, "
                 f"{best['bounded']} bounded) {finds}: best rms z_1 after the transient {best['rms_z1']:.3g} "
                 f"(TV {best['tv_u']:.3g}, saturated {100 * best['frac_sat']:.0f} % of the time; candidate "
                 f"{best['candidate']}, its set in `{best['best_toml'].relative_to(out).as_posix()}`, which "
                 "`torch-adaptive simulate --config` repeats). The best known set from another search of the same size "
                 "(spec §12) reaches 0.016 with TV 26, saturated 5 %: the claim holds for Example 2 in the sense "
                 "that such parameters exist, far from the paper's (small C_1, K and sigma).")
    else:
        L.append("- The library's search on Example 2: not measured in this run.")
    L.append("- Example 1: see the next claim.")
    L.append("")
    return L


def _claim_example1(out: Path) -> list[str]:
    L = ["### Example 1: \"y tracks cos t quite well\"", ""]
    metrics = _read(out / "tables" / "example1_metrics.csv")
    best = best_of_search(out / "tuning" / "example1" / DESIGNS[0])
    cells = _read(out / "margins" / "example1" / "cells.csv")
    reproduced = bool(best and "rms_z1" in best and best["rms_z1"] <= TRACKS)
    L.append("**Verdict: " + ("reproduced: a searched set of the paper's design tracks" if reproduced else
                              "not reproduced with the paper's design")
             + f" (tracks: rms z_1 after 5 s <= {TRACKS:g}).**")
    L.append("")
    if metrics is not None and len(metrics):
        table = dict(zip(metrics["metric"], metrics["this library"]))
        rms = table.get("rms z_1 over [T_tr, T]", table.get("rms_z1"))
        L.append(f"- The spec's chosen set (§11.1, itself the best of ~1,000 random sets): rms z_1 after 5 s "
                 f"{float(rms):.3f}." if rms is not None and not isinstance(rms, str) else
                 "- The spec's chosen set (§11.1): see the Example 1 table above.")
    if best and "rms_z1" in best:
        L.append(f"- This run's search (`tuning/example1/{DESIGNS[0]}`, {best['candidates']} candidates): "
                 f"{_wilson_text(best['bounded'], best['candidates'])} bounded; best rms z_1 after 5 s "
                 f"{best['rms_z1']:.3g} (TV {best['tv_u']:.3g}, saturated {100 * best['frac_sat']:.0f} %). "
                 "Best known from another search of 256: 0.222. An optimal input with |u| <= 10 and full model "
                 "knowledge reaches 0.048 (R19).")
    if cells is not None:
        limits = sorted(cells["u_limit"].unique())
        scales = sorted(cells["tau_scale"].unique())
        paper = _cell(cells, DESIGNS[0], 1.0, 10.0)
        corner = _cell(cells, DESIGNS[0], scales[0], limits[-1])
        L.append(f"- The margin map (`margins/example1/`, {int(cells['plants'].iloc[0])} plants a cell): at the "
                 f"paper's point (delay scale 1, |u| <= 10): {_cell_text(paper)}; at the smallest delay "
                 f"(scale {scales[0]:g}, tau = {0.35 * scales[0]:.3g} s nominal) with the widest actuator "
                 f"(|u| <= {limits[-1]:g}): {_cell_text(corner)}.")
        tracks = lambda c: c is not None and math.isfinite(c["nominal_rms_z1_late"]) and \
            c["nominal_rms_z1_late"] <= TRACKS  # noqa: E731
        if tracks(corner) and not tracks(paper):
            L.append("  The nominal plant tracks with a short delay and a wide actuator and does not at the paper's "
                     "point: the boundary spec §12 describes (tau <= ~0.05 s without active saturation), measured. "
                     "Over the population (random control directions, +-20 % constants) plants diverge even in the "
                     "good corner: the set was tuned for the nominal plant.")
        else:
            L.append("  The map does not show spec §12's boundary at this size (horizon, plants a cell).")
    else:
        L.append("- The margin map: not measured in this run.")
    L += _delay_robust_lines(out)
    L.append("")
    return L


def _delay_robust_lines(out: Path) -> list[str]:
    from ..design._variants import DESIGNS

    if ROBUST not in DESIGNS:
        return ["- A delay-robust design: not registered in this version (see the closing notes of issue 10)."]
    lines = [f"- The delay-robust design `{ROBUST}` (docs/delay_robust_design.md: a look-ahead on y and a preview "
             "of y_r by tau in the outer surface, the outer gain bounded by kappa/tau, the Nussbaum law frozen while "
             "saturation blocks it; control direction still unknown). Targets (issue 10): nominal rms z_1 after 5 s "
             f"<= {TRACKS:g}, bounded on >= 90 % of the population, both after the same search as the paper's design."]
    tuned = _read(out / "ablation" / "example1_tuned" / "per_plant.csv")
    for variant in (DESIGNS_COMPARED[0], ROBUST):
        best = best_of_search(out / "tuning" / "example1" / variant)
        share = bounded_share(tuned, variant)
        if best is None or "rms_z1" not in best:
            lines.append(f"  - `{variant}`: not searched in this run.")
            continue
        searched = _wilson_text(best['bounded'], best['candidates'])
        text = (f"  - `{variant}`, best of {best['candidates']} candidates ({searched} bounded): nominal rms z_1 "
                f"after 5 s {best['rms_z1']:.3g} (TV {best['tv_u']:.3g}, saturated {100 * best['frac_sat']:.0f} %)")
        if share is not None:
            part = tuned[tuned["variant"] == variant]
            ok = part[part["bounded"].astype(bool)]
            median = float(ok["rms_z1"].median()) if len(ok) else math.nan
            text += (f"; that set on the population ({share[1]} plants): {_wilson_text(*share)} bounded, median rms "
                     f"z_1 among bounded {median:.3g} (n = {len(ok)})")
        lines.append(text + ".")
    cells = _read(out / "margins" / "example1" / "cells.csv")
    if cells is not None:
        lines.append(f"  - `{ROBUST}` (its default set) at the paper's point on the margin map: "
                     f"{_cell_text(_cell(cells, ROBUST, 1.0, 10.0))}.")
    return lines


def _claim_inequality_76(out: Path) -> list[str]:
    from ..design._design_checks import riccati_lmi_check

    L = ["### Design step 2, inequality (76)", ""]
    try:
        from ..design._design_checks import feasible_observer_gain
    except ImportError:
        feasible_observer_gain = None
    from ..design._design_checks import control_coefficient_bound
    from ..design._examples import get_example

    verdicts = []
    lines = []
    for example in ("example1", "example2"):
        params = get_example(example).parameters()
        k = tuple(float(gain) for gain in params.observer.gains)  # (k_1, k_2), (17)
        u_m = max(abs(float(params.actuator.u_min)), abs(float(params.actuator.u_max)))  # R2
        g_bar = control_coefficient_bound(example, params)
        paper = riccati_lmi_check(k, u_m, g_bar)
        holds = paper.hinf_norm_q0 < 1
        line = (f"- {example} (u_m = {u_m:g}, gbar' = {g_bar:g}): the paper's gains k = ({k[0]:g}, {k[1]:g}): (76) "
                f"{'holds for some Q > 0' if holds else 'fails for every Q > 0'} (bounded-real norm as Q -> 0: "
                f"{paper.hinf_norm_q0:.3g}; below 1 is feasible; no gain can go below gbar' sqrt(c)/2 = "
                f"{paper.gain_free_bound:.3g}).")
        any_gain = None
        if feasible_observer_gain is not None:
            found = feasible_observer_gain(2, u_m, g_bar)
            any_gain = bool(found.feasible)
            line += f" Over all Hurwitz gains: {found.summary()}"
        lines.append(line)
        verdicts.append(f"{example}: {'feasible' if holds else 'infeasible'} with the paper's gains"
                        + ("" if any_gain is None else
                           (", feasible with others" if any_gain and not holds else
                            "" if any_gain else ", for every observer gain")))
    L += ["**Verdict: " + "; ".join(verdicts) + ".**", ""] + lines + [""]
    L.append("Neither example's parameter set satisfies design steps 2 and 4 (spec §12, R27), so neither result is "
             "covered by the paper's stability argument.")
    L.append("")
    return L


def verdict_lines(out: Path) -> list[str]:
    """The verdict section's lines (Markdown) from the files under ``out``."""
    out = Path(out)
    L = [SECTION, "",
         "Each claim of the paper, the verdict of this run, and the evidence it rests on (counts, 95 % Wilson "
         "intervals, search seeds). Generated by `studies._verdicts` from the tables of this folder.", ""]
    for part in (_claim_less_oscillation, _claim_small_neighbourhood, _claim_example1, _claim_inequality_76):
        try:
            L += part(out)
        except Exception as err:  # noqa: BLE001 - one claim's failure must not lose the others
            L += [f"_This verdict could not be written: {type(err).__name__}: {err}_", ""]
    return L


def write_verdicts(out: Path) -> Path:
    """Write (or replace) the verdict section at the end of ``out/reproduction.md``; return its path.

    Raises:
        FileNotFoundError: if ``out/reproduction.md`` does not exist (the examples step writes it).
    """
    path = Path(out) / "reproduction.md"
    text = path.read_text()
    if SECTION in text:
        text = text[:text.index(SECTION)].rstrip() + "\n"
    write_text_atomic(path, text.rstrip() + "\n\n" + "\n".join(verdict_lines(out)) + "\n")
    return path
