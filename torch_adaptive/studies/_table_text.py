"""How numbers, row labels and units read in the tables the studies write (docs/method.md#metrics).

* Numbers: 4 significant digits (:func:`number_text`, ``%.4g``).
* Mean ± std (:func:`mean_std_text`), one rule everywhere: both at the same decimal place, set so that the larger
  of |mean| and std has 4 significant digits, and under one exponent: plain decimals while that larger value
  lies in [1e-4, 1e4) (where ``%.4g`` prints no exponent either), else ``(m ± s)e+XX`` with one shared power of
  ten; trailing zeros stay (they state the resolution). So 591.7 ± 300 reads "591.7 ± 300.0",
  0.001234 ± 0.000056 reads "0.001234 ± 0.000056", 12.5 ± 0 reads "12.50 ± 0.00" and 14870 ± 11000 reads
  "(1.487 ± 1.100)e+04".
* Row labels: :func:`table_labels` (the variants' letters of docs/method.md#variants, the extensions' g, g2), and
  :func:`row_legend`, the line under a table that says what each label in it is.
* Units: :func:`units_line`, per example, the unit of every metric a table shows (docs/method.md#metrics).
* Links: :func:`method_reference` points at docs/method.md from wherever a table is written: a relative
  Markdown link when the folder lies inside this repository, the plain path otherwise (a link out of the
  folder's tree would not resolve).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from decimal import Decimal
from pathlib import Path

DIGITS = 4  # significant digits of every number in a table
PLAIN_RANGE = (1e-4, 1e4)  # magnitudes printed without an exponent, as %.4g does



def table_labels() -> dict[str, str]:
    """Every registered design's row label: the ablation letters (docs/method.md#variants) and the extensions'
    g, g2 (imported here, not at module level: the table helpers stay free of torch)."""
    from ..design._variants import EXTENSION_LABELS, ROW_LABELS

    return {**ROW_LABELS, **EXTENSION_LABELS}


#: What each labelled design is, in one phrase (docs/method.md#variants has the equations).
VARIANT_NOTES = {
    "proposed": "the controller of the method, unchanged",
    "no_dsc": "no DSC filter (exact derivatives of the virtual controls)",
    "multi_nussbaum": "comparator: state feedback, one Nussbaum gain per unknown coefficient, no observer",
    "nussbaum_last_step": "a second Nussbaum gain replaces the regularised inverse of (71)",
    "no_delay_comp": "no delay compensator (no Hhat I, no W_S)",
    "no_sat_comp": "no saturation feedback Hhat (u - v) in (63)",
    "no_lambda": "no auxiliary system, lambda = 0",
    "N_z2sin": "N(zeta) = zeta^2 sin(zeta)",
    "N_expcos": "N(zeta) = exp(zeta^2/2) cos(pi zeta/2)",
    "no_sigma": "no sigma-modification (sigma = 0)",
    "cross_z1sq": "cross term z_1^2 z_2 instead of z_1",
    "exact_hdot": "the W_H^T Sdot_H I term computed exactly instead of by W_S",
    "CH_hatI": "C_H = F_n + k_n e_1 + Hhat I, the literal (91)",
    "delay_robust": "the delay-robust step 1 of docs/delay_robust_design.md",
    "delay_robust_hold": "delay_robust with zeta held while saturated",
}

#: (unit of y, unit of u, unit of t) of the built-in examples; "" is dimensionless (docs/method.md#metrics).
EXAMPLE_UNITS = {"example1": ("", "", "s"), "example2": ("mol/L", "mol/L", "min")}
NON_PHYSICAL = ("count", "dimensionless", "fraction of the grid points")


def number_text(value, digits: int = DIGITS) -> str:
    """One number at ``digits`` significant digits (``%g``); "-" for NaN or None, "inf" / "-inf"."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def _exponent(value: float, digits: int) -> int:
    """The decimal exponent of ``value`` (> 0) once rounded to ``digits`` significant digits (9999.7 at 4
    digits: 4, since it rounds up to 1.000e+04)."""
    return int(f"{value:.{digits - 1}e}".partition("e")[2])


def mean_std_text(mean: float, std: float, digits: int = DIGITS) -> str:
    """``mean ± std`` with one decimal place and one exponent for both (the module's rule).

    A NaN or infinite ``std`` (one value; an infinite mean) leaves the mean alone, at ``digits`` digits.
    """
    if not (math.isfinite(mean) and math.isfinite(std)):
        return number_text(mean, digits)
    scale = max(abs(mean), abs(std))
    if scale == 0.0:
        return "0 ± 0"
    exponent = _exponent(scale, digits)
    if PLAIN_RANGE[0] <= 10.0 ** exponent < PLAIN_RANGE[1]:
        mean_text, std_text = _same_place(mean, std, max(digits - 1 - exponent, 0))
        return f"{mean_text} ± {std_text}"
    mean_text, std_text = _same_place(Decimal(mean).scaleb(-exponent), Decimal(std).scaleb(-exponent), digits - 1)
    return f"({mean_text} ± {std_text})e{exponent:+03d}"  # Decimal: exact scaling, also for subnormal floats


