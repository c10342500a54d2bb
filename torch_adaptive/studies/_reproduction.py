"""The reproduction report: what the paper claims for its two examples, and what this library gives.

:func:`write_reproduction_report` simulates both examples (proposed scheme, the examples' default
steps), the Example 2 offset study (nominal, ``K = 5`` and, where the library has the per-law leak,
``sigma_s1 = 0``, as one batch with per-plant overrides), the input that exact tracking of Example
1's reference needs (spec R19), and writes ``reproduction.md`` with its figures and tables.

Steps: the examples' own (Example 2 dt = 2e-3 min, Example 1 dt = 1e-3 s, spec §7), or with
``accuracy=REL`` the largest grid-compatible step whose metrics change by at most REL between dt and
dt/2 (:func:`~torch_adaptive.studies._accuracy.choose_step`; ``torch-adaptive reproduce`` passes REL = 1e-3
and its studies' choices where the horizons agree). Every table's caption says the step and its
numerical error. Costs: the eager simulator takes ~3 ms a step at small B; at the spec's steps full
mode runs 20,000 steps per example, i.e. a few minutes; ``quick=True`` shortens the horizons to
T = 4 min and T = 0.5 s (the quick studies' horizons) and says so.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

from ..base._grid import default_record_every
from ..design._files import write_text_atomic
from ._accuracy import with_accuracy

SHOWN_METRICS = ("bounded", "t_div", "rms_z1", "max_z1", "rms_z1_late", "z1_final", "int_abs_u", "int_u2",
                 "tv_u", "frac_sat", "n_sign_N", "peak_zeta", "peak_v", "peak_lam", "peak_obs_err",
                 "rms_obs_err_tr")

# numbers of spec §12 / R19 for the full horizons (the spec's simulation of the same equations)
SPEC_NUMBERS = {
    "example2": {"rms_z1": 0.309, "rms_z1_late": 0.142, "z1_final": -0.136, "tv_u": 17.7, "int_u2": 555.0,
                 "frac_sat": 0.23, "n_sign_N": 1, "peak_zeta": 2.13},
    "example2_K5": {"rms_z1": 0.069, "rms_z1_late": 0.057, "z1_final": -0.070, "rms_obs_err_tr": 1.02},
    "example2_sigma_s1_0": {"rms_z1_late": 0.048, "z1_final": -0.042, "rms_obs_err_tr": 0.97},
    "example1": {"rms_z1": 0.305, "tv_u": 434.0, "n_sign_N": 12, "peak_zeta": 37.0},
    "example1_required_input": {"max_abs_u": 16.1, "frac_outside": 0.32},
}

PAPER_CLAIMS = {
    "example1": (
        "Example 1 (eq. (89), Figs 1-5): \"The tracking performance of the proposed control scheme has been "
        "shown in Fig. 1. As can be seen, the reference signal has been tracked quite well.\" Fig. 2 shows "
        "the "
        "control signal and the system input (u_m = 10), Figs 3-4 the states and their estimates, Fig. 5 the "
        "Nussbaum function and its argument. Only k_1 = 30, k_2 = 50 of the design values are given (R18)."),
    "example2": (
        "Example 2 (eqs (100)-(102), Figs 7-11): two CSTRs in series; the controller is to make C_A2 track "
        "1.15 mol/L and to reject the load step d_1 = 5 mol/min at t = 20 min (\"to examine the capability "
        "of "
        "the proposed controller in load rejection\"). Fig. 7 shows the output and its desired trajectory, "
        "Figs 8-9 the concentrations and their estimates, Fig. 10 the manipulated variable C_Ai and the "
        "applied control, Fig. 11 the Nussbaum function and its argument."),
    "conclusion": (
        "Conclusion (§6): \"all closed-loop signals remain semi-globally uniformly ultimately bounded "
        "(SGUUB) "
        "and the output tracking error converges to a small neighborhood of the origin by choosing the "
        "design "
        "parameters appropriately ... Simulation results show that all desired objectives have been achieved "
        "satisfactorily.\" Contributions 2 and 5 claim that one Nussbaum function gives less oscillation in "
        "the control action than the multi-Nussbaum designs of [11, 13, 29]."),
}

DEVIATIONS = [
    ("R2", "Saturation is sat(v) to [u_min, u_max], not the symmetric +-u_m of (2): Example 2's input "
           "C_Ai lies in [0, 20] mol/L. u_m = max(|u_min|, |u_max|) is used only in the analysis "
           "(guidelines, "
           "(76)). With the literal symmetric +-20 Example 2 diverges (negative inlet concentration)."),
    ("R3", "The W_S input psi = [y, Xhat_2, Hhat, I] uses the scalar Hhat instead of the 16-vector W_H of "
           "(66) "
           "(256 = 4^4 nodes means four scalar inputs)."),
    ("R7", "C_H uses (Wdot_H^T S_H) I of (64), not the Hhat I of (91) (variant CH_hatI implements (91))."),
    ("R9", "For n = 2 the last step uses z_1 as in (91); the proof would need z_1^2 z_2 (variant "
           "cross_z1sq); "
           "the proof is also incomplete for every n (lambda and Hhat I enter zdot_{n-1})."),
    ("R11", "The Nussbaum function of the examples is not stated; N(zeta) = zeta^2 cos(zeta) (even, as "
            "Lemma 1 "
            "requires) is used; zeta^2 sin(zeta) is variant N_z2sin."),
    ("R18", "Example 1's horizon, C_i, K, pi_2, sigma, gammas, beta, vartheta, W^0 and initial values are "
            "missing in the paper; they were chosen by a random search (spec §11.1) and are a regression "
            "fixture, not a claim of performance."),
    ("R19", "Example 1 with u_m = 10 and y_r = cos t: exact tracking needs more input than the actuator has "
            "(section 'Example 1' below)."),
    ("R21", "Example 2's d_1 (the load step) enters the C_A2 balance as in (100), although the text calls it "
            "the first reactor's inlet; the text reading changes rms z_1 by +16 % and nothing qualitative."),
    ("R23", "Example 2's initial conditions are read by reactor index: C_A2(0) = 3.10, C_A1(0) = 5.05, "
            "Xhat(0) = [2.10, 2.65]; the state-order reading changes rms z_1 by -30 %, nothing qualitative."),
    ("R27", "The guidelines of design step 4 are not enforced: Example 2 violates sigma/gamma_H >= "
            "(1/2 + 2 u_m) r_H (453 < 648); Example 1's chosen set violates all three network guidelines by "
            "one "
            "to two orders of magnitude, so its results are not covered by the stability argument."),
]


def _tensor(values, dtype=None):
    import torch

    return torch.tensor(values, dtype=dtype or torch.float64)


def _metric_rows(result, plant: int, spec_numbers: dict | None = None):
    """(metric, this library, spec) rows for one plant."""
    import pandas as pd

    rows = []
    for key in SHOWN_METRICS:
        if key not in result.metrics:
            continue
        value = float(result.metrics[key][plant])
        name = "bounded (1 = yes)" if key == "bounded" else key
        rows.append({"metric": name, "this library": value,
                     "spec §12 (full horizon)": (spec_numbers or {}).get(key, "")})
    return pd.DataFrame(rows)


def _accuracy_suffix(dt: float, step) -> str:
    """The end of a table's lead-in sentence: its step and numerical error (``": ..."``)."""
    if step is None:
        return f", dt = {dt:g} (the spec's; numerical error not estimated):"
    return f"; {step.caption()}:"


