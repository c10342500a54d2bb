"""Summary statistics of study tables, and the tables written as Markdown, CSV and LaTeX.

Definitions (one group = the plants of one variant, ``n`` plants of which ``n_b`` stayed bounded):

* ``failure_rate`` = (n - n_b) / n: the fraction of plants flagged diverged (spec §9 ``bounded``);
* ``<metric>_mean`` and ``<metric>_std``: mean and sample standard deviation (ddof = 1; NaN with
  one value) of the metric over the *bounded* plants whose value is finite;
* ``rms_z1_cvar10``: the conditional value at risk of rms_z1 over the worst 10 %, i.e. the mean of
  the k = ceil(0.1 * m) largest finite rms_z1 values of the bounded plants, m of them
  (:func:`cvar_worst`); with m = 0 it is NaN, with m <= 10 it is the worst value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..accuracy import with_accuracy

MAIN_METRICS = ("rms_z1", "rms_z1_late", "max_z1", "tv_u", "int_u2", "frac_sat", "peak_obs_err")
CVAR_FRACTION = 0.1


def cvar_worst(values, fraction: float = CVAR_FRACTION) -> float:
    """CVaR of the upper tail: the mean of the ceil(fraction * m) largest finite values (m of them).

    Args:
        values: a sequence of numbers (NaN / inf entries are ignored).
        fraction: the tail fraction, in (0, 1].

    Returns:
        The tail mean; NaN when there is no finite value.

    Raises:
        ValueError: if ``fraction`` is not in (0, 1].
    """
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction: expected a number in (0, 1], got {fraction!r}")
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan
    k = math.ceil(fraction * x.size - 1e-12)  # ceil, robust to 0.1 * 30 = 3.0000000000000004
    worst = np.sort(x)[-k:]
    return float(worst.mean())


def _bounded_mask(frame):
    return frame["bounded"].astype(bool).to_numpy()


def summarize_population(frame, metrics: Sequence[str] = MAIN_METRICS, by: str = "variant",
                         fraction: float = CVAR_FRACTION):
    """One row a group (variant): plants, bounded, failure rate, mean/std of each metric, CVaR.

    Args:
        frame: the per-plant long table (columns ``by``, ``bounded`` and the metrics).
        metrics: the metrics to summarise (those absent from ``frame`` are skipped).
        by: the grouping column; groups keep their order of first appearance.
        fraction: the CVaR tail fraction.

    Returns:
        A DataFrame with columns ``by, plants, bounded, failure_rate, <m>_mean, <m>_std ...,
        rms_z1_cvar10``.
    """
    import pandas as pd

    rows = []
    present = [m for m in metrics if m in frame.columns]
    for group, part in frame.groupby(by, sort=False):
        ok = _bounded_mask(part)
        n, n_b = len(part), int(ok.sum())
        row = {by: group, "plants": n, "bounded": n_b, "failure_rate": (n - n_b) / n if n else math.nan}
        for metric in present:
            x = part[metric].to_numpy(dtype=float)[ok]
            x = x[np.isfinite(x)]
            row[f"{metric}_mean"] = float(x.mean()) if x.size else math.nan
            row[f"{metric}_std"] = float(x.std(ddof=1)) if x.size > 1 else math.nan
        if "rms_z1" in part.columns:
            row[f"rms_z1_cvar{round(100 * fraction)}"] = cvar_worst(part["rms_z1"].to_numpy(dtype=float)[ok],
                                                                    fraction)
        rows.append(row)
    return pd.DataFrame(rows)


def _num(value: float, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}g}"


def format_summary(summary, metrics: Sequence[str] = MAIN_METRICS, by: str = "variant", labels: dict | None = None):
    """The summary for reading: ``mean ± std`` strings, failure rate in %, row labels of spec §8."""
    import pandas as pd

    out = pd.DataFrame()
    if labels:
        out["row"] = [labels.get(v, "") for v in summary[by]]
    out[by] = summary[by]
    out["bounded"] = [f"{b}/{n}" for b, n in zip(summary["bounded"], summary["plants"])]
    out["failure rate"] = [f"{100 * r:.0f} %" for r in summary["failure_rate"]]
    for metric in metrics:
        if f"{metric}_mean" in summary.columns:
            out[metric] = [f"{_num(m)} ± {_num(s, 2)}" if math.isfinite(s) else _num(m)
                           for m, s in zip(summary[f"{metric}_mean"], summary[f"{metric}_std"])]
    cvar = [c for c in summary.columns if c.startswith("rms_z1_cvar")]
    for col in cvar:
        out[f"CVaR{col[len('rms_z1_cvar'):]} rms_z1"] = [_num(v) for v in summary[col]]
    return out


def _latex_escape(text) -> str:
    text = str(text)
    for char, repl in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                       ("±", r"$\pm$")):
        text = text.replace(char, repl)
    return text


def to_latex(display, caption: str | None = None) -> str:
    """A plain ``tabular`` (no pandas Styler, so no jinja2 dependency)."""
    cols = [_latex_escape(c) for c in display.columns]
    lines = [r"\begin{table}", r"\centering"]
    if caption:
        lines.append(r"\caption{" + _latex_escape(caption) + "}")
    lines += [r"\begin{tabular}{" + "l" * len(cols) + "}", r"\hline", " & ".join(cols) + r" \\", r"\hline"]
    for row in display.itertuples(index=False):
        lines.append(" & ".join(_latex_escape(v) for v in row) + r" \\")
    lines += [r"\hline", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def write_tables(numeric, display, path_stem, caption: str | None = None, *, step=None) -> dict[str, Path]:
    """Write ``<stem>.csv`` (the numeric table, full precision), ``<stem>.md`` and ``<stem>.tex`` (display).

    Args:
        numeric, display: the tables. path_stem: the path without suffix. caption: the tables' caption.
        step: the :class:`~torch_adaptive.accuracy.StepChoice` the table was computed at: its accuracy line
            ends the caption (.md, .tex), and the CSV gets the columns ``dt``, ``numerical_error`` (the
            estimate, at ``error_dt``) and ``error_meets_rel``.

    Returns:
        suffix -> path.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = {ext: stem.with_name(f"{stem.name}.{ext}") for ext in ("md", "csv", "tex")}
    caption = with_accuracy(caption, step)
    if step is not None:
        numeric = numeric.assign(dt=step.dt, numerical_error=step.error, error_meets_rel=step.meets)
    numeric.to_csv(paths["csv"], index=False, float_format="%.17g")
    paths["md"].write_text((f"{caption}\n\n" if caption else "") + display.to_markdown(index=False) + "\n")
    paths["tex"].write_text(to_latex(display, caption))
    return paths


