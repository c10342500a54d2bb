"""Reproduces Example 1, eqs (89)-(94), Figs 1-5; notation as in the paper.

A second-order strict-feedback plant with an unknown control direction, input delay tau = 0.35 s
and input saturation |u| <= u_m = 10, to track y_r = cos t with only y = x_1 measured. The
controller is the observer-based adaptive NN DSC scheme with one Nussbaum gain (the paper's
§3-§4; docs/method.md, Controller). The paper gives only k_1 = 30, k_2 = 50; every other
design value is the spec's choice (§11.1, R18), the best of a random search. The paper's claim
("tracked quite well") is not reproduced (spec §12): exact tracking of cos t would need |u| up to
16.1 (R19), printed below.

The parameter values are not restated here: they are the library's, ``get_example("example1")
.defaults()`` (torch_adaptive/design/_examples.py), printed below grouped by role from the library's
parameter table (torch_adaptive/design/_parameters.py: symbol, equation, meaning). To try other values,
edit ``overrides`` in the Parameters block (spec names, e.g. ``{"tau": 0.05, "u_max": 1000.0}``);
an unknown name is refused with the list of known ones.

Run headless (no window is opened)::

    python experiments/example1.py --out runs/example1 [--T 20] [--dt 1e-3]

Output: the figures like Figs 1-5 as PNGs, example1.csv (signals every 0.05 s) and
example1_metrics.csv (spec §9).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torch_adaptive.design._design_checks import guideline_table, observer_polynomial_check, reference_feasibility
from torch_adaptive.design._examples import build_example, format_parameters, get_example, resolve_parameters
from torch_adaptive.sim._simulate import simulate
from torch_adaptive.studies import _report as report
from torch_adaptive.studies._sweep import study_transient  # the example's T_tr, or T/4 at short T

EXAMPLE = get_example("example1")  # plant (89), y_r = cos t, and every default value (spec §11.1)

def print_parameters(params: dict, overrides: dict) -> None:
    """Every parameter, grouped by role, with the paper's symbol and equation (the library's table,
    torch_adaptive.design._parameters.PARAMETERS); overridden values are marked."""
    print(format_parameters(EXAMPLE, params, overrides))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Example 1 of the paper: second-order plant, y_r = cos t.")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--T", type=float, default=EXAMPLE.t_end,
                        help=f"horizon in seconds (default: the example's, {EXAMPLE.t_end:g})")
    parser.add_argument("--dt", type=float, default=EXAMPLE.dt,
                        help=f"RK4 step in seconds (default: the example's, {EXAMPLE.dt:g})")
    args = parser.parse_args(argv)

    # ------------------------------------------------------------------ Parameters
    # The library's values (spec §11.1); change one here, by spec name, e.g. {"K": 5.0, "tau": 0.05}.
    overrides: dict = {}
    params = resolve_parameters(EXAMPLE, overrides)  # defaults updated by overrides; unknown names raise
    print(EXAMPLE.description)
    print_parameters(params, overrides)

    # ------------------------------------------------------------------ Plant
    # (89): x_1dot = g_1 x_2 - x_1/(1 + x_1^4) + d_1(t)
    #       x_2dot = 7 u(t - tau)/(15 + tanh(1 + x_1)) - x_2 exp(-x_1^2) + d_2(t),   y = x_1
    # Exact tracking of y_r = cos t (plant inversion, spec R19) against the actuator range:
    print(reference_feasibility("example1", params, args.T).summary)

    # ------------------------------------------------------------------ Observer
    # (90): Xhatdot_1 = Xhat_2 + W_1^T S_1(y, Xhat_2) + k_1 (y - Xhat_1)
    #       Xhatdot_2 = W_H^T S_H(y, Xhat_2) u(t - tau) + W_2^T S_2(y, Xhat_2) + k_2 (y - Xhat_1)
    k_1, k_2 = params["k_1"], params["k_2"]
    poly = observer_polynomial_check([k_1, k_2])
    print(f"observer polynomial s^2 + {k_1:g} s + {k_2:g}: roots "
          f"{[round(r.real, 3) for r in poly.roots]}, Hurwitz = {poly.hurwitz}")

    # ------------------------------------------------------------------ Controller
    # alpha_1 = N(zeta) (C_1 z_1 + 5 z_1 + W_S1^T S_S1(y) - ydot_r) (93), zetadot = z_1 beta_1 / K (94),
    # pi_2 omegadot_2 + omega_2 = alpha_1 (92), v from (91) with (Wdot_H^T S_H) I in C_H (R7),
    # lambda from (63)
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
    figures = report.write_example_figures(result, args.out, "example1", u_min=params["u_min"],
                                           u_max=params["u_max"])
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
