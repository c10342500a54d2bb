"""Verdicts on the paper's claims (torch_adaptive.studies._verdicts): synthetic study files, numbers checked by hand."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from torch_adaptive.studies._summary import tuned_comparison
from torch_adaptive.studies._verdicts import SECTION, comparison_stats, search_seeds, verdict_lines, write_verdicts

Z = 1.959963984540054


def _wilson(k, n):
    p = k / n
    centre = (p + Z * Z / (2 * n)) / (1 + Z * Z / n)
    half = Z * math.sqrt(p * (1 - p) / n + Z * Z / (4 * n * n)) / (1 + Z * Z / n)
    return centre - half, centre + half


def _ranked(n, tv, rms):
    return pd.DataFrame({"candidate": np.arange(n), "bounded": [True] * n, "rms_z1": rms, "tv_u": tv,
                         "n_sign_N": [1.0] * n, "peak_zeta": [2.0] * n, "frac_sat": [0.1] * n,
                         "n_sign_N2": [np.nan] * n, "peak_zeta2": [np.nan] * n})


def _write_comparison(folder, lower_tv: int, n: int = 20):
    """proposed has the lower TV in ``lower_tv`` of n pairs and the lower rms in none."""
    folder.mkdir(parents=True, exist_ok=True)
    tv_a = np.where(np.arange(n) < lower_tv, 1.0, 10.0)
    ranked = {"proposed": _ranked(n, tv_a, np.full(n, 0.2)), "multi_nussbaum": _ranked(n, np.full(n, 5.0),
                                                                                         np.full(n, 0.1))}
    numeric, _ = tuned_comparison(ranked)
    numeric.to_csv(folder / "comparison.csv", index=False)


def _out(tmp_path, shares=(18, 17)):
    out = tmp_path / "reports"
    out.mkdir(parents=True)
    (out / "reproduction.md").write_text("# Reproduction report\n\nbody\n")
    _write_comparison(out / "tuning" / "example2", shares[0])
    _write_comparison(out / "tuning" / "example2" / "seed_1", shares[1])
    return out


def test_comparison_numbers_are_read_back(tmp_path):
    out = _out(tmp_path)
    stats = comparison_stats(out / "tuning" / "example2" / "comparison.csv")
    entry = stats[("proposed has the lower TV (share of pairs)", "multi_nussbaum")]
    assert entry["value"] == 18 / 20 and entry["n"] == 20
    assert (entry["lo"], entry["hi"]) == pytest.approx(_wilson(18, 20))
    assert sorted(search_seeds(out / "tuning" / "example2")) == [0, 1]


def test_verdict_on_total_variation_and_its_intervals(tmp_path):
    out = _out(tmp_path)
    text = "\n".join(verdict_lines(out))
    assert "**Verdict: supported on total variation.** In all 2 searches" in text
    lo, hi = _wilson(18, 20)
    assert f"90 % (18/20; 95 % [{100 * lo:.0f}, {100 * hi:.0f}])" in text  # by hand: [69.9, 97.2]
    assert "| example2 | 1 | 20 | 85 % (17/20" in text
    assert "the comparator has the lower rms z_1 in 100-100 % of the pairs" in text  # proposed never lower
    assert "run with 2 seed(s) (0, 1)" in text


def test_mixed_verdict_when_a_search_disagrees(tmp_path):
    out = _out(tmp_path, shares=(18, 8))
    text = "\n".join(verdict_lines(out))
    assert "**Verdict: mixed.** The proposed design has the lower TV in most pairs in 1 of 2 searches, not in " \
           "example2 seed 1" in text
    out2 = _out(tmp_path / "b", shares=(18, 12))  # 60 %: the interval [38.7, 78.1] reaches 50 %
    assert "not significantly in every search" in "\n".join(verdict_lines(out2))


def test_missing_studies_are_said_not_invented(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    (out / "reproduction.md").write_text("# r\n")
    text = "\n".join(verdict_lines(out))
    assert "Not measured in this run" in text and "The margin map: not measured in this run" in text
    assert "### Design step 2, inequality (76)" in text and "(30, 50)" in text  # computed, needs no study


def test_write_verdicts_replaces_its_section(tmp_path):
    out = _out(tmp_path)
    write_verdicts(out)
    first = (out / "reproduction.md").read_text()
    write_verdicts(out)
    second = (out / "reproduction.md").read_text()
    assert first == second and second.count(SECTION) == 1 and second.startswith("# Reproduction report\n\nbody\n")
