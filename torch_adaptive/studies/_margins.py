"""Margin maps: where the method works, over a grid of (delay scale x actuator limit).

Each cell (s, u) of the grid runs the study's population (:func:`~torch_adaptive.design._population.
sample_population`, plant 0 nominal) with every plant's delay scaled, tau_b -> s tau_b, and the
actuator limit set to u: ``u_max = u`` and, where the example's nominal limits are symmetric
(Example 1: [-10, 10]), ``u_min = -u``; otherwise (Example 2: [0, 20]) ``u_min`` keeps its nominal
value. Every cell and plant of every variant is one row of one chunked, resumable sweep
(:func:`~torch_adaptive.studies._sweep.run_sweep`): row r is cell r // N, plant r % N.

Per cell (spec §9 "failure-counting" measures): the failure rate with its Wilson 95 % interval,
the median of rms_z1_late among the bounded plants (with their number), and the nominal plant's
rms_z1_late. The paper's operating point is the cell s = 1, u = the nominal limit.

The grid axes are geometric (``LO:HI:N``: N points from LO to HI, equal ratios), since delay and
limit span decades; :func:`parse_axis` reads them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..design._files import atomic_target, write_text_atomic
from ..design._population import population_spec, sample_population
from ._summary import wilson_interval
from ._sweep import ChunkTask, StudyRun, default_run, split_rows, stable_hash

DEFAULT_GRIDS = {  # example -> (tau scales, actuator limits): the paper's point (1, nominal) inside each
    "example1": ("0.125:2:5", "10:1000:3"),  # tau scale 1/8 .. 2 (nominal 0.35 s -> 0.044 .. 0.7); |u| <= 10 .. 1000
    "example2": ("0.5:8:5", "10:80:4"),  # tau 0.09..1.44 min around 0.18; u_max 10..80 mol/L around 20
}
DEFAULT_PLANTS = 16
MEDIAN_DIGITS = 3  # significant digits of the median in margins.md and on the heatmap
COLOUR_STEPS = 10  # the median colour scale spans at least this many units of the table's last digit


def default_grid(example, given: bool = False) -> tuple[str, str]:
    """The default axes (tau scales, actuator limits) ``example`` declares (``ExampleSpec.margin_grid``).

    Args:
        given: both axes are given (``--tau-scale`` and ``--u-max``): an example without a grid is then fine
            (the returned axes, one point each, are not used).

    Raises:
        ValueError: if the example declares no grid and the axes are not given, naming the field to add.
    """
    from ..design._examples import get_example

    spec = get_example(example)
    if spec.margin_grid is not None:
        return spec.margin_grid
    if given:
        return ("1:1:1", "1:1:1")
    raise ValueError(f"margins: {spec.name} declares no default grid; pass --tau-scale LO:HI:N and --u-max LO:HI:N, "
                     f"or add ExampleSpec.margin_grid = ('LO:HI:N', 'LO:HI:N') (tau scales, actuator limits)")


DEFAULT_CHUNK = 128
INDEX = "row"


def parse_axis(text: str, flag: str) -> tuple[float, ...]:
    """``"LO:HI:N"`` -> N geometrically spaced values from LO to HI (N = 1: LO alone, which must equal HI).

    Raises:
        ValueError: naming ``flag``, for a malformed text, LO or HI not finite and > 0, LO > HI, or N < 1.
    """
    parts = str(text).split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected LO:HI:N, e.g. 0.125:2:5 (N values from LO to HI, "
                         "geometric)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"{flag} {text!r}: expected 0 < LO <= HI, both finite")
    if n < 1 or (n == 1 and lo != hi):
        raise ValueError(f"{flag} {text!r}: expected N >= 2 (or N = 1 with LO = HI)")
    if n == 1:
        return (lo,)
    ratio = (hi / lo) ** (1.0 / (n - 1))
    values = [lo * ratio ** k for k in range(n)]
    values[-1] = hi  # exact end point
    return tuple(float(f"{v:.6g}") for v in values)


@dataclass(frozen=True)
class MarginGrid:
    """The (delay scale x actuator limit) grid: ``cells`` in row-major order (scale, then limit)."""

    tau_scales: tuple[float, ...]
    u_limits: tuple[float, ...]

    @property
    def cells(self) -> list[tuple[float, float]]:
        """[(tau scale, limit)], scale-major."""
        return [(s, u) for s in self.tau_scales for u in self.u_limits]


@dataclass
class MarginPlan:
    """A margin map, ready to run.

    Attributes:
        example, variants, seed, out_dir, run: what and how. grid: the cells.
        population: the sampled population (before scaling). rows: the per-row parameters
            (``cell``, ``plant``, ``tau_scale``, ``u_limit`` and the sampled values).
        nominal_limits: (u_min, u_max) of the example. symmetric: whether a cell sets u_min = -u.
        base: the overrides every row shares (configuration: ``--config``, ``--set``).
        tasks: variant -> its chunks. step: the StepChoice of ``run.dt`` (None: not probed).
    """

    example: str
    variants: list[str]
    seed: int
    out_dir: Path
    run: StudyRun
    grid: MarginGrid
    population: object
    rows: object
    nominal_limits: tuple[float, float]
    symmetric: bool
    base: dict = field(default_factory=dict)
    tasks: dict = field(default_factory=dict)
    step: object = None

    @property
    def all_tasks(self) -> list[ChunkTask]:
        """Every chunk of every variant."""
        return [t for v in self.variants for t in self.tasks[v]]

    @property
    def n_plants(self) -> int:
        """Plants a cell."""
        return len(self.population)

    def describe(self) -> dict:
        """The study's settings for the manifest."""
        return {"example": self.example, "variants": list(self.variants), "plants_per_cell": self.n_plants,
                "seed": self.seed, "tau_scales": list(self.grid.tau_scales), "u_limits": list(self.grid.u_limits),
                "symmetric_limits": self.symmetric, "nominal_limits": list(self.nominal_limits),
                "T": self.run.t_end, "dt": self.run.dt, "transient": self.run.transient,
                "population": population_spec(self.example).describe()}