def _first_time(frame, mask):
    hits = frame["t"][mask]
    return float(hits.iloc[0]) if len(hits) else math.nan


def _value_at(frame, column: str, t: float) -> float:
    i = int((frame["t"] - t).abs().idxmin())
    return float(frame[column].iloc[i])


def run_example2_study(*, T: float, dt: float, transient: float, progress: bool):
    """Example 2: nominal, K = 5 and (if available) sigma_s1 = 0, one batch with (B,) overrides.

    Returns:
        (SimResult, labels, params): plant b is the run ``labels[b]``.
    """
    from ..design._examples import EXAMPLE_RECORD, build_example, get_example
    from ..sim._simulate import simulate

    defaults = get_example("example2").defaults()
    labels = ["nominal (paper, K = 45)", "K = 5"]
    overrides = {"K": _tensor([defaults["K"], 5.0])}
    if "sigma_s1" in defaults:
        labels.append("sigma_s1 = 0 (W_s1 law only)")
        overrides["K"] = _tensor([defaults["K"], 5.0, defaults["K"]])
        overrides["sigma_s1"] = _tensor([defaults["sigma"], defaults["sigma"], 0.0])
    system = build_example("example2", "proposed", batch=len(labels), overrides=overrides)
    result = simulate(system, T, dt, record_every=default_record_every(dt), transient=transient, record=EXAMPLE_RECORD,
                      progress=progress)
    return result, labels, defaults


