"""What the studies write reads on its own: numbers, row labels, units, the margins heatmap, check.md.

* mean ± std: one decimal place and one exponent for both, 4 significant digits on the larger (hand-made values,
  and a property: the text parses back to the values within half a unit of its last place);
* the ablation summary names its row labels under the table (every label printed in the ``row`` column, the
  extensions' g and g2 included) and the units of its metrics, linking docs/method.md;
* the margins heatmap colours the medians as the table rounds them, on a scale of at least ten table digits
  (nearly equal cells get one colour), and its x tick labels do not overlap;
* ``torch-adaptive check --out DIR`` writes check.md with the verdicts the printed report gives.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from torch_adaptive.cli import main
from torch_adaptive.studies._margins import colour_range, margins_figure, parse_axis, round_significant
from torch_adaptive.studies._table_text import (
    mean_std_text,
    method_reference,
    number_text,
    row_legend,
    table_labels,
    units_line,
)

# --- mean ± std ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mean, std, text", [
    (591.7, 300.0, "591.7 ± 300.0"),  # was "591.7 ± 3e+02"
    (591.7, 3e2 + 0.04, "591.7 ± 300.0"),
    (0.001234, 0.000056, "0.001234 ± 0.000056"),
    (12.5, 0.0, "12.50 ± 0.00"),  # a zero std keeps the resolution
    (0.3086, 0.0123, "0.3086 ± 0.0123"),
    (1800.4, 110.2, "1800 ± 110"),
    (14870.0, 11000.0, "(1.487 ± 1.100)e+04"),  # outside [1e-4, 1e4): one shared power of ten
    (2.5e-6, 1.25e-5, "(0.250 ± 1.250)e-05"),  # the larger value (the std) sets the exponent
    (9999.7, 1.0, "(1.000 ± 0.000)e+04"),  # rounds up into the next decade
    (-1e-5, 1.0, "0.000 ± 1.000"),  # no "-0.000"
    (0.0, 0.0, "0 ± 0"),
    (0.0, 5e-324, "(0.000 ± 4.941)e-324"),  # a subnormal std: exact scaling, no overflow
    (591.7, math.nan, "591.7"),  # one value: no std
    (math.inf, math.nan, "inf"),
])
def test_mean_std_by_hand(mean, std, text):
    assert mean_std_text(mean, std) == text


_PLAIN = re.compile(r"^(-?\d+(?:\.(\d+))?) ± (\d+(?:\.(\d+))?)$")
_EXP = re.compile(r"^\((-?\d+\.(\d+)) ± (\d+\.(\d+))\)e([+-]\d+)$")


@given(st.floats(-1e7, 1e7, allow_nan=False), st.floats(0, 1e7, allow_nan=False))
def test_mean_std_parses_back_at_one_place(mean, std):
    text = mean_std_text(mean, std)
    assume((mean == 0 or abs(mean) > 1e-290) and (std == 0 or std > 1e-290))  # 10.0 ** e below is a float
    if mean == 0 and std == 0:
        assert text == "0 ± 0"
        return
    plain, exp = _PLAIN.match(text), _EXP.match(text)
    assert plain or exp, text
    groups = (plain or exp).groups()
    power = 10.0 ** int(groups[4]) if exp else 1.0
    assert len(groups[1] or "") == len(groups[3] or ""), text  # the same decimal place
    unit = 10.0 ** -len(groups[1] or "") * power  # one unit in the last shown place
    assert abs(float(groups[0]) * power - mean) <= 0.5 * unit * (1 + 1e-9) + 1e-300, text
    assert abs(float(groups[2]) * power - std) <= 0.5 * unit * (1 + 1e-9) + 1e-300, text
    larger = max(abs(mean), std)
    assert 10.0 ** 3 * unit * 0.95 <= larger * 1.0000001 <= 10.0 ** 4 * unit, text  # 4 significant digits
    assert ("e" in text) == (not 1e-4 <= 10.0 ** math.floor(math.log10(float(f"{larger:.3e}"))) < 1e4), text


def test_number_text_is_four_digits():
    assert number_text(0.123456) == "0.1235" and number_text(17.6949) == "17.69"
    assert number_text(math.nan) == "-" and number_text(math.inf) == "inf"


# --- row labels and units ---------------------------------------------------------------------------------


def test_every_registered_design_has_a_label_and_a_note():
    from torch_adaptive.design._variants import DESIGNS

    labels = table_labels()
    assert set(labels) == set(DESIGNS)
    assert labels["delay_robust"] == "g" and labels["delay_robust_hold"] == "g2"
    legend = row_legend(DESIGNS)
    for name, label in labels.items():
        assert f"{label} = {name} (" in legend, name
    assert "no label: mine" in row_legend(["proposed", "mine"])


def test_units_follow_the_method_page():
    """Units as docs/method.md#metrics states them (Example 2 in mol/L and min, Example 1 dimensionless)."""
    two = units_line("example2", ("rms_z1", "tv_u", "int_u2", "frac_sat"))
    assert "rms_z1, tv_u in mol/L" in two and "int_u2 in (mol/L)^2 min" in two and "frac_sat: fraction" in two
    one = units_line("example1", ("rms_z1", "int_u2"))
    assert "rms_z1: dimensionless" in one and "int_u2 in s" in one
    assert "those of chain3's output y" in units_line("chain3", ("rms_z1",))


