"""Summary statistics of study tables, and the tables written as Markdown, CSV and LaTeX (spec §9).

Definitions (one group = the plants of one variant, ``n`` plants of which ``n_b`` stayed bounded):

* ``failure_rate`` = (n - n_b) / n, the fraction of plants flagged diverged (spec §9 ``bounded``), with
  its Wilson 95 % score interval ``failure_rate_lo``, ``failure_rate_hi`` (:func:`wilson_interval`);
* ``<metric>_mean``, ``<metric>_std``: mean and sample standard deviation (ddof = 1; NaN with one
  value) of the metric over the *bounded* plants whose value is finite, ``<metric>_n`` of them. These
  are survivor statistics: the tables label them "among bounded" and name their n;
* a metric of a signal the variant's design does not have (:func:`not_applicable`: the observer error
  and lambda of ``multi_nussbaum``, zeta_2 of the single-Nussbaum designs) is NaN with n = 0 whatever
  the per-plant table holds, and reads "n/a" in Markdown and LaTeX (spec §8(c), §9);
* ``rms_z1_cvar10``: the conditional value at risk of rms_z1 over the worst 10 % of *all* n plants, a
  diverged plant counted as +inf (:func:`cvar_worst`): the mean of the k = ceil(0.1 m) largest values,
  m = ``rms_z1_cvar10_n`` (the plants whose score is defined: every diverged plant, and the bounded
  ones with a finite rms_z1). A tail that holds a diverged plant makes it +inf, so it is finite only
  when no plant diverged; it reads "inf (k of n failed)".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..design._files import atomic_target, write_text_atomic
from ._accuracy import with_accuracy
from ._table_text import mean_std_text

MAIN_METRICS = ("rms_z1", "rms_z1_late", "max_z1", "tv_u", "int_u2", "frac_sat", "peak_obs_err")
CVAR_FRACTION = 0.1
WILSON_Z95 = 1.959963984540054  # the 0.975 quantile of the standard normal: a two-sided 95 % interval
OBSERVER_METRICS = ("peak_obs_err", "rms_obs_err_tr")  # metrics of the observer error X - Xhat
LAMBDA_METRICS = ("peak_lam",)  # metrics of the auxiliary system lambda (63)
SECOND_NUSSBAUM_METRICS = ("n_sign_N2", "peak_zeta2")  # metrics of the second Nussbaum state zeta_2
NOT_APPLICABLE = "n/a"


def wilson_interval(k: int, n: int, z: float = WILSON_Z95) -> tuple[float, float]:
    r"""The Wilson score interval of a binomial share k / n (spec §9: failure rates, pair shares).

    With $\hat p = k/n$: $(\hat p + z^2/2n \pm z \sqrt{\hat p (1 - \hat p)/n + z^2/4n^2}) / (1 + z^2/n)$;
    the bounds are exactly 0 at k = 0 and 1 at k = n.

    Args:
        k: successes, an integer in [0, n].
        n: trials, an integer >= 0.
        z: the standard normal quantile of the confidence level (default: 95 %, two-sided).

    Returns:
        (lower, upper); (NaN, NaN) for n = 0.

    Raises:
        ValueError: if k or n is not an integer, n < 0, k outside [0, n], or z is not a finite number > 0.
    """
    for name, value in (("k", k), ("n", n)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer, float, np.floating)) \
                or not math.isfinite(value) or int(value) != value:
            raise ValueError(f"{name}: expected an integer, got {value!r}")
    k, n = int(k), int(n)
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"k={k}, n={n}: expected 0 <= k <= n")
    if not (isinstance(z, (int, float, np.floating)) and math.isfinite(z) and z > 0):
        raise ValueError(f"z: expected a finite number > 0, got {z!r}")
    if n == 0:
        return math.nan, math.nan
    p, z2 = k / n, z * z
    denom = 1 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    lower = 0.0 if k == 0 else max(0.0, center - half)
    upper = 1.0 if k == n else min(1.0, center + half)
    return lower, upper


#: signal -> the metrics of spec §9 computed from it (a design without the signal has them "not applicable")
METRICS_OF_SIGNAL = {"x_hat": OBSERVER_METRICS, "lambda": LAMBDA_METRICS, "zeta2": SECOND_NUSSBAUM_METRICS}


def not_applicable(variant) -> frozenset[str]:
    """The metrics of spec §9 that ``variant``'s design has no signal for (spec §8(c), §9).

    Read from the signals the design's parts declare (:attr:`~torch_adaptive.design._variants.Design.signals`):
    without the observer (``multi_nussbaum``) the observer-error metrics (:data:`OBSERVER_METRICS`),
    without the lambda system (``multi_nussbaum``, ``no_lambda``) ``peak_lam``, without a second Nussbaum
    gain (all but ``multi_nussbaum`` and ``nussbaum_last_step``) the zeta_2 metrics. An unknown name has none.
    """
    from ..design._variants import DESIGNS, Design

    design = variant if isinstance(variant, Design) else DESIGNS.get(variant)
    if design is None:
        return frozenset()
    signals = design.signals
    return frozenset(m for signal, metrics in METRICS_OF_SIGNAL.items() if signal not in signals for m in metrics)


def mark_not_applicable(frame, variant=None, by: str = "variant"):
    """``frame`` with NaN in every metric its variant has no signal for (:func:`not_applicable`).

    Args:
        frame: a per-plant or per-candidate table.
        variant: the variant of every row; None: each row's ``frame[by]``.
        by: the variant column (used when ``variant`` is None).

    Returns:
        A copy (the input is left as it is); a frame with neither ``variant`` nor a ``by`` column is
        returned unchanged.
    """
    frame = frame.copy()
    if variant is not None:
        columns = [m for m in sorted(not_applicable(variant)) if m in frame.columns]
        for metric in columns:
            frame[metric] = np.nan
        return frame
    if by not in frame.columns:
        return frame
    for name in dict.fromkeys(frame[by]):
        columns = [m for m in sorted(not_applicable(name)) if m in frame.columns]
        if columns:
            rows = (frame[by] == name).to_numpy()
            frame[columns] = frame[columns].astype(float)
            frame.loc[rows, columns] = np.nan
    return frame


def cvar_worst(values, fraction: float = CVAR_FRACTION) -> float:
    """CVaR of the upper tail: the mean of the ceil(fraction * m) largest values (m non-NaN values).

    +inf entries are values (a diverged plant, spec §9): a tail that holds one makes the CVaR +inf.

    Args:
        values: a sequence of numbers (NaN entries are ignored).
        fraction: the tail fraction, in (0, 1].

    Returns:
        The tail mean; NaN when there is no non-NaN value.

    Raises:
        ValueError: if ``fraction`` is not in (0, 1].
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction: expected a number in (0, 1], got {fraction!r}")
    x = np.asarray(values, dtype=float)
    x = x[~np.isnan(x)]
    if x.size == 0:
        return math.nan
    k = math.ceil(fraction * x.size - 1e-12)  # ceil, robust to 0.1 * 30 = 3.0000000000000004
    worst = np.sort(x)[-k:]
    if np.isposinf(worst).any():
        return math.inf
    return float(worst.mean())


