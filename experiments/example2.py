"""Reproduces Example 2, eqs (100)-(102), Figs 7-11; notation as in the paper.

Two continuous stirred tank reactors in series (the paper's Fig. 6): the inlet concentration
C_Ai of reactor 1 is the manipulated variable, it reaches the reactor after a transport delay
tau = 0.18 min, and only the concentration C_A2 of reactor 2 is measured. The controller is the
observer-based adaptive NN DSC scheme with one Nussbaum gain (the paper's §3-§4; spec
shared/spec/CONTROLLER.md §4-§6). Values are the paper's (Table 1 and the text after (102));
N(zeta) = zeta^2 cos(zeta) and T = 40 min are the spec's choices (R11, R25).

Run headless (no window is opened)::

    python experiments/example2.py --out runs/example2 [--T 40] [--dt 2e-3]

Output: the figures like Figs 7-11 as PNGs, example2.csv (signals every 0.05 min) and
example2_metrics.csv (spec §9).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torch_adaptive import report
from torch_adaptive.design_checks import guideline_table, observer_polynomial_check, reference_feasibility
from torch_adaptive.examples import build_example
from torch_adaptive.simulate import simulate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Example 2 of the paper: two CSTRs in series.")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--T", type=float, default=40.0, help="horizon in minutes (default 40)")
    parser.add_argument("--dt", type=float, default=2e-3, help="RK4 step in minutes (default 2e-3)")
    args = parser.parse_args(argv)

    # ------------------------------------------------------------------ Parameters
    # Table 1; state x = [C_A2, C_A1] (x_1 = C_A2 is the output y), input u = C_Ai (spec R22)
    plant = dict(V1=25.0, V2=25.0,  # reactor volumes (L)
                 Fi=10.0, F1=10.0, F2=10.0,  # flows (L/min)
                 kr1=0.428, kr2=0.454,  # reaction coefficients (L/(mol min)), order m = 2
                 d2=6.0,  # d_2: constant inlet mole flow (mol/min)
                 d1_step=5.0, t_step=20.0)  # d_1: load step (102), 0 -> 5 mol/min at t = 20 min
    initial = dict(x0_1=3.10, x0_2=5.05,  # C_A2(0), C_A1(0) (reactor index, R23)
                   xhat0_1=2.10, xhat0_2=2.65)  # observer Xhat(0)
    actuator = dict(u_min=0.0, u_max=20.0,  # C_Ai in [C_AD, C_AC] = [0, 20] mol/L (R2)
                    tau=0.18)  # transport delay (min)
    networks = dict(lo=-8.0, hi=8.0, width=6.0)  # 4 Gaussian centres per input in [-8, 8], width 6, (8)
    observer = dict(k_1=12.0, k_2=19.5)  # observer gains of (16)
    controller = dict(K=45.0,  # Nussbaum tuning rate, (40)
                      C_1=7.0, C_2=5.0,  # surface gains, (39), (71)
                      pi_2=0.65,  # DSC filter time constant, (27)
                      sigma=6.8,  # sigma-modification, (41)-(42), (72)-(74)
                      gamma_s1=0.15, gamma_1=0.1, gamma_2=0.1, gamma_S=0.1, gamma_H=0.015,  # adaptation rates
                      beta=1.5, vartheta=1.0,  # auxiliary system (63) and regularised inverse (71)
                      W0=0.08)  # W_j^0 of the sigma-modification, every element
    params = {**plant, **initial, **actuator, **networks, **observer, **controller}

    # ------------------------------------------------------------------ Plant
    # (100): dC_A2/dt = (F1/V2) C_A1 - (F2/V2) C_A2 - kr2 C_A2^2 + d_1(t)/V2
    #        dC_A1/dt = (Fi/V1) C_Ai(t - tau) - (F1/V1) C_A1 - kr1 C_A1^2 + d_2/V1,   y = C_A2
    # Both control directions are positive (g_1 = F1/V2 = 0.4, G_2 = Fi/V1 = 0.4) but the controller
    # does not know it. The steady state at y = 1.15 needs C_Ai = 9.57 (6.50 after the load step):
    print(reference_feasibility("example2", params, args.T).summary)

    # ------------------------------------------------------------------ Observer
    # (16): Xhatdot_1 = Xhat_2 + W_1^T S(y, Xhat_2) + k_1 (y - Xhat_1)
    #       Xhatdot_2 = W_H^T S(y, Xhat_2) u(t - tau) + W_2^T S(y, Xhat_2) + k_2 (y - Xhat_1)
    poly = observer_polynomial_check([observer["k_1"], observer["k_2"]])
    print(f"observer polynomial s^2 + {observer['k_1']:g} s + {observer['k_2']:g}: roots "
          f"{[round(r.real, 3) for r in poly.roots]}, Hurwitz = {poly.hurwitz}")

    # ------------------------------------------------------------------ Controller
    # z_1 = y - y_r, alpha_1 = N(zeta) ((C_1 + 5) z_1 + W_s1^T S_s1(y) - ydot_r) (39),
    # zetadot = z_1 beta_1 / K (40)
    # pi_2 omegadot_2 + omega_2 = alpha_1 (27);  z_2 = Xhat_2 - omega_2 - lambda + Hhat I (26)
    # v = -Hhat/(Hhat^2 + vartheta) M - beta lambda sign(Hhat), u = sat(v) (71); lambda from (63)
    guidelines = guideline_table(2, params)
    for row in guidelines.itertuples():
        print(f"guideline {row.guideline}: {row.lhs:.4g} {row.relation} {row.rhs:.4g} -> "
              f"{'holds' if row.passed else 'violated'}")

    # ------------------------------------------------------------------ Run
    loop = build_example("example2", "proposed", batch=1, overrides=params)
    result = simulate(loop, args.T, args.dt, record_every=0.05, transient=min(10.0, args.T), progress=True,
                      record=("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda", "z1",
                              "h_hat", "I"))

    # ------------------------------------------------------------------ Report
    args.out.mkdir(parents=True, exist_ok=True)
    figures = report.write_example_figures(result, args.out, "example2", u_min=actuator["u_min"],
                                           u_max=actuator["u_max"])
    result.to_frame(plant=0).to_csv(args.out / "example2.csv", index=False, float_format="%.10g")
    metrics = result.metrics_frame()
    metrics.to_csv(args.out / "example2_metrics.csv", index=False, float_format="%.10g")
    row = metrics.iloc[0]
    print(f"bounded = {bool(row['bounded'])}, z_1(T) = {row['z1_final']:.4f} mol/L, "
          f"rms z_1 (last quarter) = {row['rms_z1_late']:.4f}, TV(u) = {row['tv_u']:.2f}")
    print(f"wrote {len(figures)} figures and 2 CSV files to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