def plan_margins(example: str, out_dir, *, variants=("proposed",), grid: MarginGrid | None = None,
                 n_plants: int = DEFAULT_PLANTS, seed: int = 0, base: dict | None = None,
                 run: StudyRun | None = None, chunk_size: int = DEFAULT_CHUNK, step=None) -> MarginPlan:
    """Draw the population, build every cell's rows and split each variant's rows into chunks (no work).

    Raises:
        ValueError: for an unknown variant, N < 1, an empty grid, a parameter the example rejects, or a step
            longer than the shortest scaled delay (:func:`~torch_adaptive.studies._ablation.check_delays`).
    """
    import pandas as pd

    from ..design._examples import build_example, get_example, resolve_parameters
    from ..design._registry import design_name, example_name
    from ..design._variants import DESIGNS
    from ._ablation import check_delays

    example = example_name(example)
    variants = [design_name(v) for v in variants]
    unknown = [v for v in variants if v not in DESIGNS]
    if unknown or not variants:
        raise ValueError(f"--variants {variants}: expected one or more of {list(DESIGNS)}")
    if isinstance(n_plants, bool) or not isinstance(n_plants, int) or n_plants < 1:
        raise ValueError(f"--plants {n_plants!r}: expected an integer >= 1")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size {chunk_size!r}: expected an integer >= 1")
    if grid is None:
        scales, limits = default_grid(example)
        grid = MarginGrid(parse_axis(scales, "--tau-scale"), parse_axis(limits, "--u-max"))
    run = run or default_run(example)
    base = dict(base or {})
    nominal = resolve_parameters(get_example(example), base)
    actuator = get_example(example).parameters(nominal).actuator
    u_min, u_max = float(actuator.u_min), float(actuator.u_max)
    symmetric = u_min == -u_max
    if not symmetric and any(u <= u_min for u in grid.u_limits):
        raise ValueError(f"--u-max {list(grid.u_limits)}: every limit must exceed {example}'s u_min = {u_min:g}")
    population = sample_population(example, n_plants, seed, nominal, dt=0.0)
    sampled_names = [c for c in population.columns if c != "plant"]
    frames = []
    for cell, (scale, limit) in enumerate(grid.cells):
        rows = population.copy()
        rows["tau"] = rows["tau"] * scale  # tau_b -> s tau_b
        rows["u_max"] = limit
        if symmetric:
            rows["u_min"] = -limit
        rows.insert(0, "cell", cell)
        rows.insert(2, "tau_scale", scale)
        rows.insert(3, "u_limit", limit)
        frames.append(rows)
    table = pd.concat(frames, ignore_index=True)
    table.insert(0, INDEX, range(len(table)))
    check_delays(table["tau"].tolist(), run.dt)
    columns = sampled_names + ["u_max"] + (["u_min"] if symmetric else [])
    params = {k: v for k, v in base.items() if k not in columns}
    for variant in variants:
        build_example(example, variant, batch=1, overrides=params)  # validate before any work
    out = Path(out_dir)
    config_hash = stable_hash({"population": population_spec(example).describe(), "index": INDEX,
                               "grid": [list(grid.tau_scales), list(grid.u_limits)], "plants": n_plants})
    plan = MarginPlan(example, variants, seed, out, run, grid, population, table, (u_min, u_max), symmetric,
                      base=params, step=step)
    for variant in variants:
        plan.tasks[variant] = [
            ChunkTask(study="margins", example=example, variant=variant, index_name=INDEX, start=start, stop=stop,
                      run=run, base=params,
                      sampled={name: tuple(float(v) for v in table[name].iloc[start:stop]) for name in columns},
                      seed=seed, config_hash=config_hash, chunk_dir=str(out / "chunks" / variant))
            for start, stop in split_rows(len(table), chunk_size)]
    return plan