def test_method_reference_links_only_inside_the_repository(tmp_path):
    from torch_adaptive.studies._table_text import repository_root

    inside = repository_root() / "reports" / "ablation" / "example2"
    assert method_reference("variants", inside) == "[docs/method.md#variants](../../../docs/method.md#variants)"
    assert method_reference("variants", tmp_path) == "docs/method.md#variants"  # no link out of the tree


def test_ablation_summary_explains_its_labels_and_units(tmp_path):
    """write_ablation on a hand-made per-plant table: every label of the row column is explained under it."""
    from torch_adaptive.studies._ablation import plan_ablation, write_ablation

    variants = ["proposed", "no_lambda", "delay_robust"]
    plan = plan_ablation("example1", tmp_path / "ablation", variants=variants, n_plants=3, seed=0)
    frame = pd.DataFrame([dict(variant=v, plant=p, bounded=True, t_div=math.nan, rms_z1=[291.7, 591.7, 891.7][p],
                               rms_z1_late=0.1, max_z1=0.2, tv_u=17.0, int_u2=1e5 * (p + 1), frac_sat=0.5,
                               peak_obs_err=2.4) for v in variants for p in range(3)])
    write_ablation(plan, frame, figures=False)
    text = (tmp_path / "ablation" / "summary.md").read_text()
    rows = [line.split("|")[1:3] for line in text.splitlines() if line.startswith("| ") and "variant" not in line]
    assert [(label.strip(), name.strip()) for label, name in rows] == [("a", "proposed"), ("e2", "no_lambda"),
                                                                       ("g", "delay_robust")]
    for label, name in rows:
        assert f"{label.strip()} = {name.strip()} (" in text
    assert "591.7 ± 300.0 (n = 3)" in text and "(2.000 ± 1.000)e+05 (n = 3)" in text
    assert "Row labels (docs/method.md#variants)" in text and "Units of example1 (docs/method.md#metrics" in text
    assert "row: the design's label, explained under the table" in text
    tex = (tmp_path / "ablation" / "summary.tex").read_text()
    assert r"591.7 $\pm$ 300.0" in tex and "Row labels" in tex


# --- the margins heatmap ----------------------------------------------------------------------------------


def test_round_significant_by_hand():
    assert list(round_significant([0.13074, 0.13149, 12.345, 0.0, math.nan])[:4]) == [0.131, 0.131, 12.3, 0.0]


def test_colour_range_for_nearly_equal_cells():
    """The issue's case: medians 0.1307 .. 0.1318 (the table prints 0.131 / 0.132): the scale spans at least
    ten units of 0.001 around them, not 0.1307 .. 0.1318."""
    lo, hi = colour_range([0.1307, 0.1311, 0.1318, math.nan])
    assert (lo, hi) == pytest.approx((0.131 + 0.132) / 2 + np.array([-0.005, 0.005]))
    assert colour_range([0.1307, 0.1309]) == pytest.approx((0.126, 0.136))  # equal in the table: one colour
    assert colour_range([0.01, 10.0]) == pytest.approx((0.01, 10.0))  # a wide range is left alone
    assert colour_range([math.nan, -1.0]) is None


def _cells(medians, limits, scales=(1.0,)):
    rows = [dict(variant="proposed", tau_scale=s, u_limit=u, failure_rate=0.0, failure_lo=0.0, failure_hi=0.2,
                 median_rms_z1_late=medians[(i * len(limits) + j) % len(medians)], n_bounded=16,
                 nominal_rms_z1_late=0.13) for i, s in enumerate(scales) for j, u in enumerate(limits)]
    return pd.DataFrame(rows)