def run_example1(*, T: float, dt: float, transient: float, progress: bool):
    """Example 1, proposed scheme, the chosen parameter set of spec §11.1."""
    from ..design._examples import EXAMPLE_RECORD, build_example, get_example
    from ..sim._simulate import simulate

    system = build_example("example1", "proposed", batch=1)
    result = simulate(system, T, dt, record_every=default_record_every(dt), transient=transient, record=EXAMPLE_RECORD,
                      progress=progress)
    return result, get_example("example1").defaults()


def _example2_mechanism(frame, params: dict, T: float) -> dict:
    """Numbers behind the slow start and the offset, from the nominal run's recorded series."""
    from ..design._examples import get_example

    record = get_example("example2").parameters(params)
    u_min = float(record.actuator.u_min)
    t_sign = _first_time(frame, frame["nussbaum"] < 0)
    early = frame["t"] < (t_sign if not math.isnan(t_sign) else T)
    zeta_T = float(frame["zeta"].iloc[-1])
    n_T = float(frame["nussbaum"].iloc[-1])
    out = {
        "y_min": float(frame["y"].min()), "t_y_min": float(frame["t"][frame["y"].idxmin()]),
        "t_N_negative": t_sign,
        "frac_u_at_lower_limit_before": float((frame["u"][early] <= u_min + 1e-12).mean()),
        "zeta_T": zeta_T, "N_T": n_T,
        "p_gain": abs(n_T) * (float(record.gains.surface[0]) + 5.0),  # abs(N) (C_1 + 5), (39)
        "y_T": float(frame["y"].iloc[-1]), "xhat2_T": float(frame["xhat2"].iloc[-1]),
        "x2_T": float(frame["x2"].iloc[-1]), "h_hat_T": float(frame["h_hat"].iloc[-1]),
        "leak_time_constant": 1.0 / float(record.gains.leak),  # 1 / sigma
    }
    if T > 20.0:
        out["y_before_step"] = _value_at(frame, "y", 19.95)
    return out


QUICK_HORIZONS = {"example1": 0.5, "example2": 4.0}  # T of the quick studies and of the quick report (s / min)


def report_horizons(quick: bool = False) -> dict[str, tuple[float, float]]:
    """example -> (T, T_tr) of the report's runs: the examples' own; quick: those of the quick studies
    (:data:`QUICK_HORIZONS`: Example 2 T = 4 min, Example 1 T = 0.5 s, T_tr by
    :func:`~torch_adaptive.studies._sweep.study_transient`), so that one step probe serves both."""
    from ..design._examples import get_example
    from ._sweep import study_transient

    out = {}
    for name in ("example2", "example1"):
        spec = get_example(name)
        if quick:
            t_end = QUICK_HORIZONS[name]
            out[name] = (t_end, study_transient(spec.transient, t_end))
        else:
            out[name] = (spec.t_end, min(spec.transient, spec.t_end / 2))
    return out


def report_steps(quick: bool = False, accuracy: float | None = None, steps: dict | None = None) -> dict:
    """example -> the :class:`~torch_adaptive.studies._accuracy.StepChoice` of the report's run (None: the spec's dt).

    Args:
        quick: the report's horizons.
        accuracy: REL of the step choice (None: no probe, the examples' own steps).
        steps: example -> a StepChoice already made (e.g. by the studies) for the same T and T_tr; used
            as it is where T and T_tr agree, else the step is chosen here.
    """
    from ..design._examples import get_example
    from ._accuracy import choose_step

    out = {}
    for name, (t_end, transient) in report_horizons(quick).items():
        given = (steps or {}).get(name)
        if given is not None and given.t_end == t_end and given.transient == transient:
            choice = given
        elif accuracy is not None:
            choice = choose_step(name, "proposed", {}, t_end, transient, accuracy, fallback_dt=get_example(name).dt)
        else:
            choice = None
        if choice is not None and not choice.meets and choice.source != "given":
            # no step meets REL (Example 1: an error floor): the report compares its numbers with the spec's,
            # computed at the spec's step, so it runs at that step (one plant: cheap); the caption keeps the spread
            choice = replace(choice, dt=get_example(name).dt)
        out[name] = choice
    return out


