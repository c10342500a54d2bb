"""``torch-adaptive check``: print the design checks of the paper's design procedure (after eq. (88)).

    torch-adaptive check {example1,example2} [--set NAME=VALUE ...] [--config FILE] [--dt DT] [--Q q]
                         [--g-bar G] [--max-pole P] [--strict] [--out DIR]

Step 1 (observer polynomial Hurwitz), step 2 (inequality (76) has P > 0, and an observer gain for
which it has one, if any), step 3 (the networks),
step 4 (the guideline inequalities), the RK4 step against the filters and the observer poles, and
the input that exact tracking of the reference needs. The logic is in
:mod:`torch_adaptive.design._design_checks`; this module only prints (and with ``--out DIR`` writes the same
report as ``DIR/check.md``, :mod:`torch_adaptive.studies._check_report`). Exit status 0 (with ``--strict``: 1
if step 1, 2 or 4 fails).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from . import add_example_argument, add_parameter_arguments, check_output_dir, positive_float, resolve_run

if TYPE_CHECKING:
    import numpy as np


def register(subparsers) -> None:
    """Add the ``check`` parser."""
    parser = subparsers.add_parser("check", help="print the design checks (steps 1-4 after eq. (88))",
                                   description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    add_example_argument(parser)
    add_parameter_arguments(parser)
    parser.add_argument("--dt", type=positive_float, default=None, help="step to check (default: the "
                                                                        "example's)")
    parser.add_argument("--Q", dest="q", type=positive_float, default=1.0, metavar="q",
                        help="Q = q I in inequality (76) (default 1)")
    parser.add_argument("--g-bar", dest="g_bar", type=positive_float, default=None,
                        help="gbar', the bound on |g'| in (76) (default: |g'| of the nominal plant)")
    parser.add_argument("--max-pole", dest="max_pole", type=positive_float, default=None, metavar="P",
                        help="bound |p| <= P on the observer poles in the search for a gain satisfying (76) "
                             "(default: the fastest pole of the given gains)")
    parser.add_argument("--strict", action="store_true", help="exit 1 if step 1, 2 or 4 fails")
    parser.add_argument("--out", default=None, metavar="DIR", help="also write the report as DIR/check.md")
    parser.set_defaults(func=run)


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _fmt_complex(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{z.imag:+.4g}j"


def _matrix(M: np.ndarray) -> str:
    return "[" + "; ".join(" ".join(f"{v: .6g}" for v in row) for row in M) + "]"


def format_report(report) -> str:
    """The printed form of a :class:`~torch_adaptive.design._design_checks.DesignReport`."""
    from ..studies._check_report import polynomial_text

    lines = []
    obs, lmi = report.observer, report.lmi
    lines.append(f"Design checks for {report.example} (design procedure after eq. (88) of the paper)")
    lines.append("")
    lines.append(f"Step 1: observer polynomial {polynomial_text(obs.gains)}  (eq. (16))")
    lines.append("  roots: " + ", ".join(_fmt_complex(r) for r in obs.roots))
    lines.append(f"  all k_i > 0: {'yes' if obs.positive else 'no'};  Hurwitz: "
                 f"{'yes' if obs.hurwitz else 'no'}"
                 f"  -> {_verdict(obs.passed)}")
    lines.append("")
    lines.append("Step 2: inequality (76)  A^T P + P A + 3(4/3 + u_m) P P + (gbar'^2/4) I <= -Q,  P = P^T > "
                 "0")
    lines.append(f"  u_m = {lmi.u_m:g}, c = 3(4/3 + u_m) = {lmi.quad_coeff:g}, gbar' = {lmi.g_bar:g}, Q = "
                 f"{lmi.q:g} I")
    lines.append(f"  method: {lmi.method}")
    if not obs.hurwitz:
        lines.append("  A is not Hurwitz: A^T P + P A < 0 has no P > 0, so (76) is infeasible")
    else:
        lines.append(f"  ||(Q + gbar'^2/4 I)^(1/2) (sI - A)^(-1) sqrt(c)||_inf = {lmi.hinf_norm:.4g} "
                     f"(at w = {lmi.peak_frequency:.3g}); (76) solvable iff < 1")
        eigs = ", ".join(_fmt_complex(e) for e in lmi.hamiltonian_eigenvalues)
        lines.append(f"  Hamiltonian eigenvalues: {eigs}")
    if lmi.feasible:
        lines.append(f"  P = {_matrix(lmi.P)}")
        lines.append("  eig(P) = " + ", ".join(f"{v:.6g}" for v in lmi.P_eigenvalues)
                     + f";  max eig(A^T P + P A + c P P + gbar'^2/4 I + Q) = {lmi.residual_max_eig:.3g} (<= "
                       "0)")
    else:
        lines.append(f"  no P > 0 satisfies (76) with Q = {lmi.q:g} I")
    if obs.hurwitz:
        if lmi.hinf_norm_q0 < 1:
            lines.append(f"  for Q -> 0 the norm is {lmi.hinf_norm_q0:.4g} < 1: (76) is solvable for Q = q I "
                         f"with q < {lmi.q_max:.4g}")
        else:
            lines.append(f"  for Q -> 0 the norm is {lmi.hinf_norm_q0:.4g} >= 1: (76) has no solution for "
                         "any Q > 0")
    lines.append(f"  gain-independent lower bound gbar' sqrt(c)/2 = {lmi.gain_free_bound:.4g}"
                 + (" >= 1: no observer gain k can make (76) solvable" if lmi.gain_free_bound >= 1 else
                    " < 1 (other observer gains may help)"))
    found = getattr(report, "feasible_gain", None)
    if found is not None:
        lines.extend(format_feasible_gain(found))
    lines.append(f"  -> {_verdict(lmi.feasible)}")
    lines.append("")
    lines.append("Step 3: RBF networks (8) (spec §2)")
    lines.append(_indent(report.networks.to_markdown(index=False, tablefmt="simple")))
    lines.append("")
    g = report.guidelines
    lines.append("Step 4: guideline inequalities (spec R27; u_m = max(|u_min|, |u_max|), R2)")
    columns = ["guideline", "lhs", "relation", "rhs", "result", "detail"]
    shown = g.assign(result=g["passed"].map(_verdict))[columns]
    lines.append(_indent(shown.to_markdown(index=False, tablefmt="simple", floatfmt=".4g")))
    failed = int((~g["passed"]).sum())
    lines.append(f"  -> {_verdict(failed == 0)} ({failed} of {len(g)} violated)")
    lines.append("")
    lines.append(f"Numerics: RK4 step dt = {report.dt:g} against the fast linear modes")
    s = report.step_sizes
    columns = ["mode", "quantity", "value", "limit", "result", "note"]
    shown = s.assign(result=s["passed"].map(_verdict))[columns]
    lines.append(_indent(shown.to_markdown(index=False, tablefmt="simple", floatfmt=".4g")))
    if report.reference is not None:
        lines.append("")
        lines.append("Reference against the actuator range")
        lines.append("  " + report.reference.summary)
    lines.append("")
    lines.append(f"Summary: step 1 {_verdict(obs.passed)}, step 2 {_verdict(lmi.feasible)}, "
                 f"step 4 {_verdict(failed == 0)}")
    return "\n".join(lines)


def format_feasible_gain(found) -> list[str]:
    """The lines for a :class:`~torch_adaptive.design._design_checks.FeasibleGain` (under step 2)."""
    if not found.feasible:
        return [f"  no observer gain satisfies (76): {found.reason}"]
    k = ", ".join(f"{v:.4g}" for v in found.observer_gain)
    lines = [f"  a gain for which (76) holds: k = ({k}), norm {found.hinf_norm_q0:.4g}, feasible for Q = qI "
             f"with q < {found.q_max:.4g}"]
    poles = ", ".join(_fmt_complex(r) for r in found.poles)
    note = f"    (poles {poles}; searched |p| <= {found.max_pole:.4g}"
    if found.order == 2:
        note += (f"; no gain does better than gbar' sqrt(c)/2 = {found.norm_lower_bound:.4g}, q < "
                 f"{found.q_sup:.4g}, approached as the poles go to infinity")
    lines.append(note + ")")
    check = found.check
    if check.feasible and check.P is not None:
        lines.append(f"    with it and Q = {check.q:.4g} I: P = {_matrix(check.P)}, eig(P) = "
                     + ", ".join(f"{v:.4g}" for v in check.P_eigenvalues)
                     + f", max eig(A^T P + P A + c P P + gbar'^2/4 I + Q) = {check.residual_max_eig:.2g}")
    return lines


def _indent(text: str, prefix: str = "  ") -> str:
    return "\n".join(prefix + line for line in text.splitlines())


def check_limits(actuator) -> None:
    """The inputs every design needs, checked as ``simulate`` checks them: the actuator range (2) (u_min <
    u_max) and the input delay (tau > 0). What the design checks judge (gains, guidelines) is reported, not
    refused.

    Args:
        actuator: the :class:`~torch_adaptive.design._parameters.ActuatorParameters` of the run.

    Raises:
        ValueError: naming the parameter.
    """
    import torch

    from ..control._actuator import as_limits
    from ..systems._delays import ConstantDelay

    as_limits(actuator.u_min, actuator.u_max, 1, torch.float64)  # (2)
    ConstantDelay(actuator.delay, 1, torch.float64)  # tau > 0


def run(args: argparse.Namespace) -> int:
    """Resolve the parameters, run the checks, print them."""
    from ..design._design_checks import run_design_checks

    out = check_output_dir(args.out) if getattr(args, "out", None) is not None else None  # before any work
    setup = resolve_run(args)
    params = setup.params  # validated once, in resolve_run (design._examples.resolve_config)
    check_limits(params.actuator)
    report = run_design_checks(setup.example, params, dt=setup.dt, q=args.q, g_bar=args.g_bar,
                               max_pole=getattr(args, "max_pole", None))
    print(format_report(report))
    if out is not None:
        from ..studies._check_report import write_check_markdown

        print(f"wrote {write_check_markdown(report, out)}")
    if getattr(args, "strict", False) and not report.passed:
        return 1
    return 0