def collect_margins(plan: MarginPlan, outcome):
    """The per-row long table: variant, row, cell, plant, tau_scale, u_limit, the sampled values, the metrics."""
    import pandas as pd

    frames = [outcome.frames[t.key] for t in plan.all_tasks if t.key in outcome.frames]
    if not frames:
        return pd.DataFrame()
    frame = pd.concat(frames, ignore_index=True)
    cells = plan.rows[[INDEX, "cell", "plant", "tau_scale", "u_limit"]]
    frame = frame.merge(cells, on=INDEX, how="left")
    front = ["variant", INDEX, "cell", "plant", "tau_scale", "u_limit"]
    return frame[front + [c for c in frame.columns if c not in front]]


def summarize_cells(frame, metric: str = "rms_z1_late"):
    """One row a (variant, cell): plants, failures, failure rate and its Wilson 95 % interval, the median
    of ``metric`` among the bounded plants (NaN when none is bounded) and their number, plant 0's value."""
    import numpy as np
    import pandas as pd

    rows = []
    for (variant, cell), group in frame.groupby(["variant", "cell"], sort=False):
        bounded = group["bounded"].astype(bool)
        n, failed = len(group), int((~bounded).sum())
        lo, hi = wilson_interval(failed, n)
        values = group.loc[bounded, metric].to_numpy(dtype=float)
        nominal = group.loc[group["plant"] == 0]
        rows.append({"variant": variant, "cell": int(cell), "tau_scale": float(group["tau_scale"].iloc[0]),
                     "u_limit": float(group["u_limit"].iloc[0]), "plants": n, "failed": failed,
                     "failure_rate": failed / n, "failure_lo": lo, "failure_hi": hi,
                     f"median_{metric}": float(np.median(values)) if len(values) else math.nan,
                     "n_bounded": n - failed,
                     f"nominal_{metric}": (float(nominal[metric].iloc[0]) if len(nominal) and
                                           bool(nominal["bounded"].iloc[0]) else math.nan)})
    return pd.DataFrame(rows)


def margin_table(cells, variant: str, metric: str = "rms_z1_late"):
    """The Markdown-ready grid of one variant: a row a delay scale, a column a limit; each entry
    ``failure % [Wilson 95 %] · median (n bounded)``."""
    import pandas as pd

    part = cells[cells["variant"] == variant]
    limits = sorted(part["u_limit"].unique())
    rows = []
    for scale, group in part.groupby("tau_scale", sort=True):
        row = {"tau scale": f"{scale:.4g}"}
        for _, c in group.set_index("u_limit").reindex(limits).iterrows():
            median = c[f"median_{metric}"]
            text = f"{100 * c['failure_rate']:.0f} % [{100 * c['failure_lo']:.0f}, {100 * c['failure_hi']:.0f}]"
            text += (f" · {median:.{MEDIAN_DIGITS}g} (n = {int(c['n_bounded'])})" if c["n_bounded"]
                     else " · n/a (n = 0)")
            row[f"u ≤ {c.name:.4g}"] = text  # 4 significant digits, as every table
        rows.append(row)
    return pd.DataFrame(rows)


