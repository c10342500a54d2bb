"""Reproduces Example 1, eqs (89)-(94), Figs 1-5; notation as in the paper.

A second-order strict-feedback plant with an unknown control direction, input delay tau = 0.35 s
and input saturation |u| <= u_m = 10, to track y_r = cos t with only y = x_1 measured. The
controller is the observer-based adaptive NN DSC scheme with one Nussbaum gain (the paper's
§3-§4; spec shared/spec/CONTROLLER.md §4-§6). The paper gives only k_1 = 30, k_2 = 50; every other
design value below is the spec's choice (§11.1, R18), the best of a random search. The paper's claim
("tracked quite well") is not reproduced (spec §12): exact tracking of cos t would need |u| up to
16.1 (R19), printed below.

Run headless (no window is opened)::

    python experiments/example1.py --out runs/example1 [--T 20] [--dt 1e-3]

Output: the figures like Figs 1-5 as PNGs, example1.csv (signals every 0.05 s) and
example1_metrics.csv (spec §9).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torch_adaptive import report
from torch_adaptive.design_checks import guideline_table, observer_polynomial_check, reference_feasibility
from torch_adaptive.examples import build_example
from torch_adaptive.simulate import simulate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Example 1 of the paper: second-order plant, y_r = cos t.")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--T", type=float, default=20.0, help="horizon in seconds (default 20)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step in seconds (default 1e-3)")
    args = parser.parse_args(argv)

    # ------------------------------------------------------------------ Parameters
    plant = dict(g1=0.3,  # g_1, the unknown virtual control coefficient
                 b2=7.0, a2=15.0,  # G_2(x) = b2 / (a2 + tanh(1 + x_1)) > 0
                 d1_amp=0.2, d2_amp=0.1)  # d_1 = 0.2 sin(t/3), d_2 = -0.1 cos(t/6)
    initial = dict(x0_1=1.5, x0_2=1.0,  # x(0), paper
                   xhat0_1=0.0, xhat0_2=0.0)  # Xhat(0), chosen
    actuator = dict(u_min=-10.0, u_max=10.0,  # u_m = 10
                    tau=0.35)  # input delay (s)
    networks = dict(lo=-10.0, hi=10.0, width=8.0)  # 4 Gaussian centres per input in [-10, 10], width 8, (8)
    observer = dict(k_1=30.0, k_2=50.0)  # observer gains of (16), paper
    controller = dict(K=4.0,  # Nussbaum tuning rate, (94)            -- chosen (spec §11.1)
                      C_1=2.4, C_2=3.0,  # surface gains, (93), (91)
                      pi_2=0.02,  # DSC filter time constant, (92)
                      sigma=0.14,  # sigma-modification of every law
                      gamma_s1=0.09, gamma_1=0.06, gamma_2=0.09, gamma_S=0.0135, gamma_H=0.0133,
                      beta=0.55, vartheta=0.19,  # auxiliary system (63), regularised inverse (91)
                      W0=0.08)  # W_j^0, every element (taken from Example 2)
    params = {**plant, **initial, **actuator, **networks, **observer, **controller}

    # ------------------------------------------------------------------ Plant
    # (89): x_1dot = g_1 x_2 - x_1/(1 + x_1^4) + d_1(t)
    #       x_2dot = 7 u(t - tau)/(15 + tanh(1 + x_1)) - x_2 exp(-x_1^2) + d_2(t),   y = x_1
    # Exact tracking of y_r = cos t (plant inversion, spec R19) against the actuator range:
    print(reference_feasibility("example1", params, args.T).summary)

    # ------------------------------------------------------------------ Observer
    # (90): Xhatdot_1 = Xhat_2 + W_1^T S_1(y, Xhat_2) + k_1 (y - Xhat_1)
    #       Xhatdot_2 = W_H^T S_H(y, Xhat_2) u(t - tau) + W_2^T S_2(y, Xhat_2) + k_2 (y - Xhat_1)
    poly = observer_polynomial_check([observer["k_1"], observer["k_2"]])
    print(f"observer polynomial s^2 + {observer['k_1']:g} s + {observer['k_2']:g}: roots "
          f"{[round(r.real, 3) for r in poly.roots]}, Hurwitz = {poly.hurwitz}")

    # ------------------------------------------------------------------ Controller
    # alpha_1 = N(zeta) (C_1 z_1 + 5 z_1 + W_S1^T S_S1(y) - ydot_r) (93), zetadot = z_1 beta_1 / K (94),
    # pi_2 omegadot_2 + omega_2 = alpha_1 (92), v from (91) with (Wdot_H^T S_H) I in C_H (R7),
    # lambda from (63)
    guidelines = guideline_table(2, params)
    for row in guidelines.itertuples():
        print(f"guideline {row.guideline}: {row.lhs:.4g} {row.relation} {row.rhs:.4g} -> "
              f"{'holds' if row.passed else 'violated'}")

    # ------------------------------------------------------------------ Run
    loop = build_example("example1", "proposed", batch=1, overrides=params)
    result = simulate(loop, args.T, args.dt, record_every=0.05, transient=min(5.0, args.T), progress=True,
                      record=("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda", "z1",
                              "h_hat", "I"))

    # ------------------------------------------------------------------ Report
    args.out.mkdir(parents=True, exist_ok=True)
    figures = report.write_example_figures(result, args.out, "example1", u_min=actuator["u_min"],
                                           u_max=actuator["u_max"])
    result.to_frame(plant=0).to_csv(args.out / "example1.csv", index=False, float_format="%.10g")
    metrics = result.metrics_frame()
    metrics.to_csv(args.out / "example1_metrics.csv", index=False, float_format="%.10g")
    row = metrics.iloc[0]
    print(f"bounded = {bool(row['bounded'])}, rms z_1 after the transient = {row['rms_z1']:.4f}, "
          f"time saturated = {100 * row['frac_sat']:.0f} %, TV(u) = {row['tv_u']:.1f}")
    print(f"wrote {len(figures)} figures and 2 CSV files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
