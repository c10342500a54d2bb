"""Figures of the studies: box plots across variants, nominal trajectories, design-search scatter.

matplotlib is imported inside the functions and used through its object API (``Figure`` with
the Agg canvas): importing :mod:`torch_adaptive.studies` does not import it, and no pyplot or
global backend state is touched.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

METRIC_LABELS = {"rms_z1": "rms z_1 (after the transient)", "rms_z1_late": "rms z_1 (last quarter)",
                 "max_z1": "max |z_1| (after the transient)", "tv_u": "total variation of u",
                 "int_u2": "integral of u^2", "frac_sat": "fraction of time saturated",
                 "peak_obs_err": "peak observer error"}


def _figure(rows: int = 1, cols: int = 1, width: float = 8.0, height: float = 3.4, sharex: bool = False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def _save(fig, path: Path) -> Path:
    from ..design._files import atomic_target

    with atomic_target(path) as tmp:  # a temporary name, then renamed: never a partial PNG
        fig.savefig(tmp, dpi=110)
    return path


def population_boxplots(frame, metrics: Sequence[str], out_dir, variants: Sequence[str] | None = None,
                        title: str = "") -> dict[str, Path]:
    """One box plot a metric (``box_<metric>.png``): its values among the bounded plants, a box a variant.

    Each tick names its variant and the count n the box rests on (a survivor statistic, spec §9). A
    variant with no bounded plant is marked "all diverged", one whose design has no signal for the metric
    (:func:`~torch_adaptive.studies._summary.not_applicable`) "n/a", one whose bounded plants have no
    finite value "no value"; a metric whose values span more than two decades is drawn on a log axis.

    Returns:
        metric -> path.
    """
    from ._summary import NOT_APPLICABLE, mark_not_applicable, not_applicable

    out_dir = Path(out_dir)
    variants = list(dict.fromkeys(frame["variant"])) if variants is None else list(variants)
    frame = mark_not_applicable(frame)
    ok = frame["bounded"].astype(bool)
    paths = {}
    for metric in metrics:
        if metric not in frame.columns:
            continue
        data, notes = [], []
        for variant in variants:
            x = frame.loc[ok & (frame["variant"] == variant), metric].to_numpy(dtype=float)
            data.append(x[np.isfinite(x)])
            if metric in not_applicable(variant):
                notes.append(NOT_APPLICABLE)
            elif not (ok & (frame["variant"] == variant)).any():
                notes.append("all diverged")
            else:
                notes.append("no value")
        fig, axes = _figure(width=max(6.0, 0.6 * len(variants) + 2))
        ax = axes[0, 0]
        positions = [i + 1 for i, x in enumerate(data) if x.size]
        if positions:
            ax.boxplot([x for x in data if x.size], positions=positions, widths=0.6)
        values = np.concatenate([x for x in data if x.size]) if positions else np.array([])
        positive = values[values > 0]
        if positive.size and positive.size == values.size and positive.max() > 100 * positive.min():
            ax.set_yscale("log")
        for i, (x, note) in enumerate(zip(data, notes), start=1):
            if not x.size:
                ax.text(i, 0.5, note, rotation=90, ha="center", va="center",
                        transform=ax.get_xaxis_transform(), fontsize=8, color="0.4")
        ticks = [f"{v} (n = {x.size})" for v, x in zip(variants, data)]
        ax.set_xticks(range(1, len(variants) + 1), ticks, rotation=45, ha="right")
        ax.set_xlim(0.5, len(variants) + 0.5)
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        what = f"{metric} among the bounded plants (n a box)"
        ax.set_title(f"{title}: {what}" if title else what)
        paths[metric] = _save(fig, out_dir / f"box_{metric}.png")
    return paths


def nominal_trajectory_plot(trajectories: Mapping[str, object], path, title: str = "", time_label: str = "t") -> Path:
    """y (with y_ref), u and zeta of the nominal plant, one line a variant, on three stacked panels.

    Args:
        trajectories: variant -> DataFrame of ``SimResult.to_frame(0)`` (columns t, y, y_ref, u, zeta).
        path: the PNG.
        title: the figure's title.
        time_label: the label of the time axis.
    """
    fig, axes = _figure(rows=3, width=8.0, height=2.6, sharex=True)
    ax_y, ax_u, ax_z = axes[:, 0]
    reference_drawn = False
    for variant, frame in trajectories.items():
        t = frame["t"].to_numpy()
        if "y" in frame:
            ax_y.plot(t, frame["y"], lw=0.9, label=variant)
        if "y_ref" in frame and not reference_drawn:
            ax_y.plot(t, frame["y_ref"], "k--", lw=1.0, label="y_r")
            reference_drawn = True
        if "u" in frame:
            ax_u.plot(t, frame["u"], lw=0.8)
        if "zeta" in frame:
            ax_z.plot(t, frame["zeta"], lw=0.8)
    ax_y.set_ylabel("y")
    ax_u.set_ylabel("u = sat(v)")
    ax_z.set_ylabel("zeta")
    ax_z.set_xlabel(time_label)
    ax_y.legend(fontsize=7, ncol=4, loc="best")
    if title:
        ax_y.set_title(title)
    return _save(fig, Path(path))


def tuning_scatter(ranked: Mapping[str, object], path, title: str | None = None) -> Path:
    """rms_z1 against the control's total variation for every bounded candidate, a colour a design."""
    fig, axes = _figure(width=6.5, height=4.5)
    ax = axes[0, 0]
    for name, table in ranked.items():
        ok = table["bounded"].astype(bool).to_numpy() & np.isfinite(table["rms_z1"].to_numpy(dtype=float))
        part = table[ok]
        ax.scatter(part["tv_u"].clip(lower=1e-6), part["rms_z1"], s=10, alpha=0.6, label=f"{name} ({ok.sum()})")
        first = table[table["candidate"] == 0]
        if len(first) and bool(first["bounded"].iloc[0]):
            ax.scatter(first["tv_u"], first["rms_z1"], s=80, marker="*", edgecolor="k")
    if ax.has_data():
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("total variation of u")
    ax.set_ylabel("rms z_1 (after the transient)")
    ax.set_title("design search: tracking against control oscillation (star: candidate 0)" if title is None else title)
    return _save(fig, Path(path))