def round_significant(values, digits: int = MEDIAN_DIGITS):
    """``values`` (an array) rounded to ``digits`` significant digits, as the table prints them (NaN, inf and 0
    kept)."""
    import numpy as np

    values = np.asarray(values, dtype=float)
    out = values.copy()
    ok = np.isfinite(values) & (values != 0)
    exponent = np.floor(np.log10(np.abs(values[ok])))
    scale = 10.0 ** (digits - 1 - exponent)
    out[ok] = np.round(values[ok] * scale) / scale
    return out


def colour_range(values, digits: int = MEDIAN_DIGITS, steps: int = COLOUR_STEPS) -> tuple[float, float] | None:
    """(vmin, vmax) of the median heatmap's colour scale, None without a finite positive value.

    The values are first rounded to the table's ``digits`` (:func:`round_significant`), so that cells the table
    shows as equal get one colour. The range then spans at least ``steps`` units of the table's last digit
    (the resolution, one unit in the ``digits``-th digit of the largest value), widened evenly around the data
    where it is narrower: a difference of one printed digit moves the colour by at most 1/steps of the scale.
    The colour scale is logarithmic, so vmin stays > 0 (with ``digits`` digits every value is at least
    10^(digits-1) resolutions, far above the widening).
    """
    import numpy as np

    rounded = round_significant(values, digits)
    finite = rounded[np.isfinite(rounded) & (rounded > 0)]
    if not len(finite):
        return None
    lo, hi = float(finite.min()), float(finite.max())
    resolution = 10.0 ** (math.floor(math.log10(hi)) - (digits - 1))
    missing = steps * resolution - (hi - lo)
    if missing > 0:
        lo, hi = lo - missing / 2, hi + missing / 2
    return max(lo, finite.min() / 2), hi


def _grid_ticks(ax, axis: str, values) -> None:
    """Ticks at the grid's own values (3 significant digits), without the log axis' minor labels (which overlap
    on a short axis); x labels are slanted, and thinned to at most 8."""
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    shown = list(values)[:: max(1, math.ceil(len(values) / 8))]
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_major_locator(FixedLocator(shown))
    target.set_minor_locator(NullLocator())
    target.set_minor_formatter(NullFormatter())
    if axis == "x":
        ax.set_xticks(shown, [f"{v:.3g}" for v in shown], rotation=45, ha="right", rotation_mode="anchor")
    else:
        ax.set_yticks(shown, [f"{v:.3g}" for v in shown])