def write_reproduction_report(out_dir: Path, *, quick: bool = False, progress: bool = True,
                              accuracy: float | None = None, steps: dict | None = None) -> Path:
    """Simulate, plot and write ``out_dir/reproduction.md`` (figures in ``figures/``, tables in ``tables/``).

    Args:
        out_dir: output folder (created).
        quick: short horizons (Example 2 T = 4 min, Example 1 T = 0.5 s), stated in the report.
        progress: progress bars for the simulations.
        accuracy: REL: run each example at the largest step whose metrics change by at most REL
            (:func:`report_steps`); None: the examples' own steps, error not estimated.
        steps: example -> StepChoice made elsewhere for the same horizons (see :func:`report_steps`).

    Returns:
        The path of ``reproduction.md``.
    """
    import pandas as pd

    from ..design._config import git_revision, package_versions
    from ..design._design_checks import reference_feasibility, run_design_checks
    from ..design._examples import get_example
    from . import _report as report

    out_dir = Path(out_dir)
    fig_dir, tab_dir = out_dir / "figures", out_dir / "tables"
    fig_dir.mkdir(parents=True, exist_ok=True)
    tab_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    ex1, ex2 = get_example("example1"), get_example("example2")
    horizons = report_horizons(quick)
    (T2, tr2), (T1, tr1) = horizons["example2"], horizons["example1"]
    chosen = report_steps(quick, accuracy, steps)
    step2, step1 = chosen["example2"], chosen["example1"]
    dt2 = step2.dt if step2 is not None else ex2.dt
    dt1 = step1.dt if step1 is not None else ex1.dt

    # ------------------------------------------------------------------ simulations
    res2, labels2, params2 = run_example2_study(T=T2, dt=dt2, transient=tr2, progress=progress)
    res1, params1 = run_example1(T=T1, dt=dt1, transient=tr1, progress=progress)
    frames2 = {label: res2.to_frame(plant=b) for b, label in enumerate(labels2)}
    nominal2 = frames2[labels2[0]]
    frame1 = res1.to_frame(plant=0)

    # ------------------------------------------------------------------ figures and tables
    rel = lambda p: Path(p).relative_to(out_dir).as_posix()  # noqa: E731
    record2, record1 = ex2.parameters(params2), ex1.parameters(params1)  # the typed records of both runs
    figs2 = report.write_example_figures(nominal2, fig_dir, "example2", u_min=float(record2.actuator.u_min),
                                         u_max=float(record2.actuator.u_max))
    figs1 = report.write_example_figures(frame1, fig_dir, "example1", u_min=float(record1.actuator.u_min),
                                         u_max=float(record1.actuator.u_max))
    compare_fig = report.plot_comparison(frames2, fig_dir / "example2_offset_comparison.png",
                                         time_label="t (min)", y_label="C_A2 (mol/L)",
                                         title="Example 2: nominal run against one-parameter changes")
    table2 = _metric_rows(res2, 0, SPEC_NUMBERS["example2"])
    table1 = _metric_rows(res1, 0, SPEC_NUMBERS["example1"])
    tabs2 = report.write_table(table2, tab_dir / "example2_metrics",
                               with_accuracy(f"Example 2, proposed scheme (plant 0), dt = {dt2:g}", step2))
    tabs1 = report.write_table(table1, tab_dir / "example1_metrics",
                               with_accuracy(f"Example 1, proposed scheme, dt = {dt1:g}", step1))
    spec_keys = ["example2", "example2_K5", "example2_sigma_s1_0"]
    offset_rows = []
    for b, label in enumerate(labels2):
        spec = SPEC_NUMBERS[spec_keys[b]]
        row = {"run": label}
        for key in ("bounded", "rms_z1", "rms_z1_late", "z1_final", "rms_obs_err_tr", "tv_u", "frac_sat"):
            value = float(res2.metrics[key][b])
            row[key] = ("yes" if value else "no") if key == "bounded" else value
        row["spec z1_final"] = spec.get("z1_final", "")
        row["spec rms_z1_late"] = spec.get("rms_z1_late", "")
        offset_rows.append(row)
    offset_table = pd.DataFrame(offset_rows)
    tabs_offset = report.write_table(offset_table, tab_dir / "example2_offset",
                                     with_accuracy(f"Example 2: the offset under one-parameter changes, dt = {dt2:g}",
                                                   step2))

    feas = reference_feasibility("example1", params1, ex1.t_end)
    required_fig = report.plot_required_input(
        feas.t, {"u(t - tau): input the plant must receive": feas.u_received,
                 "u(t) = u_d(t + tau): actuator output": feas.u_required},
        fig_dir / "example1_required_input.png", u_min=feas.u_min, u_max=feas.u_max, time_label="t (s)",
        title="Example 1: input for exact tracking of y_r = cos t (plant inversion, R19)")
    feas2 = reference_feasibility("example2", params2, ex2.t_end)
    checks = {name: run_design_checks(name, p) for name, p in (("example1", params1), ("example2", params2))}
    mech = _example2_mechanism(nominal2, params2, T2)
    wall = time.perf_counter() - started

    # ------------------------------------------------------------------ the text
    m2 = {k: float(v[0]) for k, v in res2.metrics.items()}
    m1 = {k: float(v[0]) for k, v in res1.metrics.items()}
    peak_abs_n1 = float(frame1["nussbaum"].abs().max())
    versions = package_versions()
    L = []
    add = L.append
    add("# Reproduction report: observer-based adaptive NN control with one Nussbaum gain")
    add("")
    add(f"Generated by `torch_adaptive.studies._reproduction.write_reproduction_report` in {wall:.0f} s "
        f"(git {git_revision()}, torch {versions['torch']}, python {versions['python']}). "
        "The method and the paper's reference: [docs/method.md](../docs/method.md).")
    add("")
    if quick:
        add(f"> **Quick mode**: short horizons, Example 2 T = {T2:g} min (paper/spec: 40 min), Example 1 "
            f"T = {T1:g} s (spec: 20 s); the metrics \"after the transient\" use T_tr = {tr2:g} min and "
            f"{tr1:g} s. The offset, the load step at t = 20 min and Example 1's long-run behaviour are "
            "outside "
            "these horizons: the numbers below describe the first minutes only, and the spec column gives "
            "the "
            "full-horizon values. Run without `quick` for the full report.")
        add("")
    how = ("the largest grid-compatible step whose reported metrics change by at most "
           f"{accuracy:g} between dt and dt/2 (`torch_adaptive.studies._accuracy`)" if accuracy is not None
           else "the spec's (§7)")
    add(f"Steps: Example 2 dt = {dt2:g} min, Example 1 dt = {dt1:g} s ({how}; RK4 3/8 rule, spec §7), float64, "
        "proposed scheme (spec §4-§6) unless stated.")
    add("")
    for name, step in (("Example 2", step2), ("Example 1", step1)):
        if step is not None:
            add(f"* {name}: {step.caption()}.")
    if step2 is not None or step1 is not None:
        add("")
    add("## Summary")
    add("")
    sign_phase = (f"until t = {mech['t_N_negative']:.1f} min" if not math.isnan(mech["t_N_negative"])
                  else f"for the whole run, t <= {T2:g} min")
    add("* **Example 2 is bounded but tracks poorly and slowly.** With the paper's parameters C_A2 falls "
        "from "
        f"3.10 to {mech['y_min']:.2f} mol/L (t = {mech['t_y_min']:.1f} min) while the Nussbaum gain has the "
        f"wrong sign (N(zeta) > 0 {sign_phase}; u at its lower limit "
        f"{100 * mech['frac_u_at_lower_limit_before']:.0f} % of that time); z_1(T = {T2:g}) = "
        f"{m2['z1_final']:.3f} mol/L, rms z_1 over the last quarter {m2['rms_z1_late']:.3f}"
        + (". Over the full 40 min the spec finds a steady offset z_1(40) = -0.136 (rms 0.142 over the last "
           "10 min): a P-type loop, below." if quick else
           " (spec: -0.136 and 0.142): a steady offset remains (a P-type loop, below)."))
    add(f"* **Example 1's claim (\"tracked quite well\") is not reproduced.** rms z_1 after {tr1:g} s = "
        f"{m1['rms_z1']:.3f} (y_r has amplitude 1), saturated {100 * m1['frac_sat']:.0f} % of the time, "
        f"peak |N(zeta)| = {peak_abs_n1:.3g}, peak |lambda| = {m1['peak_lam']:.3g}"
        + ("" if quick else " (spec: rms 0.305)") + f". Exact tracking would need |u| up to "
        f"{feas.max_abs_received:.1f} against u_m = {feas.u_max:g}.")
    add(f"* Design step 2 fails for both examples: inequality (76) has no P > 0 (bounded-real test: "
        f"norm {checks['example1'].lmi.hinf_norm:.3g} and {checks['example2'].lmi.hinf_norm:.3g} with Q = I, "
        f"{checks['example1'].lmi.hinf_norm_q0:.3g} and {checks['example2'].lmi.hinf_norm_q0:.3g} for Q -> "
        "0; "
        f"feasible iff < 1). For Example 2 no observer gain can fix it (gbar' sqrt(4 + 3 u_m)/2 = "
        f"{checks['example2'].lmi.gain_free_bound:.3g} >= 1). The paper's guideline inequalities (step 4) "
        "are "
        "violated too (R27). See `torch-adaptive check example1|example2`.")
    add("")
    add("## What the paper claims")
    add("")
    for key in ("example1", "example2", "conclusion"):
        add(f"* {PAPER_CLAIMS[key]}")
    add("")

    add("## Example 2: two CSTRs in series (eqs (100)-(102))")
    add("")
    add(f"Paper's parameters (spec §11.2), T = {T2:g} min. Figures like the paper's Figs 7-11:")
    add("")
    captions2 = report.figure_captions("example2")
    for fig_id, path in figs2.items():
        add(f"![{captions2[fig_id]}]({rel(path)})")
        add("")
    add(f"Metrics of the proposed scheme (spec §9; `{rel(tabs2['md'])}`, `.csv`, `.tex`)"
        + _accuracy_suffix(dt2, step2))
    add("")
    add(table2.to_markdown(index=False, floatfmt=".4g"))
    add("")
    add(f"Reference feasibility: {feas2.summary}.")
    add("")
    add("### Cause of the offset, and a one-parameter change that removes most of it")
    add("")
    if quick:
        state_now = (f"at t = {T2:g} this short run is still in the Nussbaum phase (zeta = "
                     f"{mech['zeta_T']:.3f}, "
                     f"N(zeta) = {mech['N_T']:.3f}); over the full run the spec finds zeta -> 2.13, "
                     "N(2.13) = -2.39, a loop gain |N(zeta)| (C_1 + 5) ~ 29")
    else:
        state_now = (f"at t = {T2:g}, zeta = {mech['zeta_T']:.3f}, N(zeta) = {mech['N_T']:.3f}, so the loop "
                     "gain "
                     f"|N(zeta)| (C_1 + 5) = {mech['p_gain']:.1f} (spec: N(2.13) = -2.39, ~29)")
    add("After the Nussbaum phase, alpha_1 = N(zeta) beta_1 with zeta nearly frozen "
        f"(K = {record2.gains.nussbaum_rate:g}) acts as "
        f"a proportional controller: {state_now}. A P-type loop holds the plant only with a "
        "nonzero error. The only integrator in the tracking path, W_s1 (W_s1dot = gamma_s1 z_1 S_s1 - sigma "
        f"(W_s1 - W^0)), is made leaky by sigma = {record2.gains.leak:g} (time constant 1/sigma = "
        f"{mech['leak_time_constant']:.2f} min), so it cannot integrate the offset away. Separately, "
        "sigma/gamma = "
        f"{record2.gains.leak / record2.gains.adapt[0]:.0f}-{record2.gains.leak / record2.gains.adapt_input:.0f} "
        "keeps "
        f"every weight near W^0: the networks barely learn and the observer stays biased (Xhat_2 = "
        f"{mech['xhat2_T']:.2f} against C_A1 = {mech['x2_T']:.2f} at t = {T2:g}; Hhat = "
        f"{mech['h_hat_T']:.2f} "
        "against H = 0.4), whatever the offset.")
    add("")
    extra = (" and sigma_s1 = 0 (the leak of the W_s1 law alone, `--set sigma_s1=0`)" if len(labels2) > 2
             else "")
    add(f"One-parameter changes: `--set K=5` (faster Nussbaum tuning){extra}, as one batch with per-plant "
        f"overrides (`{rel(tabs_offset['md'])}`)" + _accuracy_suffix(dt2, step2))
    add("")
    add(offset_table.to_markdown(index=False, floatfmt=".4g"))
    add("")
    add(f"![Example 2: nominal against one-parameter changes]({rel(compare_fig)})")
    add("")
    if quick:
        add(f"(Quick mode: at T = {T2:g} min the runs are still in the Nussbaum phase; the spec's "
            "full-horizon "
            "values are z_1(40) = -0.136 (nominal), -0.070 (K = 5), -0.042 (sigma_s1 = 0).)")
    else:
        z = [float(res2.metrics["z1_final"][b]) for b in range(len(labels2))]
        add(f"Both changes shrink the final offset from {z[0]:.3f} to "
            + " and ".join(f"{v:.3f}" for v in z[1:]) + " mol/L; the observer bias stays "
            "(rms observer error after 10 min: " + ", ".join(
                f"{float(res2.metrics['rms_obs_err_tr'][b]):.2f}" for b in range(len(labels2))) + ").")
    add("")

    add("## Example 1: second-order plant, y_r = cos t (eq. (89))")
    add("")
    add(f"Chosen parameter set (spec §11.1; the paper gives only k_1, k_2), T = {T1:g} s. Figures like the "
        "paper's Figs 1-5:")
    add("")
    captions1 = report.figure_captions("example1")
    for fig_id, path in figs1.items():
        add(f"![{captions1[fig_id]}]({rel(path)})")
        add("")
    add(f"Metrics of the proposed scheme (`{rel(tabs1['md'])}`)" + _accuracy_suffix(dt1, step1))
    add("")
    add(table1.to_markdown(index=False, floatfmt=".4g"))
    add("")
    add("### The input that exact tracking needs")
    add("")
    add("Plant inversion along x_1 = cos t (spec R19): x_2 = (ydot_r + x_1/(1 + x_1^4) - 0.2 sin(t/3))/0.3 "
        "and "
        "u(t - tau) = (xdot_2 + x_2 e^{-x_1^2} + 0.1 cos(t/6)) (15 + tanh(1 + x_1))/7, xdot_2 from the "
        "closed "
        "form. Because the plant receives u(t - tau), the actuator must output u(t) = u_d(t + tau).")
    add("")
    add("| input | max abs(u) | time outside [-10, 10] | spec R19 |")
    add("|---|---|---|---|")
    add(f"| u(t - tau), received by the plant on [0, 20] s | {feas.max_abs_received:.2f} | "
        f"{100 * feas.frac_outside_received:.1f} % | 16.1, 32 % |")
    add(f"| u(t) = u_d(t + tau), actuator output on [0, 20] s | {feas.max_abs_u:.2f} | "
        f"{100 * feas.frac_outside:.1f} % | |")
    add("")
    add(f"![Example 1: required input]({rel(required_fig)})")
    add("")
    add("Exact tracking is therefore impossible with u_m = 10, but good approximate tracking is not: spec "
        "R19 "
        "reports rms z_1 = 0.048 after 5 s for an optimal bounded input, against the "
        f"{m1['rms_z1']:.3f} above. The spec (§12) finds the main cause in the delay: the integral term only "
        "compensates the delay inside the last (observer) loop, and the outer loop, whose gain g' N(zeta) "
        "(C_1 + 5) grows with zeta, goes unstable once that gain exceeds ~1/tau.")
    add("")

    add("## Deviations from the paper that matter (spec §10)")
    add("")
    for key, text in DEVIATIONS:
        add(f"* **{key}**: {text}")
    add("* **(76)** (design step 2): the paper states that (76) \"has a feasible solution which can be "
        "obtained "
        "by using the interior-point method\". Its quadratic term 3(4/3 + u_m) P P is positive, so by the "
        "bounded-real lemma it is solvable only if ||(Q + gbar'^2/4 I)^(1/2) (sI - A)^(-1)||_inf sqrt(4 + 3 "
        "u_m) "
        "< 1, which fails for both examples (numbers in the summary).")
    add("")
    add("## Honest assessment")
    add("")
    add(f"Example 2 stays bounded (all {len(labels2)} runs: "
        f"{'yes' if bool(res2.bounded.all()) else 'no'}) but tracks poorly and slowly: the wrong "
        "initial sign of the Nussbaum gain costs the first minutes, then a P-type loop leaves an offset that "
        "decays only very slowly; the networks do not learn (sigma/gamma is large) and the observer is "
        "biased. "
        "The load step helps rather than hurts, since it feeds reactor 2 directly. "
        f"Example 1 does not track: rms z_1 = {m1['rms_z1']:.3f} with the actuator saturated "
        f"{100 * m1['frac_sat']:.0f} % of the time. Neither example's parameter set satisfies the paper's "
        "design steps 2 and 4, so neither result is covered by its stability argument.")
    add("")
    path = out_dir / "reproduction.md"
    write_text_atomic(path, "\n".join(L) + "\n")  # a temporary name, then renamed
    return path