def _same_place(mean, std, decimals: int) -> tuple[str, str]:
    """Both at ``decimals`` decimals (trailing zeros kept: they state the resolution)."""
    mean_text, std_text = f"{mean:.{decimals}f}", f"{std:.{decimals}f}"
    if float(mean_text) == 0.0:
        mean_text = mean_text.lstrip("-")  # -0.000: a negative mean below the shown resolution
    return mean_text, std_text


def repository_root() -> Path:
    """The folder above the installed package (the repository, for a source or editable install)."""
    return Path(__file__).resolve().parents[2]


def method_reference(anchor: str, folder: str | os.PathLike | None = None) -> str:
    """docs/method.md at ``#anchor``, as seen from a file in ``folder``: a relative Markdown link when both lie
    in this repository, otherwise the path as plain text."""
    target = repository_root() / "docs" / "method.md"
    text = f"docs/method.md#{anchor}"
    if folder is None or not target.exists():
        return text
    folder = Path(folder).resolve()
    if not folder.is_relative_to(repository_root()):
        return text
    return f"[{text}]({Path(os.path.relpath(target, folder)).as_posix()}#{anchor})"


def row_legend(designs: Iterable[str], folder=None, labels: dict | None = None) -> str:
    """The line under a table that explains its row labels: ``a = proposed (...)``, in the table's order."""
    labels = table_labels() if labels is None else labels
    entries, unlabelled = [], []
    for design in dict.fromkeys(str(d) for d in designs):
        label = labels.get(design)
        if label:
            note = VARIANT_NOTES.get(design)
            entries.append(f"{label} = {design}" + (f" ({note})" if note else ""))
        else:
            unlabelled.append(design)
    text = f"Row labels ({method_reference('variants', folder)}): " + ("; ".join(entries) or "none")
    if unlabelled:
        text += f"; no label: {', '.join(unlabelled)} (a design outside the registry)"
    return text + "."


def metric_units(example) -> dict[str, str] | None:
    """The unit of each metric of ``example`` (docs/method.md#metrics), None for an example without declared
    units (a user's or the chain benchmark)."""
    name = str(getattr(example, "name", example))  # a name or an ExampleSpec
    if name not in EXAMPLE_UNITS:
        return None
    y, u, t = EXAMPLE_UNITS[name]

    def product(*factors: str) -> str:
        return " ".join(f for f in factors if f) or "dimensionless"

    y_unit = y or "dimensionless"
    u_unit = u or "dimensionless"
    return {
        "t_div": t, "rms_z1": y_unit, "rms_z1_late": y_unit, "max_z1": y_unit, "z1_final": y_unit,
        "tv_u": u_unit, "peak_v": u_unit, "peak_lam": u_unit,
        "int_abs_u": product(u, t), "int_u2": product(f"({u})^2" if u else "", t),
        "peak_obs_err": y_unit, "rms_obs_err_tr": y_unit,  # both examples: every state in the unit of y
        "frac_sat": "fraction of the grid points", "n_sign_N": "count", "n_sign_N2": "count",
        "peak_zeta": "dimensionless", "peak_zeta2": "dimensionless",
        "iae_z1": product(y, t), "ise_z1": product(f"({y})^2" if y else "", t),
        "itae_z1": product(y, f"{t}^2"),
    }


def units_line(example, metrics: Sequence[str], folder=None) -> str:
    """``Units of example2 (docs/method.md#metrics): rms_z1, max_z1 mol/L; ...``: one line per table."""
    reference = method_reference("metrics", folder)
    example = str(getattr(example, "name", example))
    units = metric_units(example)
    if units is None:
        return (f"Units ({reference}): those of {example}'s output y (the z_1 metrics), input u (tv_u, peak_v) "
                "and time (t_div; the integrals multiply by it); frac_sat is a fraction of the grid points.")
    groups: dict[str, list[str]] = {}
    for metric in metrics:
        if metric in units:
            groups.setdefault(units[metric], []).append(metric)
    parts = [f"{', '.join(names)} in {unit}" if unit not in NON_PHYSICAL else f"{', '.join(names)}: {unit}"
             for unit, names in groups.items()]
    time_unit = EXAMPLE_UNITS[example][2]
    return f"Units of {example} ({reference}; time in {time_unit}): " + "; ".join(parts) + "."


def table_notes(example, designs: Iterable[str], metrics: Sequence[str], folder=None) -> tuple[str, str]:
    """The two lines under a table a design a row: its row labels (:func:`row_legend`) and its metrics' units
    (:func:`units_line`)."""
    return row_legend(designs, folder), units_line(example, metrics, folder)