def _bounded_mask(frame):
    return frame["bounded"].astype(bool).to_numpy()


def _cvar_column(fraction: float) -> str:
    return f"rms_z1_cvar{round(100 * fraction)}"


def summarize_population(frame, metrics: Sequence[str] = MAIN_METRICS, by: str = "variant",
                         fraction: float = CVAR_FRACTION):
    """One row a group (variant): plants, bounded, failure rate (Wilson 95 %), statistics among bounded, CVaR.

    Args:
        frame: the per-plant long table (columns ``by``, ``bounded`` and the metrics). When ``by`` is
            ``"variant"``, the metrics a variant has no signal for are taken as NaN
            (:func:`mark_not_applicable`).
        metrics: the metrics to summarise (those absent from ``frame`` are skipped).
        by: the grouping column; groups keep their order of first appearance.
        fraction: the CVaR tail fraction.

    Returns:
        A DataFrame with columns ``by, plants, bounded, failure_rate, failure_rate_lo, failure_rate_hi,
        <m>_mean, <m>_std, <m>_n ..., rms_z1_cvar10, rms_z1_cvar10_n`` (module docstring).
    """
    import pandas as pd

    if by == "variant":
        frame = mark_not_applicable(frame, by=by)
    rows = []
    present = [m for m in metrics if m in frame.columns]
    for group, part in frame.groupby(by, sort=False):
        ok = _bounded_mask(part)
        n, n_b = len(part), int(ok.sum())
        lower, upper = wilson_interval(n - n_b, n)
        row = {by: group, "plants": n, "bounded": n_b, "failure_rate": (n - n_b) / n if n else math.nan,
               "failure_rate_lo": lower, "failure_rate_hi": upper}
        for metric in present:
            x = part[metric].to_numpy(dtype=float)[ok]
            x = x[np.isfinite(x)]
            row[f"{metric}_mean"] = float(x.mean()) if x.size else math.nan
            row[f"{metric}_std"] = float(x.std(ddof=1)) if x.size > 1 else math.nan
            row[f"{metric}_n"] = int(x.size)
        if "rms_z1" in part.columns:
            rms = part["rms_z1"].to_numpy(dtype=float)
            scores = np.where(ok, np.where(np.isfinite(rms), rms, math.nan), math.inf)  # diverged: +inf
            row[_cvar_column(fraction)] = cvar_worst(scores, fraction)
            row[f"{_cvar_column(fraction)}_n"] = int((~np.isnan(scores)).sum())
        rows.append(row)
    return pd.DataFrame(rows)