# ------------------------------------------------------------------------------------------ tuning
def _ranked_bounded(ranked):
    ok = ranked["bounded"].astype(bool) & np.isfinite(ranked["rms_z1"].to_numpy(dtype=float))
    return ranked[ok.to_numpy()]


def _best_description(row, index_name: str = "candidate") -> str:
    parts = [f"{_num(row['rms_z1'], 3)} (#{int(row[index_name])}, TV {_num(row['tv_u'], 3)}"]
    if "n_sign_N" in row:
        signs = f"{_num(row['n_sign_N'])}"
        if row.get("n_sign_N2", 0):
            signs += f" + {_num(row['n_sign_N2'])}"
        parts.append(f"sign changes of N {signs}")
    if "frac_sat" in row:
        parts.append(f"saturated {100 * row['frac_sat']:.0f} %")
    return ", ".join(parts) + ")"


def tuned_comparison(ranked: dict, thresholds: Sequence[float] = (0.1, 0.15)):
    """The tuned comparison of spec §12 between designs searched with the same shared draws.

    Args:
        ranked: design name -> ranked table of :func:`~torch_adaptive.studies.tuning.rank_candidates`
            (columns ``candidate``, ``bounded``, ``rms_z1``, ``tv_u``, ``n_sign_N``, ...). Candidate i
            of every design shares the draws of the parameters the designs have in common.
        thresholds: rms_z1 levels of the "lowest TV among sets with rms_z1 <= level" rows.

    Returns:
        (numeric, display): a long numeric table (statistic, design, value) and a display table
        with one row a statistic and one column a design. The paired rows compare the first
        design with each other one over the candidates bounded for both.
    """
    import pandas as pd

    names = list(ranked)
    numeric, display = [], {}

    def put(stat: str, name: str, value, text: str) -> None:
        numeric.append({"statistic": stat, "design": name, "value": value})
        display.setdefault(stat, {})[name] = text

    for name in names:
        table = ranked[name]
        ok = _ranked_bounded(table)
        n = len(table)
        put("candidates", name, n, str(n))
        put("bounded", name, len(ok) / n if n else math.nan, f"{100 * len(ok) / n:.0f} %" if n else "-")
        if len(ok):
            best = ok.sort_values(["rms_z1", "candidate"]).iloc[0]
            put("best rms_z1", name, float(best["rms_z1"]), _best_description(best))
        else:
            put("best rms_z1", name, math.nan, "-")
        for level in thresholds:
            qualify = ok[ok["rms_z1"] <= level]
            stat = f"lowest TV among sets with rms_z1 <= {level:g}"
            if len(qualify):
                row = qualify.sort_values(["tv_u", "candidate"]).iloc[0]
                put(stat, name, float(row["tv_u"]), f"{_num(row['tv_u'])} (rms {_num(row['rms_z1'], 3)}, "
                    f"#{int(row['candidate'])}; {len(qualify)} sets qualify)")
            else:
                put(stat, name, math.nan, "none qualifies")
        for metric in ("rms_z1", "tv_u", "n_sign_N", "n_sign_N2", "peak_zeta", "peak_zeta2", "frac_sat"):
            if metric in ok.columns:
                value = float(np.median(ok[metric].to_numpy(dtype=float))) if len(ok) else math.nan
                put(f"median {metric} (bounded)", name, value, _num(value, 3))
    first = names[0] if names else None
    for other in names[1:]:
        a = ranked[first].set_index("candidate")
        b = ranked[other].set_index("candidate")
        common = a.index.intersection(b.index)
        a, b = a.loc[common], b.loc[common]
        both = (a["bounded"].astype(bool) & b["bounded"].astype(bool)).to_numpy()
        a, b = a[both], b[both]
        pairs = len(a)
        put(f"pairs bounded for both ({first} vs {other})", other, pairs, str(pairs))
        if pairs:
            lower_tv = float((a["tv_u"].to_numpy() < b["tv_u"].to_numpy()).mean())
            lower_rms = float((a["rms_z1"].to_numpy() < b["rms_z1"].to_numpy()).mean())
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = float(np.median(b["tv_u"].to_numpy() / a["tv_u"].to_numpy()))
            put(f"{first} has the lower TV (share of pairs)", other, lower_tv, f"{100 * lower_tv:.0f} %")
            put(f"median TV ratio {other} / {first}", other, ratio, _num(ratio, 3))
            put(f"{first} has the lower rms_z1 (share of pairs)", other, lower_rms, f"{100 * lower_rms:.0f} %")
    frame = pd.DataFrame(numeric)
    table = pd.DataFrame([{"statistic": stat, **{n: row.get(n, "") for n in names}} for stat, row in display.items()])
    return frame, table
