"""Reproduces Example 2, eqs (100)-(102), Figs 7-11; notation as in the paper.

Two continuous stirred tank reactors in series (the paper's Fig. 6): the inlet concentration
C_Ai of reactor 1 is the manipulated variable, it reaches the reactor after a transport delay
tau = 0.18 min, and only the concentration C_A2 of reactor 2 is measured. The controller is the
observer-based adaptive NN DSC scheme with one Nussbaum gain (the paper's §3-§4; spec
docs/method.md, Controller). Values are the paper's (Table 1 and the text after (102));
N(zeta) = zeta^2 cos(zeta) and T = 40 min are the spec's choices (R11, R25).

The parameter values are not restated here: they are the library's, ``get_example("example2")
.defaults()`` (torch_adaptive/design/_examples.py), printed below grouped by role from the library's
parameter table (torch_adaptive/design/_parameters.py: symbol, equation, meaning). To try other values,
edit ``overrides`` in the Parameters block (spec names, e.g. ``{"sigma_s1": 0.0}``, the leak-free
W_s1 law of spec §12); an unknown name is refused with the list of known ones.

Run headless (no window is opened)::

    python experiments/example2.py --out runs/example2 [--T 40] [--dt 2e-3]

Output: the figures like Figs 7-11 as PNGs, example2.csv (signals every 0.05 min) and
example2_metrics.csv (spec §9).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torch_adaptive.design._design_checks import guideline_table, observer_polynomial_check, reference_feasibility
from torch_adaptive.design._examples import build_example, format_parameters, get_example, resolve_parameters
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies import _report as report
from torch_adaptive.studies._sweep import study_transient  # the example's T_tr, or T/4 at short T

EXAMPLE = get_example("example2")  # CSTRs (100)-(102), y_r = 1.15, and every default value (spec §11.2)

def print_parameters(params: dict, overrides: dict) -> None:
    """Every parameter, grouped by role, with the paper's symbol and equation (the library's table,
    torch_adaptive.design._parameters.PARAMETERS); overridden values are marked."""
    print(format_parameters(EXAMPLE, params, overrides))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Example 2 of the paper: two CSTRs in series.")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--T", type=float, default=EXAMPLE.t_end,
                        help=f"horizon in minutes (default: the example's, {EXAMPLE.t_end:g})")
    parser.add_argument("--dt", type=float, default=EXAMPLE.dt,
                        help=f"RK4 step in minutes (default: the example's, {EXAMPLE.dt:g})")
    args = parser.parse_args(argv)

    # ------------------------------------------------------------------ Parameters
    # The library's values (Table 1, spec §11.2); change one here, by spec name, e.g. {"K": 5.0}.
    # State x = [C_A2, C_A1] (x_1 = C_A2 is the output y), input u = C_Ai (spec R22).
    overrides: dict = {}
    params = resolve_parameters(EXAMPLE, overrides)  # defaults updated by overrides; unknown names raise
    print(EXAMPLE.description)
    print_parameters(params, overrides)

    # ------------------------------------------------------------------ Plant
    # (100): dC_A2/dt = (F1/V2) C_A1 - (F2/V2) C_A2 - kr2 C_A2^2 + d_1(t)/V2
    #        dC_A1/dt = (Fi/V1) C_Ai(t - tau) - (F1/V1) C_A1 - kr1 C_A1^2 + d_2/V1,   y = C_A2
    # Both control directions are positive (g_1 = F1/V2 = 0.4, G_2 = Fi/V1 = 0.4) but the controller
    # does not know it. The steady state at y = 1.15 needs C_Ai = 9.57 (6.50 after the load step):
    print(reference_feasibility("example2", params, args.T).summary)

    # ------------------------------------------------------------------ Observer
    # (16): Xhatdot_1 = Xhat_2 + W_1^T S(y, Xhat_2) + k_1 (y - Xhat_1)
    #       Xhatdot_2 = W_H^T S(y, Xhat_2) u(t - tau) + W_2^T S(y, Xhat_2) + k_2 (y - Xhat_1)
    k_1, k_2 = params["k_1"], params["k_2"]
    poly = observer_polynomial_check([k_1, k_2])
    print(f"observer polynomial s^2 + {k_1:g} s + {k_2:g}: roots "
          f"{[round(r.real, 3) for r in poly.roots]}, Hurwitz = {poly.hurwitz}")

    # ------------------------------------------------------------------ Controller
    # z_1 = y - y_r, alpha_1 = N(zeta) ((C_1 + 5) z_1 + W_s1^T S_s1(y) - ydot_r) (39),
    # zetadot = z_1 beta_1 / K (40)
    # pi_2 omegadot_2 + omega_2 = alpha_1 (27);  z_2 = Xhat_2 - omega_2 - lambda + Hhat I (26)
    # v = -Hhat/(Hhat^2 + vartheta) M - beta lambda sign(Hhat), u = sat(v) (71); lambda from (63)
    guidelines = guideline_table(EXAMPLE.order, params)
    for row in guidelines.itertuples():
        print(f"guideline {row.guideline}: {row.lhs:.4g} {row.relation} {row.rhs:.4g} -> "
              f"{'holds' if row.passed else 'violated'}")

    # ------------------------------------------------------------------ Run
    loop = build_example(EXAMPLE, "proposed", batch=1, overrides=overrides)
    result = simulate(loop, args.T, args.dt, record_every=0.05, transient=study_transient(EXAMPLE.transient, args.T),
                      progress=True, record=("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda",
                                             "z1", "h_hat", "I"))

    # ------------------------------------------------------------------ Report
    args.out.mkdir(parents=True, exist_ok=True)
    figures = report.write_example_figures(result, args.out, "example2", u_min=params["u_min"],
                                           u_max=params["u_max"])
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
