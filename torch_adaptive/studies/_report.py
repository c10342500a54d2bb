"""Figures and tables of a run: the paper's Figs 1-5 (Example 1) and 7-11 (Example 2), comparisons, tables.

Every plotting function takes a :class:`~torch_adaptive.sim._results.SimResult` or the DataFrame of
``SimResult.to_frame()`` (columns ``t, y, y_ref, v, u, x1.., xhat1.., zeta, nussbaum, lambda, ...``)
and an output path, and writes one PNG. matplotlib is imported inside the functions and used
through its object API (``matplotlib.figure.Figure`` with the Agg canvas), so importing
``torch_adaptive`` does not import matplotlib and no global backend or pyplot state is touched.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path


def as_frame(data, plant: int = 0):
    """A DataFrame of one plant's series from a SimResult (``to_frame(plant)``) or a DataFrame."""
    if hasattr(data, "to_frame") and hasattr(data, "series"):
        return data.to_frame(plant=plant)
    return data


def _figure(rows: int = 1, height: float = 3.2, width: float = 7.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _save(fig, path) -> Path:
    from ..design._files import atomic_target

    path = Path(path)
    with atomic_target(path) as tmp:  # a temporary name, then renamed: never a partial PNG
        fig.savefig(tmp, dpi=120)
    return path


def plot_output(data, path, *, time_label: str = "t", y_label: str = "y", title: str | None = None) -> Path:
    """Output y against the reference y_r (Fig. 1 / Fig. 7)."""
    df = as_frame(data)
    fig, (ax,) = _figure()
    ax.plot(df["t"], df["y_ref"], color="tab:blue", lw=1.2, label="reference $y_r$")
    ax.plot(df["t"], df["y"], color="tab:red", lw=1.2, label="output $y$")
    ax.set_xlabel(time_label)
    ax.set_ylabel(y_label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def plot_state_estimate(data, path, index: int, *, label: str | None = None, time_label: str = "t",
                        title: str | None = None) -> Path:
    """State i (1-based) and its observer estimate (Figs 3-4 / 8-9).

    The observer estimates X of Remark 1; if the frame has ``X<i>`` columns they are plotted,
    else ``x<i>`` (identical in both examples, where sign(G_2) = +1).
    """
    df = as_frame(data)
    true_col = f"X{index}" if f"X{index}" in df else f"x{index}"
    fig, (ax,) = _figure()
    ax.plot(df["t"], df[true_col], color="tab:red", lw=1.2, label=f"${true_col[0]}_{index}$ (plant)")
    ax.plot(df["t"], df[f"xhat{index}"], color="tab:blue", lw=1.2, ls="--", label=f"$\\hat X_{index}$ "
                                                                                  "(observer)")
    ax.set_xlabel(time_label)
    ax.set_ylabel(f"x_{index}" if label is None else label)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def plot_control(data, path, *, u_min: float | None = None, u_max: float | None = None, time_label: str = "t",
                 y_label: str = "control", title: str | None = None) -> Path:
    """Designed control v and the saturated input u = sat(v), with the actuator limits (Fig. 2 / Fig. 10)."""
    df = as_frame(data)
    fig, axes = _figure(2, height=2.6)
    axes[0].plot(df["t"], df["v"], color="tab:gray", lw=1.0, label="designed control $v$")
    axes[1].plot(df["t"], df["u"], color="tab:green", lw=1.2, label="system input $u$ = sat($v$)")
    for ax in axes:
        for limit in (u_min, u_max):
            if limit is not None:
                ax.axhline(limit, color="k", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
        ax.set_ylabel(y_label)
    axes[-1].set_xlabel(time_label)
    if title:
        axes[0].set_title(title, fontsize=10)
    return _save(fig, path)


def plot_nussbaum(data, path, *, time_label: str = "t", title: str | None = None) -> Path:
    """Nussbaum gain N(zeta) and its argument zeta (Fig. 5 / Fig. 11)."""
    df = as_frame(data)
    fig, axes = _figure(2, height=2.6)
    axes[0].plot(df["t"], df["nussbaum"], color="tab:blue", lw=1.2)
    axes[0].set_ylabel(r"$N(\zeta)$")
    axes[1].plot(df["t"], df["zeta"], color="tab:red", lw=1.2)
    axes[1].set_ylabel(r"$\zeta$")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(time_label)
    if title:
        axes[0].set_title(title, fontsize=10)
    return _save(fig, path)


def plot_auxiliary(data, path, *, time_label: str = "t", title: str | None = None) -> Path:
    """The other adaptive signals: lambda (63), Hhat = W_H^T S_H and the delay integral I."""
    df = as_frame(data)
    names = [(c, lab) for c, lab in (("lambda", r"$\lambda$"), ("h_hat", r"$\hat H$"), ("I", r"$I$"))
             if c in df]
    fig, axes = _figure(max(len(names), 1), height=2.2)
    for ax, (col, lab) in zip(axes, names):
        ax.plot(df["t"], df[col], lw=1.1)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(time_label)
    if title:
        axes[0].set_title(title, fontsize=10)
    return _save(fig, path)


def plot_comparison(frames: Mapping[str, object], path, *, signal: str = "y", reference: str | None = "y_ref",
                    time_label: str = "t", y_label: str | None = None, title: str | None = None,
                    error_panel: bool = True) -> Path:
    """One signal of several runs (label -> SimResult/DataFrame), with the reference and z_1 = y - y_r."""
    frames = {label: as_frame(d) for label, d in frames.items()}
    rows = 2 if error_panel and reference else 1
    fig, axes = _figure(rows, height=2.8)
    first = next(iter(frames.values()))
    if reference and reference in first:
        axes[0].plot(first["t"], first[reference], color="k", lw=1.0, ls="--", label="reference")
    for label, df in frames.items():
        axes[0].plot(df["t"], df[signal], lw=1.2, label=label)
        if rows == 2:
            axes[1].plot(df["t"], df[signal] - df[reference], lw=1.1, label=label)
    axes[0].set_ylabel(signal if y_label is None else y_label)
    if rows == 2:
        axes[1].axhline(0.0, color="k", lw=0.8)
        axes[1].set_ylabel(r"$z_1 = y - y_r$")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(time_label)
    if title:
        axes[0].set_title(title, fontsize=10)
    return _save(fig, path)


def plot_required_input(t, curves: Mapping[str, Sequence[float]], path, *, u_min: float, u_max: float,
                        time_label: str = "t", title: str | None = None) -> Path:
    """Input(s) that exact tracking needs (label -> values on ``t``) against the actuator range."""
    fig, (ax,) = _figure(height=3.4)
    for label, values in curves.items():
        ax.plot(t, values, lw=1.2, label=label)
    ax.axhspan(u_min, u_max, color="tab:green", alpha=0.08, label=f"actuator range [{u_min:g}, {u_max:g}]")
    for limit in (u_min, u_max):
        ax.axhline(limit, color="k", lw=0.8, ls=":")
    ax.set_xlabel(time_label)
    ax.set_ylabel("u")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def write_example_figures(data, out_dir, example, *, u_min: float | None = None,
                          u_max: float | None = None, prefix: str | None = None,
                          plant: int = 0) -> dict[str, Path]:
    """The paper's figure set of an example (Figs 1-5 or 7-11) plus ``<prefix>_adaptive.png``.

    Args:
        data: a SimResult or the DataFrame of one plant.
        out_dir: folder of the PNGs, named ``<prefix>_<figure>.png`` (prefix: the example name).
        example: an example's name or :class:`~torch_adaptive.design._examples.ExampleSpec`; its ``figures`` and
            ``time_label`` say what to draw (an example without figures gets Example 1's set).
        u_min, u_max: actuator limits drawn on the control figure.
        plant: which plant of a SimResult.

    Returns:
        figure id -> path.
    """
    spec = _example_spec(example)
    df = as_frame(data, plant)
    out_dir = Path(out_dir)
    prefix = spec.name if prefix is None else prefix
    time_label = spec.time_label
    paths: dict[str, Path] = {}
    for figure in _figures(spec):
        path = out_dir / f"{prefix}_{figure.id}.png"
        caption, options = figure.caption, figure.options
        if figure.kind == "output":
            plot_output(df, path, time_label=time_label, title=caption, **options)
        elif figure.kind == "state":
            plot_state_estimate(df, path, time_label=time_label, title=caption, **options)
        elif figure.kind == "control":
            plot_control(df, path, u_min=u_min, u_max=u_max, time_label=time_label, title=caption, **options)
        elif figure.kind == "nussbaum":
            plot_nussbaum(df, path, time_label=time_label, title=caption)
        paths[figure.id] = path
    paths["adaptive"] = plot_auxiliary(df, out_dir / f"{prefix}_adaptive.png", time_label=time_label,
                                       title="auxiliary state lambda (63), Hhat and the delay integral I")
    return paths


def _example_spec(example):
    from ..design._examples import get_example

    return get_example(example)


def _figures(spec):
    from ..design._examples import EXAMPLE1

    return spec.figures or EXAMPLE1.figures


def figure_captions(example) -> dict[str, str]:
    """figure id -> caption of the example's figures (plus ``adaptive``)."""
    caps = {figure.id: figure.caption for figure in _figures(_example_spec(example))}
    caps["adaptive"] = "lambda, Hhat and I"
    return caps


def _latex_fallback(df, caption: str | None, float_format: str) -> str:
    """A plain tabular (used where pandas' to_latex lacks its optional jinja2 dependency)."""

    def cell(v):
        if isinstance(v, float):
            return float_format % v
        return str(v).replace("_", r"\_").replace("%", r"\%")

    cols = [cell(c) for c in df.columns]
    lines = [r"\begin{table}", r"\centering"]
    if caption:
        lines.append(r"\caption{" + caption + "}")
    lines += [r"\begin{tabular}{" + "l" * len(cols) + "}", r"\hline", " & ".join(cols) + r" \\", r"\hline"]
    for row in df.itertuples(index=False):
        lines.append(" & ".join(cell(v) for v in row) + r" \\")
    lines += [r"\hline", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def write_table(df, path_stem, caption: str | None = None, *, float_format: str = "%.4g") -> dict[str, Path]:
    """Write a table as ``<stem>.md`` (tabulate), ``<stem>.csv`` and ``<stem>.tex`` (DataFrame.to_latex).

    Args:
        df: the table (its index is not written).
        path_stem: path without suffix.
        caption: caption (a first line in the .md, ``\\caption`` in the .tex).
        float_format: printf format of floats in the .md and .tex.

    Returns:
        suffix (``"md"``, ``"csv"``, ``"tex"``) -> path.
    """
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = {ext: stem.with_name(stem.name + "." + ext) for ext in ("md", "csv", "tex")}
    markdown = df.to_markdown(index=False, floatfmt=float_format.lstrip("%"))
    from ..design._files import atomic_target, write_text_atomic

    write_text_atomic(paths["md"], (f"{caption}\n\n" if caption else "") + markdown + "\n")
    with atomic_target(paths["csv"]) as tmp:
        df.to_csv(tmp, index=False)
    try:
        latex = df.to_latex(index=False, caption=caption, float_format=lambda v: float_format % v)
    except ImportError:
        latex = _latex_fallback(df, caption, float_format)
    write_text_atomic(paths["tex"], latex)
    return paths