def test_margins_figure_colours_equal_cells_alike_and_ticks_do_not_overlap():
    import matplotlib.pyplot as plt

    limits = parse_axis("10:80:8", "--u-max")  # eight close values on a log axis: the overlapping case
    cells = _cells([0.1307, 0.1311, 0.1318, 0.1309], limits, scales=(0.5, 1.0))
    fig = margins_figure(cells, example="example2", operating_point=(1.0, 20.0))
    try:
        heat = fig.axes[0].figure.axes
        median_ax = [ax for ax in heat if "median" in ax.get_title()][0]
        mesh = median_ax.collections[0]
        assert (mesh.norm.vmin, mesh.norm.vmax) == pytest.approx((0.1265, 0.1365))
        colours = mesh.get_array().compressed()
        assert sorted(set(np.round(colours, 12))) == [0.131, 0.132]  # the table's values, nothing finer
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        for ax in heat:
            if not ax.get_title():
                continue  # a colour bar
            low, high = ax.get_xlim()
            shown = [label for label in ax.get_xticklabels(minor=True) + ax.get_xticklabels()
                     if label.get_visible() and label.get_text() and low <= label.get_position()[0] <= high]
            boxes = [label.get_window_extent(renderer) for label in shown]  # the log axis' minor labels too
            assert len(boxes) >= 2
            for a in range(len(boxes)):
                for b in range(a + 1, len(boxes)):
                    assert not boxes[a].overlaps(boxes[b]), (ax.get_title(), a, b)
            assert [label.get_text() for label in ax.get_xticklabels()][:2] == ["10", "13.5"]
    finally:
        plt.close(fig)


# --- check --out ------------------------------------------------------------------------------------------


def test_check_out_writes_markdown(tmp_path, capsys):
    out = tmp_path / "check"
    assert main(["check", "example2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    text = (out / "check.md").read_text()
    assert text.startswith("# Design checks: example2")
    # the verdicts as printed: step 1 PASS, step 2 FAIL ((76) infeasible for u_m = 20), step 4 FAIL
    assert "Summary: step 1 PASS, step 2 FAIL, step 4 FAIL" in printed
    assert "| 1 | observer polynomial s^2 + 12 s + 19.5" in text and "| PASS |" in text
    assert "| 2 | inequality (76) has P = P^T > 0 | FAIL |" in text
    assert "| 4 | guideline inequalities: 1 of 4 violated | FAIL |" in text
    assert "| sigma/gamma_H >= (1/2 + 2 u_m) r_H | 453.3 |" in re.sub(r" +", " ", text)
    assert "dt*\\|p\\|" in text  # a '|' inside a cell is escaped


def test_check_out_refuses_a_file_before_any_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["check", "example2", "--out", str(blocker)]) == 2
    captured = capsys.readouterr()
    assert "--out" in captured.err and "not a folder" in captured.err
    assert "Design checks" not in captured.out  # refused before the checks ran


def test_margin_table_headers_have_four_digits():
    from torch_adaptive.studies._margins import margin_table

    limits = parse_axis("10:80:8", "--u-max")  # 13.459, 18.1145, ...
    table = margin_table(_cells([0.1307], limits, scales=(0.5, 1.41421)), "proposed")
    assert list(table.columns)[:4] == ["tau scale", "u ≤ 10", "u ≤ 13.46", "u ≤ 18.11"]
    assert list(table["tau scale"]) == ["0.5", "1.414"]
    assert table.iloc[0, 1].endswith("· 0.131 (n = 16)")  # the median at the table's 3 digits


def test_tuned_comparison_states_its_units(tmp_path):
    from types import SimpleNamespace

    from torch_adaptive.studies._reproduce import write_comparison

    n = 4
    ranked = {name: pd.DataFrame({"candidate": np.arange(n), "bounded": [True] * n, "rms_z1": [0.1, 0.2, 0.3, 0.4],
                                  "tv_u": tv, "n_sign_N": [1.0] * n, "peak_zeta": [2.0] * n, "frac_sat": [0.1] * n,
                                  "n_sign_N2": [np.nan] * n, "peak_zeta2": [np.nan] * n})
              for name, tv in (("proposed", [1.0] * n), ("multi_nussbaum", [5.0] * n))}
    plan = SimpleNamespace(candidates=[None] * n, seed=0, step=None,
                           run=SimpleNamespace(transient=10.0, t_end=40.0, dt=0.04))
    write_comparison("example2", ranked, {"proposed": plan}, tmp_path)
    text = (tmp_path / "comparison.md").read_text()
    assert "\nUnits of example2 (docs/method.md#metrics; time in min): rms_z1, tv_u in mol/L" in text


def test_the_table_helpers_do_not_import_torch():
    """studies._summary (and the number rules it uses) stays importable without torch, as before."""
    import subprocess
    import sys

    code = ("import sys; import torch_adaptive.studies._summary, torch_adaptive.studies._table_text; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
