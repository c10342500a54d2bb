"""Summary statistics of the studies (torch_adaptive.studies._summary) against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from torch_adaptive.studies._summary import (
    cvar_worst,
    format_summary,
    summarize_population,
    tuned_comparison,
    write_tables,
)
from torch_adaptive.studies._sweep import read_csv_exact


def _table():
    """Variant A: 5 plants, plant 4 diverged; B: 20 bounded; C: all diverged; D: one bounded, NaN metric."""
    rows = []
    a_rms = [0.1, 0.2, 0.3, 0.6, 9.0]  # the diverged plant's 9.0 must be ignored
    a_tv = [10.0, 20.0, 30.0, 40.0, 1e9]
    for i, (r, tv) in enumerate(zip(a_rms, a_tv)):
        rows.append(dict(variant="A", plant=i, bounded=i != 4, rms_z1=r, tv_u=tv))
    for i in range(20):
        rows.append(dict(variant="B", plant=i, bounded=True, rms_z1=float(i + 1), tv_u=1.0))
    for i in range(3):
        rows.append(dict(variant="C", plant=i, bounded=False, rms_z1=math.nan, tv_u=5.0))
    rows.append(dict(variant="D", plant=0, bounded=True, rms_z1=0.5, tv_u=math.nan))
    return pd.DataFrame(rows)


def test_mean_std_failure_rate_cvar_by_hand():
    s = summarize_population(_table(), metrics=("rms_z1", "tv_u")).set_index("variant")
    a = s.loc["A"]
    assert a["plants"] == 5 and a["bounded"] == 4
    assert a["failure_rate"] == pytest.approx(0.2)
    assert a["rms_z1_mean"] == pytest.approx(0.3)  # (0.1 + 0.2 + 0.3 + 0.6) / 4
    # sample std (ddof = 1): deviations -0.2, -0.1, 0, 0.3 -> sum of squares 0.14, / 3
    assert a["rms_z1_std"] == pytest.approx(math.sqrt(0.14 / 3))
    assert a["tv_u_mean"] == pytest.approx(25.0)
    assert a["tv_u_std"] == pytest.approx(math.sqrt(500 / 3))
    # CVaR over all 5 plants, the diverged one counted as +inf: ceil(0.1 * 5) = 1 worst value = inf (spec §9)
    assert math.isinf(a["rms_z1_cvar10"]) and a["rms_z1_cvar10_n"] == 5
    assert a["rms_z1_n"] == 4  # the survivor statistics name their count
    b = s.loc["B"]
    assert b["failure_rate"] == 0.0
    assert b["rms_z1_mean"] == pytest.approx(10.5)
    assert b["rms_z1_cvar10"] == pytest.approx(19.5)  # ceil(0.1 * 20) = 2 worst: 19, 20
    assert b["tv_u_std"] == 0.0
    c = s.loc["C"]
    assert c["failure_rate"] == 1.0 and c["bounded"] == 0
    assert math.isnan(c["rms_z1_mean"]) and math.isnan(c["rms_z1_std"]) and c["rms_z1_n"] == 0
    assert math.isinf(c["rms_z1_cvar10"])  # every plant diverged: the risk is +inf, not "no value"
    assert math.isnan(c["tv_u_mean"])  # every plant diverged: no statistic, never 0
    d = s.loc["D"]
    assert d["rms_z1_mean"] == 0.5 and math.isnan(d["rms_z1_std"])  # one value: no sample std
    assert math.isnan(d["tv_u_mean"])  # its only value is NaN
    assert list(s.index) == ["A", "B", "C", "D"]  # order of first appearance


@pytest.mark.parametrize(("values", "expected"), [
    ([3.0], 3.0),
    ([1.0, 2.0, 3.0], 3.0),  # ceil(0.3) = 1
    (list(range(1, 11)), 10.0),  # ceil(1.0) = 1
    (list(range(1, 12)), 10.5),  # ceil(1.1) = 2: 10, 11
    (list(range(1, 31)), 29.0),  # ceil(0.1 * 30) = 3 (0.1 * 30 = 3.0000000000000004 in floats): 28, 29, 30
    ([1.0, math.nan, 2.0], 2.0),  # NaN is ignored
    ([1.0, math.nan, math.inf, 2.0], math.inf),  # +inf (a diverged plant) is a value: the tail holds it
    ([5.0, 5.0, 1.0], 5.0),  # ties
])
def test_cvar_edges(values, expected):
    assert cvar_worst(values) == pytest.approx(expected)


def test_cvar_empty_and_fraction():
    assert math.isnan(cvar_worst([]))
    assert math.isnan(cvar_worst([math.nan]))
    assert cvar_worst([1.0, 2.0, 3.0, 4.0], fraction=0.5) == pytest.approx(3.5)
    assert cvar_worst([1.0, 2.0, 3.0, 4.0], fraction=1.0) == pytest.approx(2.5)
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="fraction"):
            cvar_worst([1.0], fraction=bad)


def test_format_and_write_tables(tmp_path):
    s = summarize_population(_table(), metrics=("rms_z1", "tv_u"))
    display = format_summary(s, metrics=("rms_z1", "tv_u"), labels={"A": "a"})
    row_a = display.iloc[0]
    assert row_a["row"] == "a" and row_a["bounded"] == "4/5"
    assert row_a["failure rate [95 % CI]"] == "20 % [3.6, 62.4]"  # Wilson: k = 1, n = 5
    assert row_a["rms_z1 among bounded"] == "0.3000 ± 0.2160 (n = 4)"  # std sqrt(0.14 / 3) = 0.21602
    assert display.iloc[2]["rms_z1 among bounded"] == "- (n = 0)"  # all diverged
    assert row_a["CVaR10 rms_z1, all plants"] == "inf (1 of 5 failed)"
    paths = write_tables(s, display, tmp_path / "summary", caption="a caption with 10 % and rms_z1")
    assert {p.suffix for p in paths.values()} == {".md", ".csv", ".tex"}
    back = read_csv_exact(paths["csv"])
    assert back["rms_z1_std"].iloc[0] == s["rms_z1_std"].iloc[0]  # full precision in the CSV
    tex = paths["tex"].read_text()
    assert r"rms\_z1" in tex and r"10 \%" in tex and r"$\pm$" in tex
    assert paths["md"].read_text().startswith("a caption")


def _ranked(rms, tv, bounded, n_sign=None):
    n = len(rms)
    return pd.DataFrame(dict(candidate=np.arange(n), bounded=bounded, rms_z1=rms, tv_u=tv,
                             n_sign_N=n_sign if n_sign is not None else np.zeros(n), frac_sat=np.zeros(n)))


def test_tuned_comparison_by_hand():
    a = _ranked([0.05, 0.12, 0.3, math.nan], [30.0, 10.0, 5.0, 1.0], [True, True, True, False])
    b = _ranked([0.08, 0.09, 0.2, 0.5], [300.0, 200.0, 50.0, 10.0], [True, True, True, True])
    numeric, display = tuned_comparison({"proposed": a, "multi_nussbaum": b})
    value = numeric.set_index(["statistic", "design"])["value"]
    assert value[("bounded", "proposed")] == pytest.approx(0.75)
    assert value[("bounded", "multi_nussbaum")] == 1.0
    assert value[("best rms_z1 among bounded", "proposed")] == 0.05
    assert value[("lowest TV among sets with rms_z1 <= 0.1", "proposed")] == 30.0
    assert value[("lowest TV among sets with rms_z1 <= 0.1", "multi_nussbaum")] == 200.0
    assert value[("lowest TV among sets with rms_z1 <= 0.15", "proposed")] == 10.0
    assert value[("median rms_z1 among bounded", "proposed")] == pytest.approx(0.12)
    assert value[("median tv_u among bounded", "multi_nussbaum")] == pytest.approx(125.0)
    # pairs bounded for both: candidates 0, 1, 2; proposed TV lower in all 3, rms lower in 1 (0.05 < 0.08)
    pair = "proposed vs multi_nussbaum"
    assert value[(f"pairs bounded for both ({pair})", "multi_nussbaum")] == 3
    assert value[("proposed has the lower TV (share of pairs)", "multi_nussbaum")] == 1.0
    assert value[("proposed has the lower rms_z1 (share of pairs)", "multi_nussbaum")] == pytest.approx(1 / 3)
    assert value[("median TV ratio multi_nussbaum / proposed", "multi_nussbaum")] == pytest.approx(10.0)
    assert list(display.columns) == ["statistic", "proposed", "multi_nussbaum"]
    none = tuned_comparison({"x": _ranked([0.5], [1.0], [True])}, thresholds=(0.1,))[1]
    assert "none qualifies" in none.set_index("statistic").loc["lowest TV among sets with rms_z1 <= 0.1", "x"]
