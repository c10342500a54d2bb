"""Honest population summaries (spec §8(c), §9; issue 9 item 13 and item 7 for ``ablate``).

* not-applicable metrics are NaN in tables and "n/a" in Markdown / LaTeX, never "0 ± 0";
* CVaR over all plants, a diverged plant counted as +inf;
* every statistic over the bounded plants names its n;
* Wilson 95 % intervals on failure rates and pair shares;
* a population summary names its size and seed; ``ablate --seeds`` shows how much a table moves
  between populations; ``ablate`` checks ``--out`` before any work.

Per-plant tables are small synthetic frames where possible; the CLI tests run Example 2 for a few
hundred steps.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from torch_adaptive.cli import main
from torch_adaptive.studies import _summary as summary
from torch_adaptive.studies._sweep import default_run, read_csv_exact, run_sweep

# Wilson bounds computed by hand from (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z = 1.96;
# 4 decimals, so compared at abs = 5e-5
WILSON_ABS = 5e-5


# ------------------------------------------------------------------------------------------------ Wilson
@pytest.mark.parametrize(("k", "n", "lower", "upper"), [
    (0, 10, 0.0, 0.2775),  # (0 + 0.19207) / 1.38415 = 0.13877, half-width 0.13877
    (5, 10, 0.2366, 0.7634),
    (10, 10, 0.7225, 1.0),
    (1, 5, 0.0362, 0.6245),
    (24, 64, 0.2667, 0.4975),  # the 24 of 64 failures of proposed on Example 1
])
def test_wilson_interval_by_hand(k, n, lower, upper):
    lo, hi = summary.wilson_interval(k, n)
    assert lo == pytest.approx(lower, abs=WILSON_ABS) and hi == pytest.approx(upper, abs=WILSON_ABS)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_edges_and_errors():
    assert summary.wilson_interval(0, 10)[0] == 0.0 and summary.wilson_interval(10, 10)[1] == 1.0  # exact bounds
    assert all(math.isnan(b) for b in summary.wilson_interval(0, 0))  # no trials: no interval
    assert summary.wilson_interval(np.int64(5), 10.0) == summary.wilson_interval(5, 10)
    assert summary.wilson_interval(5, 10, z=1.0)[1] < summary.wilson_interval(5, 10)[1]  # narrower at lower z
    for k, n in ((11, 10), (-1, 10), (1, -1), (0.5, 10), (True, 10), (math.nan, 10)):
        with pytest.raises(ValueError):
            summary.wilson_interval(k, n)
    with pytest.raises(ValueError, match="z"):
        summary.wilson_interval(1, 2, z=0.0)


# ------------------------------------------------------------------------------------------ not applicable
def _per_plant():
    """Three variants, three bounded plants each, with the values today's simulator writes for them:
    multi_nussbaum has observer error and lambda 0 (it has neither), proposed zeta_2 0 (it has none)."""
    rows = []
    for i in range(3):
        rows.append(dict(variant="proposed", plant=i, bounded=True, rms_z1=0.1 * (i + 1), peak_obs_err=2.0 + i,
                         peak_lam=1.0, n_sign_N2=0.0, peak_zeta2=0.0))
        rows.append(dict(variant="multi_nussbaum", plant=i, bounded=True, rms_z1=0.2, peak_obs_err=0.0,
                         peak_lam=0.0, n_sign_N2=3.0 + i, peak_zeta2=5.0))
        rows.append(dict(variant="nussbaum_last_step", plant=i, bounded=True, rms_z1=0.3, peak_obs_err=2.5,
                         peak_lam=2.0, n_sign_N2=1.0, peak_zeta2=2.0 + i))
    return pd.DataFrame(rows)


METRICS = ("rms_z1", "peak_obs_err", "peak_lam", "n_sign_N2", "peak_zeta2")


def test_not_applicable_follows_the_designs():
    assert summary.not_applicable("multi_nussbaum") == {"peak_obs_err", "rms_obs_err_tr", "peak_lam"}
    assert summary.not_applicable("nussbaum_last_step") == frozenset()
    for variant in ("proposed", "no_dsc", "N_expcos", "CH_hatI"):
        assert summary.not_applicable(variant) == {"n_sign_N2", "peak_zeta2"}, variant
    # no_lambda has no lambda system (§8(e2)): peak_lam is not applicable (spec §9), not a 0 that flatters
    assert summary.not_applicable("no_lambda") == {"n_sign_N2", "peak_zeta2", "peak_lam"}
    assert summary.not_applicable("someone_elses_design") == frozenset()


def test_not_applicable_metrics_are_nan_and_read_na(tmp_path):
    frame = _per_plant()
    s = summary.summarize_population(frame, metrics=METRICS).set_index("variant")
    for metric in ("peak_obs_err", "peak_lam"):
        assert math.isnan(s.loc["multi_nussbaum", f"{metric}_mean"]), metric  # was 0 ± 0
        assert math.isnan(s.loc["multi_nussbaum", f"{metric}_std"]) and s.loc["multi_nussbaum", f"{metric}_n"] == 0
    for metric in ("n_sign_N2", "peak_zeta2"):
        assert math.isnan(s.loc["proposed", f"{metric}_mean"]), metric  # was 0
    assert s.loc["multi_nussbaum", "n_sign_N2_mean"] == pytest.approx(4.0)  # applicable: kept
    assert s.loc["nussbaum_last_step", "peak_zeta2_mean"] == pytest.approx(3.0)
    assert s.loc["proposed", "peak_obs_err_mean"] == pytest.approx(3.0)
    assert frame["peak_obs_err"].eq(0.0).sum() == 3  # the input is not modified
    display = summary.format_summary(s.reset_index(), metrics=METRICS)
    cells = display.set_index("variant")
    assert cells.loc["multi_nussbaum", "peak_obs_err among bounded"] == "n/a"
    assert cells.loc["proposed", "n_sign_N2 among bounded"] == "n/a"
    paths = summary.write_tables(s.reset_index(), display, tmp_path / "summary", caption="c")
    md, tex = paths["md"].read_text(), paths["tex"].read_text()
    zero = re.compile(r"(?<![\d.])0(?:\.0+)? ± 0(?:\.0+)?(?![\d.])")  # a zero mean and std, at any resolution
    assert not zero.search(md) and zero.search("| 0.000 ± 0.000 (n = 3) |") and "n/a" in md and "n/a" in tex
    back = read_csv_exact(paths["csv"]).set_index("variant")
    assert math.isnan(back.loc["multi_nussbaum", "peak_obs_err_mean"])  # NaN in the CSV, not 0


def test_mark_not_applicable_per_row_and_for_one_variant():
    marked = summary.mark_not_applicable(_per_plant())
    multi = marked[marked["variant"] == "multi_nussbaum"]
    assert multi["peak_obs_err"].isna().all() and multi["peak_lam"].isna().all()
    assert not multi["n_sign_N2"].isna().any()
    assert marked[marked["variant"] == "proposed"]["peak_zeta2"].isna().all()
    assert not marked[marked["variant"] == "proposed"]["peak_obs_err"].isna().any()
    ranked = pd.DataFrame(dict(candidate=[0, 1], n_sign_N2=[0.0, 0.0], tv_u=[1.0, 2.0]))  # no variant column
    assert summary.mark_not_applicable(ranked, variant="proposed")["n_sign_N2"].isna().all()
    pd.testing.assert_frame_equal(summary.mark_not_applicable(ranked), ranked)  # nothing to go by: unchanged


# ------------------------------------------------------------------------------------ CVaR, n, Wilson
def _failing_population():
    """``survivors``: 2 of 10 plants bounded, both tracking well (the flattering case of issue 9);
    ``robust``: 10 of 10 bounded, worse tracking; ``half``: 5 of 10 bounded."""
    rows = []
    for i in range(10):
        rows.append(dict(variant="survivors", plant=i, bounded=i < 2, rms_z1=0.1 if i < 2 else 0.05))
        rows.append(dict(variant="robust", plant=i, bounded=True, rms_z1=0.3 + 0.01 * i))
        rows.append(dict(variant="half", plant=i, bounded=i < 5, rms_z1=0.2 if i < 5 else math.nan))
    return pd.DataFrame(rows)


def test_cvar_counts_the_diverged_plants_as_inf():
    s = summary.summarize_population(_failing_population(), metrics=("rms_z1",)).set_index("variant")
    assert math.isinf(s.loc["survivors", "rms_z1_cvar10"])  # was 0.1, the best of the three
    assert math.isinf(s.loc["half", "rms_z1_cvar10"])
    assert s.loc["robust", "rms_z1_cvar10"] == pytest.approx(0.39)  # ceil(0.1 * 10) = 1 worst value
    assert (s["rms_z1_cvar10_n"] == 10).all()  # over all plants
    assert s.loc["survivors", "rms_z1_mean"] == pytest.approx(0.1) and s.loc["survivors", "rms_z1_n"] == 2
    display = summary.format_summary(s.reset_index(), metrics=("rms_z1",)).set_index("variant")
    assert display.loc["survivors", "CVaR10 rms_z1, all plants"] == "inf (8 of 10 failed)"
    assert display.loc["robust", "CVaR10 rms_z1, all plants"] == "0.39 (n = 10)"
    assert display.loc["survivors", "rms_z1 among bounded"] == "0.1000 ± 0.0000 (n = 2)"  # a survivor statistic


def test_cvar_with_a_bounded_plant_without_value():
    """A bounded plant whose rms_z1 has no sample (NaN) is left out of the tail; a diverged one is +inf."""
    frame = pd.DataFrame(dict(variant="v", plant=range(3), bounded=[True, True, True], rms_z1=[0.1, math.nan, 0.3]))
    s = summary.summarize_population(frame, metrics=("rms_z1",)).iloc[0]
    assert s["rms_z1_cvar10"] == pytest.approx(0.3) and s["rms_z1_cvar10_n"] == 2


def test_failure_rate_has_a_wilson_interval():
    s = summary.summarize_population(_failing_population(), metrics=("rms_z1",)).set_index("variant")
    assert s.loc["half", "failure_rate"] == 0.5
    assert s.loc["half", "failure_rate_lo"] == pytest.approx(0.2366, abs=WILSON_ABS)
    assert s.loc["half", "failure_rate_hi"] == pytest.approx(0.7634, abs=WILSON_ABS)
    assert s.loc["robust", "failure_rate_lo"] == 0.0
    assert s.loc["robust", "failure_rate_hi"] == pytest.approx(0.2775, abs=WILSON_ABS)
    display = summary.format_summary(s.reset_index(), metrics=("rms_z1",)).set_index("variant")
    assert display.loc["half", "failure rate [95 % CI]"] == "50 % [23.7, 76.3]"
    assert display.loc["robust", "failure rate [95 % CI]"] == "0 % [0.0, 27.8]"
    assert summary.share_text(5, 10) == "50 % [23.7, 76.3] (5/10)"


def test_population_caption_names_size_and_seed():
    text = summary.population_caption("example2", 64, 3, t_end=40.0, dt=0.01, transient=10.0)
    assert "64 plants (seed 3)" in text and "Wilson" in text and "+inf" in text and "among the bounded" in text
    assert "seeds 0, 1, 2" in summary.population_caption("example1", 8, [0, 1, 2], t_end=20, dt=1e-3, transient=5)


# --------------------------------------------------------------------------------------- tuned comparison
def _ranked(rms, tv, bounded, n_sign2):
    n = len(rms)
    return pd.DataFrame(dict(candidate=np.arange(n), bounded=bounded, rms_z1=rms, tv_u=tv, n_sign_N=np.ones(n),
                             n_sign_N2=n_sign2, frac_sat=np.zeros(n)))


def test_tuned_comparison_shares_carry_wilson_intervals_and_na():
    n = 10
    proposed = _ranked(np.linspace(0.05, 0.5, n), np.full(n, 10.0), [True] * n, np.zeros(n))  # old data: N2 = 0
    multi = _ranked(np.linspace(0.5, 0.05, n), np.full(n, 100.0), [True] * n, np.zeros(n))  # N2 = 0 is real here
    numeric, display = summary.tuned_comparison({"proposed": proposed, "multi_nussbaum": multi})
    rows = numeric.set_index(["statistic", "design"])
    tv = rows.loc[("proposed has the lower TV (share of pairs)", "multi_nussbaum")]
    assert tv["value"] == 1.0 and tv["n"] == n
    assert tv["lo"] == pytest.approx(0.7225, abs=WILSON_ABS) and tv["hi"] == 1.0
    rms = rows.loc[("proposed has the lower rms_z1 (share of pairs)", "multi_nussbaum")]
    assert rms["value"] == 0.5
    assert (rms["lo"], rms["hi"]) == pytest.approx((0.2366, 0.7634), abs=WILSON_ABS)
    bounded = rows.loc[("bounded", "proposed")]
    assert bounded["value"] == 1.0 and bounded["lo"] == pytest.approx(0.7225, abs=WILSON_ABS)
    cells = display.set_index("statistic")
    assert cells.loc["proposed has the lower TV (share of pairs)", "multi_nussbaum"] == \
        "100 % [72.2, 100.0] (10/10) of pairs"
    # proposed has no zeta_2: n/a, not a median of 0; multi_nussbaum's 0 sign changes are a value
    assert cells.loc["median n_sign_N2 among bounded", "proposed"] == "n/a"
    assert math.isnan(rows.loc[("median n_sign_N2 among bounded", "proposed"), "value"])
    assert cells.loc["median n_sign_N2 among bounded", "multi_nussbaum"] == "0 (n = 10)"
    best = cells.loc["best rms_z1 among bounded"]
    assert "sign changes of N 1 + 0" in best["multi_nussbaum"] and "+" not in best["proposed"].split("N 1")[1][:3]
    assert best["proposed"].endswith("n = 10")
    assert cells.loc["median rms_z1 among bounded", "proposed"].endswith("(n = 10)")


def test_tuning_ranked_table_marks_na(tmp_path):
    """collect_tuning / write_tuning: zeta_2 of proposed is NaN in ranked.csv, "n/a" in ranked.md."""
    from torch_adaptive.studies._sweep import SweepOutcome
    from torch_adaptive.studies._tuning import collect_tuning, plan_tuning, write_tuning

    plan = plan_tuning("example2", "proposed", 3, tmp_path, run=default_run("example2", t_end=1.0))

    class Outcome(SweepOutcome):
        def frame_of(self, tasks):
            return pd.DataFrame(dict(variant="proposed", candidate=[0, 1, 2], bounded=[True, True, False],
                                     rms_z1=[0.3, 0.2, math.nan], tv_u=[1.0, 2.0, 3.0], n_sign_N=[1.0, 1.0, 0.0],
                                     n_sign_N2=[0.0, 0.0, 0.0], peak_zeta2=[0.0, 0.0, 0.0],
                                     **{p: [1.0, 2.0, 3.0] for p in plan.parameters}))

    ranked = collect_tuning(plan, Outcome())
    assert ranked["n_sign_N2"].isna().all() and ranked["peak_zeta2"].isna().all()
    assert ranked["candidate"].tolist() == [1, 0, 2]
    write_tuning(plan, ranked)
    md = (plan.out_dir / "ranked.md").read_text()
    assert "n/a" in md and "bounded 67 % [20.8, 93.9] (2/3)" in md
    assert "Units of example2 (docs/method.md#metrics; time in min): rms_z1, tv_u in mol/L" in md
    assert read_csv_exact(plan.out_dir / "ranked.csv")["n_sign_N2"].isna().all()


# ----------------------------------------------------------------------------------------------- figures
def test_boxplots_say_na_not_all_diverged(tmp_path, monkeypatch):
    from torch_adaptive.studies import _figures as figures

    saved = {}

    def keep(fig, path):
        saved[path.name] = fig
        return path

    monkeypatch.setattr(figures, "_save", keep)
    frame = _per_plant()
    frame.loc[frame["variant"] == "proposed", "bounded"] = False
    figures.population_boxplots(frame, ("peak_obs_err",), tmp_path, ["proposed", "multi_nussbaum",
                                                                     "nussbaum_last_step"])
    ax = saved["box_peak_obs_err.png"].axes[0]
    notes = [t.get_text() for t in ax.texts]
    assert notes == ["all diverged", "n/a"]  # multi_nussbaum's zeros are not drawn as a box
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["proposed (n = 0)", "multi_nussbaum (n = 0)", "nussbaum_last_step (n = 3)"]


# ------------------------------------------------------------------------------------------------ ablate
def test_ablation_per_plant_marks_na(tmp_path):
    """finish_ablation (what ``ablate`` and ``reproduce`` call): per_plant.csv and summary.md of multi_nussbaum."""
    import time

    from torch_adaptive.studies._ablation import plan_ablation
    from torch_adaptive.studies._pipeline import finish_ablation

    plan = plan_ablation("example2", tmp_path, variants=["proposed", "multi_nussbaum"], n_plants=2, seed=0,
                         run=default_run("example2", t_end=0.5), chunk_size=2)
    outcome = run_sweep(plan.all_tasks, progress=False)
    code, _ = finish_ablation(plan, outcome, time.perf_counter(), quiet=True)
    assert code == 0
    per_plant = read_csv_exact(tmp_path / "per_plant.csv")
    multi = per_plant[per_plant["variant"] == "multi_nussbaum"]
    for metric in ("peak_obs_err", "rms_obs_err_tr", "peak_lam"):
        assert multi[metric].isna().all(), metric
    assert per_plant[per_plant["variant"] == "proposed"]["peak_obs_err"].gt(0).all()
    numeric = read_csv_exact(tmp_path / "summary.csv").set_index("variant")
    assert math.isnan(numeric.loc["multi_nussbaum", "peak_obs_err_mean"])  # was 0
    assert numeric.loc["multi_nussbaum", "peak_obs_err_n"] == 0
    row = next(line for line in (tmp_path / "summary.md").read_text().splitlines() if "multi_nussbaum" in line)
    assert row.split("|")[-3].strip() == "n/a"  # the peak_obs_err column, before the CVaR (was "0 ± 0")


def test_ablate_checks_out_before_any_work(tmp_path, capsys, monkeypatch):
    import torch_adaptive.studies._accuracy as accuracy

    def no_work(*args, **kwargs):
        raise AssertionError("the work started before --out was checked")

    monkeypatch.setattr(accuracy, "choose_step", no_work)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert main(["ablate", "example2", "--variants", "proposed", "--plants", "2", "--T", "1", "--executor",
                 "serial", "--out", str(blocker / "out")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is a file" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(("extra", "message"), [
    (["--seed", "1", "--seeds", "0", "1"], "not allowed with argument --seed"),
    (["--seeds", "0", "0"], "--seeds: seed(s) [0] given more than once"),
])
def test_ablate_seeds_bad_arguments_exit_2(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    assert main(["ablate", "example2", "--variants", "proposed", "--plants", "2", "--T", "1", *extra,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not out.exists()


def test_ablate_seeds_writes_each_population_and_the_variability(tmp_path, capsys):
    out = tmp_path / "out"
    seeds = (0, 1, 2)
    code = main(["ablate", "example2", "--variants", "proposed", "multi_nussbaum", "--plants", "2", "--T", "2",
                 "--dt", "0.01", "--seeds", *map(str, seeds), "--executor", "serial", "--out", str(out)])
    assert code == 0
    stdout = capsys.readouterr().out
    assert "x 3 seeds, 6 chunks computed" in stdout
    summaries, populations = {}, {}
    for seed in seeds:
        folder = out / f"seed_{seed}"
        for name in ("per_plant.csv", "summary.md", "summary.csv", "manifest.json", "config.toml"):
            assert (folder / name).exists(), (seed, name)
        assert json.loads((folder / "manifest.json").read_text())["seed"] == seed
        assert len(list((folder / "chunks").rglob("*.csv"))) >= 2  # its own chunk set
        summaries[seed] = read_csv_exact(folder / "summary.csv").set_index("variant")
        per_plant = read_csv_exact(folder / "per_plant.csv")
        populations[seed] = per_plant.loc[per_plant["plant"] == 1, "tau"].iloc[0]
        assert per_plant.loc[per_plant["variant"] == "multi_nussbaum", "peak_obs_err"].isna().all()
    assert len(set(populations.values())) == 3  # three different populations
    assert not (out / "summary.md").exists()  # the default single-seed layout is not mixed in
    numeric = read_csv_exact(out / "seed_variability.csv").set_index(["variant", "statistic"])
    for variant in ("proposed", "multi_nussbaum"):
        for stat in ("failure_rate", "rms_z1_mean", "rms_z1_std", "tv_u_mean", "rms_z1_cvar10"):
            row = numeric.loc[(variant, stat)]
            values = [summaries[s].loc[variant, stat] for s in seeds]
            assert [row[f"seed_{s}"] for s in seeds] == values, (variant, stat)
            assert row["min"] == min(values) and row["max"] == max(values)
            assert row["mean"] == pytest.approx(np.mean(values))
            assert row["std"] == pytest.approx(np.std(values, ddof=1)) and row["seeds"] == 3
    assert numeric.loc[("proposed", "rms_z1_mean"), "std"] > 0  # the table does move between populations
    assert numeric.loc[("multi_nussbaum", "peak_obs_err_mean"), "seeds"] == 0  # n/a in every population
    md = (out / "seed_variability.md").read_text()
    assert "3 populations of 2 plants each (seeds 0, 1, 2" in md.splitlines()[0]
    assert "n/a" in md and (out / "seed_variability.tex").exists()
    assert "a = proposed (" in md and "c = multi_nussbaum (" in md and "Units of example2" in md  # under it
    from torch_adaptive.studies._table_text import mean_std_text

    row = numeric.loc[("proposed", "rms_z1_mean")]
    assert f"| {mean_std_text(row['mean'], row['std'])} " in md  # one decimal place and exponent for both