def margins_figure(cells, *, example: str, operating_point: tuple[float, float], metric: str = "rms_z1_late"):
    """The figure of :func:`plot_margins` (a matplotlib Figure; the caller closes it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm

    variants = list(dict.fromkeys(cells["variant"]))
    scales = np.array(sorted(cells["tau_scale"].unique()))
    limits = np.array(sorted(cells["u_limit"].unique()))

    def edges(centres):  # geometric midpoints; one value: a decade around it
        if len(centres) == 1:
            return np.array([centres[0] / 1.5, centres[0] * 1.5])
        mids = np.sqrt(centres[:-1] * centres[1:])
        return np.concatenate([[centres[0] ** 2 / mids[0]], mids, [centres[-1] ** 2 / mids[-1]]])

    fig, axes = plt.subplots(len(variants), 2, figsize=(10, 3.6 * len(variants)), squeeze=False)
    span = colour_range(cells[f"median_{metric}"].to_numpy(dtype=float))
    norm = LogNorm(vmin=span[0], vmax=span[1]) if span else None
    for i, variant in enumerate(variants):
        part = cells[cells["variant"] == variant].set_index(["tau_scale", "u_limit"])
        fail = np.array([[part.loc[(s, u), "failure_rate"] for u in limits] for s in scales])
        med = round_significant([[part.loc[(s, u), f"median_{metric}"] for u in limits] for s in scales])
        panels = ((fail, "failure rate", dict(vmin=0.0, vmax=1.0, cmap="Reds")),
                  (np.ma.masked_invalid(med), f"median {metric} (bounded plants)", dict(norm=norm, cmap="viridis")))
        for j, (values, title, style) in enumerate(panels):
            ax = axes[i, j]
            mesh = ax.pcolormesh(edges(limits), edges(scales), values, shading="flat", **style)
            ax.set_xscale("log")
            ax.set_yscale("log")
            _grid_ticks(ax, "x", limits)
            _grid_ticks(ax, "y", scales)
            ax.plot([operating_point[1]], [operating_point[0]], marker="*", color="white", markersize=16,
                    markeredgecolor="black", label="paper's operating point")
            for a, s in enumerate(scales):
                for b, u in enumerate(limits):
                    v = values[a, b]
                    missing = np.ma.is_masked(v) or not np.isfinite(v)
                    text = "n/a" if missing else (f"{100 * v:.0f}%" if j == 0 else f"{v:.{MEDIAN_DIGITS}g}")
                    shade = (v if j == 0 else norm(v)) if not missing and (j == 0 or norm is not None) else 0.0
                    dark = shade > 0.6 if j == 0 else shade < 0.5  # Reds are dark high, viridis dark low
                    ax.text(u, s * 0.8, text, ha="center", va="center", fontsize=7,
                            color="white" if dark else "black")
            ax.set_xlabel("actuator limit |u| <= u" if j == 0 else "actuator limit")
            ax.set_ylabel("delay scale (tau / population tau)")
            ax.set_title(f"{example}, {variant}: {title}", fontsize=9)
            fig.colorbar(mesh, ax=ax)
            if i == 0 and j == 0:
                ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    return fig


def plot_margins(cells, path: Path, *, example: str, operating_point: tuple[float, float],
                 metric: str = "rms_z1_late") -> Path:
    """Heatmaps of the failure rate and of the median ``metric`` (bounded plants), one row a variant,
    log axes with the grid's values as ticks, the paper's operating point marked with a star; the medians are
    coloured as the table rounds them, on a scale of at least :data:`COLOUR_STEPS` table digits
    (:func:`colour_range`)."""
    import matplotlib.pyplot as plt

    fig = margins_figure(cells, example=example, operating_point=operating_point, metric=metric)
    path = Path(path)
    with atomic_target(path) as tmp:  # a temporary name, then renamed: never a partial PNG
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def write_margins(plan: MarginPlan, frame, *, figures: bool = True) -> list[tuple[Path, str]]:
    """Write per_plant.csv, cells.csv, margins.md (a grid a variant) and margins.png; [(path, description)]."""
    from ._accuracy import with_accuracy
    from ._table_text import method_reference, units_line

    out = plan.out_dir
    out.mkdir(parents=True, exist_ok=True)
    cells = summarize_cells(frame)
    with atomic_target(out / "per_plant.csv") as tmp:
        frame.to_csv(tmp, index=False, float_format="%.17g")
    with atomic_target(out / "cells.csv") as tmp:
        cells.to_csv(tmp, index=False, float_format="%.17g")
    point = (1.0, plan.nominal_limits[1])
    limit_text = "u in [-u, u]" if plan.symmetric else f"u in [{plan.nominal_limits[0]:g}, u]"
    caption = with_accuracy(
        f"{plan.example}: margin map, {plan.n_plants} plants a cell (seed {plan.seed}; plant 0 nominal), T = "
        f"{plan.run.t_end:g}, rms_z1_late over [{0.75 * plan.run.t_end:g}, {plan.run.t_end:g}]; delay tau_b -> s "
        f"tau_b, actuator {limit_text}; entry: failure rate [Wilson 95 %] · median rms_z1_late among bounded "
        f"(n bounded); the paper's operating point is s = 1, u = {point[1]:g}", plan.step)
    lines = [f"# Margin map: {plan.example}", "", caption, "",
             units_line(plan.example, ("rms_z1_late",), out) + " The variants: " + method_reference("variants", out)
             + ".", ""]
    for variant in plan.variants:
        table = margin_table(cells, variant)
        lines += [f"## {variant}", "", table.to_markdown(index=False), ""]
    write_text_atomic(out / "margins.md", "\n".join(lines))
    written = [(out / "margins.md", f"{plan.example}: margin map (failure rate with Wilson 95 % intervals and median "
                                    "rms_z1_late a cell, a table a variant)"),
               (out / "cells.csv", f"{plan.example}: margin map, one row a (variant, cell)"),
               (out / "per_plant.csv", f"{plan.example}: margin map, every plant of every cell (long format)")]
    if figures:
        figure = plot_margins(cells, out / "margins.png", example=plan.example, operating_point=point)
        written.insert(1, (figure, f"{plan.example}: heatmaps of failure rate and median rms_z1_late over "
                                   "(delay scale x actuator limit), the paper's operating point starred"))
    return written