def _num(value: float, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def _percent(share: float, digits: int = 0) -> str:
    return "-" if not math.isfinite(share) else f"{100 * share:.{digits}f}"


def share_text(k: int, n: int) -> str:
    """``"38 % [26.4, 50.4] (24/64)"``: a share k / n in percent, its Wilson 95 % interval and the counts."""
    if n == 0:
        return "- (n = 0)"
    lower, upper = wilson_interval(k, n)
    return f"{_percent(k / n)} % [{_percent(lower, 1)}, {_percent(upper, 1)}] ({k}/{n})"


def _survivor_text(mean: float, std: float, n: int) -> str:
    if n == 0:
        return "- (n = 0)"
    text = mean_std_text(mean, std)  # one decimal place and exponent for both (studies._table_text)
    return f"{text} (n = {n})"


def format_summary(summary, metrics: Sequence[str] = MAIN_METRICS, by: str = "variant", labels: dict | None = None):
    """The summary for reading (spec §9).

    Columns: the row label of spec §8 (with ``labels``), ``by``, ``bounded`` ("b/n"), ``failure rate
    [95 % CI]`` ("38 % [26.4, 50.4]", Wilson), ``<metric> among bounded`` ("mean ± std (n = k)"; "n/a"
    where the variant has no such signal; "- (n = 0)" without a value), and ``CVaR10 rms_z1, all plants``
    ("0.35 (n = 64)", or "inf (k of n failed)").
    """
    import pandas as pd

    out = pd.DataFrame()
    if labels:
        out["row"] = [labels.get(v, "") for v in summary[by]]
    out[by] = summary[by]
    out["bounded"] = [f"{b}/{n}" for b, n in zip(summary["bounded"], summary["plants"])]
    lower = summary["failure_rate_lo"] if "failure_rate_lo" in summary else [math.nan] * len(summary)
    upper = summary["failure_rate_hi"] if "failure_rate_hi" in summary else [math.nan] * len(summary)
    out["failure rate [95 % CI]"] = [f"{_percent(r)} % [{_percent(lo, 1)}, {_percent(hi, 1)}]"
                                     for r, lo, hi in zip(summary["failure_rate"], lower, upper)]
    missing = [not_applicable(v) if by == "variant" else frozenset() for v in summary[by]]
    for metric in metrics:
        if f"{metric}_mean" not in summary.columns:
            continue
        counts = summary[f"{metric}_n"] if f"{metric}_n" in summary else summary["bounded"]
        out[f"{metric} among bounded"] = [
            NOT_APPLICABLE if metric in na else _survivor_text(m, s, int(k))
            for m, s, k, na in zip(summary[f"{metric}_mean"], summary[f"{metric}_std"], counts, missing)]
    for col in [c for c in summary.columns if c.startswith("rms_z1_cvar") and not c.endswith("_n")]:
        counts = summary[f"{col}_n"] if f"{col}_n" in summary else summary["plants"]
        texts = []
        for value, k, b, n in zip(summary[col], counts, summary["bounded"], summary["plants"]):
            if math.isinf(value) and value > 0:
                texts.append(f"inf ({n - b} of {n} failed)")
            else:
                texts.append(_num(value) if math.isnan(value) else f"{_num(value)} (n = {int(k)})")
        out[f"CVaR{col[len('rms_z1_cvar'):]} rms_z1, all plants"] = texts
    return out


def population_caption(example: str, plants: int, seed, *, t_end: float, dt: float, transient: float,
                       tuned: bool = False) -> str:
    """The caption of a population summary: what it rests on (size, seed, horizon) and how to read it.

    Args:
        example: the example. plants: the population size N. seed: its seed (or a list of seeds).
        t_end, dt, transient: T, the step and T_tr of the study. tuned: each variant ran its tuned set.
    """
    seeds = f"seeds {', '.join(str(s) for s in seed)}" if isinstance(seed, (list, tuple)) else f"seed {seed}"
    return (f"Ablation on {example}, {plants} plants ({seeds}), T = {t_end:g}, dt = {dt:g}, transient "
            f"{transient:g}{' (tuned sets)' if tuned else ''}: failure rate with its Wilson 95 % interval; "
            f"mean ± std among the bounded plants (n = the plants it rests on); CVaR of rms_z1 over the worst "
            f"10 % of all plants, a diverged plant counted as +inf; n/a: the design has no such signal; row: the "
            f"design's label, explained under the table")


def _latex_escape(text) -> str:
    text = str(text)
    for char, repl in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                       ("±", r"$\pm$")):
        text = text.replace(char, repl)
    return text


def to_latex(display, caption: str | None = None, notes: Sequence[str] = ()) -> str:
    """A plain ``tabular`` (no pandas Styler, so no jinja2 dependency); ``notes`` below it."""
    cols = [_latex_escape(c) for c in display.columns]
    lines = [r"\begin{table}", r"\centering"]
    if caption:
        lines.append(r"\caption{" + _latex_escape(caption) + "}")
    lines += [r"\begin{tabular}{" + "l" * len(cols) + "}", r"\hline", " & ".join(cols) + r" \\", r"\hline"]
    for row in display.itertuples(index=False):
        lines.append(" & ".join(_latex_escape(v) for v in row) + r" \\")
    lines += [r"\hline", r"\end{tabular}"]
    lines += [r"\par\small " + _latex_escape(note) for note in notes]
    lines += [r"\end{table}", ""]
    return "\n".join(lines)


def write_tables(numeric, display, path_stem, caption: str | None = None, *, step=None,
                 notes: Sequence[str] = ()) -> dict[str, Path]:
    """Write ``<stem>.csv`` (the numeric table, full precision), ``<stem>.md`` and ``<stem>.tex`` (display).

    Args:
        numeric, display: the tables. path_stem: the path without suffix. caption: the tables' caption.
        step: the :class:`~torch_adaptive.studies._accuracy.StepChoice` the table was computed at: its accuracy line
            ends the caption (.md, .tex), and the CSV gets the columns ``dt``, ``numerical_error`` (the
            estimate, at ``error_dt``) and ``error_meets_rel``.
        notes: lines under the table (.md, .tex): what its row labels are, the metrics' units.

    Returns:
        suffix -> path.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = {ext: stem.with_name(f"{stem.name}.{ext}") for ext in ("md", "csv", "tex")}
    caption = with_accuracy(caption, step)
    if step is not None:
        numeric = numeric.assign(dt=step.dt, numerical_error=step.error, error_meets_rel=step.meets)
    with atomic_target(paths["csv"]) as tmp:  # each file: a temporary name, then renamed (design/_files.py)
        numeric.to_csv(tmp, index=False, float_format="%.17g")
    write_text_atomic(paths["md"], (f"{caption}\n\n" if caption else "") + display.to_markdown(index=False) + "\n"
                      + "".join(f"\n{note}\n" for note in notes))
    write_text_atomic(paths["tex"], to_latex(display, caption, notes))
    return paths


# ------------------------------------------------------------------------------ population variability
def _spread(values: np.ndarray) -> dict:
    """min, max, mean, std (ddof = 1) and the count of the non-NaN values (+inf kept: mean inf, std NaN)."""
    x = values[~np.isnan(values)]
    if not x.size:
        return {"seeds": 0, "mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan}
    finite = bool(np.isfinite(x).all())
    return {"seeds": int(x.size), "mean": float(x.mean()),
            "std": float(x.std(ddof=1)) if x.size > 1 and finite else math.nan,
            "min": float(x.min()), "max": float(x.max())}


def seed_variability(summaries: Mapping, metrics: Sequence[str] = MAIN_METRICS, by: str = "variant",
                     labels: dict | None = None, fraction: float = CVAR_FRACTION):
    """How much each summary statistic moves between populations (the same study, several seeds).

    Args:
        summaries: seed -> the :func:`summarize_population` table of that seed's population.
        metrics: the metrics whose statistics are compared.
        by: the group column (variant). labels: row labels of spec §8 for the display.
        fraction: the CVaR tail fraction of the summaries.

    Returns:
        (numeric, display). ``numeric``: one row a (group, statistic) for ``failure_rate``,
        ``<m>_mean``, ``<m>_std`` of each metric and the CVaR, with ``seeds`` (the seeds with a value:
        NaN, i.e. n/a or n = 0, is left out), ``mean``, ``std`` (ddof = 1 across the seeds; NaN with one
        value or an infinite one), ``min``, ``max`` and the value of each seed (``seed_<s>``).
        ``display``: the failure rate, the means among bounded and the CVaR, one row a (group,
        statistic): the value of each seed, ``mean ± std`` and ``[min, max]`` across the seeds.
    """
    import pandas as pd

    seeds = list(summaries)
    if not seeds:
        raise ValueError("summaries: expected the summary of at least one seed")
    cvar = _cvar_column(fraction)
    statistics = ["failure_rate", *[f"{m}_{s}" for m in metrics for s in ("mean", "std")], cvar]
    shown = {"failure_rate": "failure rate", **{f"{m}_mean": f"{m} mean among bounded" for m in metrics},
             cvar: f"CVaR{cvar[len('rms_z1_cvar'):]} rms_z1, all plants"}
    tables = {s: summaries[s].set_index(by) for s in seeds}
    groups = list(dict.fromkeys(g for s in seeds for g in tables[s].index))
    numeric, display = [], []
    for group in groups:
        missing = not_applicable(group) if by == "variant" else frozenset()
        for stat in statistics:
            if not any(stat in tables[s].columns for s in seeds):
                continue
            values = np.array([float(tables[s].at[group, stat]) if group in tables[s].index and stat in
                               tables[s].columns else math.nan for s in seeds])
            spread = _spread(values)
            numeric.append({by: group, "statistic": stat, **spread,
                            **{f"seed_{s}": v for s, v in zip(seeds, values)}})
            if stat not in shown:
                continue
            row = {"row": (labels or {}).get(group, ""), by: group, "statistic": shown[stat]}
            metric = stat.rsplit("_", 1)[0]
            if metric in missing:
                row.update({f"seed {s}": NOT_APPLICABLE for s in seeds}, **{"mean ± std": NOT_APPLICABLE,
                                                                           "[min, max]": NOT_APPLICABLE})
            else:
                scale = 100.0 if stat == "failure_rate" else 1.0
                unit = " %" if stat == "failure_rate" else ""
                row.update({f"seed {s}": _num(scale * v) + unit if math.isfinite(v) else _num(v)
                            for s, v in zip(seeds, values)})
                infinite = int(np.isposinf(values).sum())
                if infinite:
                    row["mean ± std"] = f"inf in {infinite} of {spread['seeds']} seeds"
                elif spread["seeds"]:
                    row["mean ± std"] = mean_std_text(scale * spread["mean"], scale * spread["std"]) + unit
                else:
                    row["mean ± std"] = "-"
                row["[min, max]"] = (f"[{_num(scale * spread['min'])}, {_num(scale * spread['max'])}]{unit}"
                                     if spread["seeds"] else "-")
            display.append(row)
    display = pd.DataFrame(display)
    if not labels and "row" in display.columns:
        display = display.drop(columns="row")
    return pd.DataFrame(numeric), display


# ------------------------------------------------------------------------------------------ tuning
def _ranked_bounded(ranked):
    ok = ranked["bounded"].astype(bool) & np.isfinite(ranked["rms_z1"].to_numpy(dtype=float))
    return ranked[ok.to_numpy()]


def _best_description(row, index_name: str = "candidate") -> str:
    parts = [f"{_num(row['rms_z1'], 3)} (#{int(row[index_name])}, TV {_num(row['tv_u'], 3)}"]
    if "n_sign_N" in row:
        signs = f"{_num(row['n_sign_N'])}"
        second = row.get("n_sign_N2", math.nan)
        if second is not None and math.isfinite(float(second)):  # NaN: the design has no zeta_2 (n/a)
            signs += f" + {_num(float(second))}"
        parts.append(f"sign changes of N {signs}")
    if "frac_sat" in row:
        parts.append(f"saturated {100 * row['frac_sat']:.0f} %")
    return ", ".join(parts) + ")"


def tuned_comparison(ranked: dict, thresholds: Sequence[float] = (0.1, 0.15)):
    """The tuned comparison of spec §12 between designs searched with the same shared draws.

    Every share carries its Wilson 95 % interval (``lo``, ``hi``), every statistic over the bounded
    candidates names its count (``n``), and a metric a design has no signal for
    (:func:`not_applicable`, e.g. zeta_2 of ``proposed``) is NaN, "n/a", whatever the ranked table holds.

    Args:
        ranked: design name -> ranked table of :func:`~torch_adaptive.studies._tuning.rank_candidates`
            (columns ``candidate``, ``bounded``, ``rms_z1``, ``tv_u``, ``n_sign_N``, ...). Candidate i
            of every design shares the draws of the parameters the designs have in common.
        thresholds: rms_z1 levels of the "lowest TV among sets with rms_z1 <= level" rows.

    Returns:
        (numeric, display): a long numeric table (statistic, design, value, n, lo, hi) and a display
        table with one row a statistic and one column a design. The paired rows compare the first
        design with each other one over the candidates bounded for both.
    """
    import pandas as pd

    names = list(ranked)
    ranked = {name: mark_not_applicable(table, variant=name) for name, table in ranked.items()}
    numeric, display = [], {}

    def put(stat: str, name: str, value, text: str, n=None, interval=(math.nan, math.nan)) -> None:
        numeric.append({"statistic": stat, "design": name, "value": value,
                        "n": math.nan if n is None else n, "lo": interval[0], "hi": interval[1]})
        display.setdefault(stat, {})[name] = text

    for name in names:
        table = ranked[name]
        ok = _ranked_bounded(table)
        n, n_ok = len(table), len(ok)
        put("candidates", name, n, str(n), n=n)
        put("bounded", name, n_ok / n if n else math.nan, share_text(n_ok, n), n=n,
            interval=wilson_interval(n_ok, n))
        if n_ok:
            best = ok.sort_values(["rms_z1", "candidate"]).iloc[0]
            put("best rms_z1 among bounded", name, float(best["rms_z1"]),
                f"{_best_description(best)}; n = {n_ok}", n=n_ok)
        else:
            put("best rms_z1 among bounded", name, math.nan, "- (n = 0)", n=0)
        for level in thresholds:
            qualify = ok[ok["rms_z1"] <= level]
            stat = f"lowest TV among sets with rms_z1 <= {level:g}"
            if len(qualify):
                row = qualify.sort_values(["tv_u", "candidate"]).iloc[0]
                put(stat, name, float(row["tv_u"]), f"{_num(row['tv_u'])} (rms {_num(row['rms_z1'], 3)}, "
                    f"#{int(row['candidate'])}; {len(qualify)} of {n_ok} bounded sets qualify)", n=len(qualify))
            else:
                put(stat, name, math.nan, f"none qualifies (of {n_ok} bounded)", n=0)
        missing = not_applicable(name)
        for metric in ("rms_z1", "tv_u", "n_sign_N", "n_sign_N2", "peak_zeta", "peak_zeta2", "frac_sat"):
            if metric in ok.columns:
                stat = f"median {metric} among bounded"
                if metric in missing:
                    put(stat, name, math.nan, NOT_APPLICABLE, n=0)
                    continue
                x = ok[metric].to_numpy(dtype=float)
                x = x[np.isfinite(x)]
                value = float(np.median(x)) if x.size else math.nan
                put(stat, name, value, f"{_num(value, 3)} (n = {x.size})" if x.size else "- (n = 0)", n=x.size)
    first = names[0] if names else None
    for other in names[1:]:
        a = ranked[first].set_index("candidate")
        b = ranked[other].set_index("candidate")
        common = a.index.intersection(b.index)
        a, b = a.loc[common], b.loc[common]
        both = (a["bounded"].astype(bool) & b["bounded"].astype(bool)).to_numpy()
        a, b = a[both], b[both]
        pairs = len(a)
        put(f"pairs bounded for both ({first} vs {other})", other, pairs, str(pairs), n=pairs)
        if pairs:
            lower_tv = int((a["tv_u"].to_numpy() < b["tv_u"].to_numpy()).sum())
            lower_rms = int((a["rms_z1"].to_numpy() < b["rms_z1"].to_numpy()).sum())
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = float(np.median(b["tv_u"].to_numpy() / a["tv_u"].to_numpy()))
            put(f"{first} has the lower TV (share of pairs)", other, lower_tv / pairs,
                f"{share_text(lower_tv, pairs)} of pairs", n=pairs, interval=wilson_interval(lower_tv, pairs))
            put(f"median TV ratio {other} / {first}", other, ratio, f"{_num(ratio, 3)} (n = {pairs} pairs)",
                n=pairs)
            put(f"{first} has the lower rms_z1 (share of pairs)", other, lower_rms / pairs,
                f"{share_text(lower_rms, pairs)} of pairs", n=pairs, interval=wilson_interval(lower_rms, pairs))
    frame = pd.DataFrame(numeric)
    table = pd.DataFrame([{"statistic": stat, **{n: row.get(n, "") for n in names}} for stat, row in display.items()])
    return frame, table
