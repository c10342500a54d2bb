"""The design checks as Markdown: ``check.md``, written by ``torch-adaptive check --out DIR``.

The same content as the printed report (:mod:`torch_adaptive.commands.check`), laid out for reading: a verdict
table first (steps 1, 2 and 4 of the design procedure after eq. (88), and the RK4 step), then one section a
step, the tables as Markdown tables with 4 significant digits. The equations are those of
docs/method.md#controller.
"""

from __future__ import annotations

from pathlib import Path

from ._table_text import method_reference


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _complex(z: complex) -> str:
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{z.imag:+.4g}j"


def polynomial_text(gains) -> str:
    """The observer polynomial s^n + k_1 s^(n-1) + ... + k_n of the gains (eq. (16)), as text."""
    n = len(gains)
    terms = [f"s^{n}"]
    for i, k in enumerate(gains, start=1):
        power = n - i
        terms.append(f"{k:g}" + (f" s^{power}" if power > 1 else " s" if power == 1 else ""))
    return " + ".join(terms)


def _matrix(M) -> str:
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in M) + "]"


def _escape(text) -> str:
    """A table cell: '|' would end it."""
    return str(text).replace("|", "\\|")


def _table(frame, columns) -> str:
    from pandas.api.types import is_numeric_dtype

    shown = frame[list(columns)].copy()
    for column in shown.columns:
        if not is_numeric_dtype(shown[column]):
            shown[column] = shown[column].map(_escape)
    return shown.to_markdown(index=False, floatfmt=".4g")


def check_markdown(report, folder=None) -> str:
    """The Markdown of a :class:`~torch_adaptive.design._design_checks.DesignReport` (``folder``: where it is
    written, for the relative link to docs/method.md)."""
    obs, lmi, guidelines, steps = report.observer, report.lmi, report.guidelines, report.step_sizes
    violated = int((~guidelines["passed"]).sum())
    numerics_ok = bool(steps["passed"].all())
    lines = [
        f"# Design checks: {report.example}",
        "",
        f"The design procedure after eq. (88) of the paper, for {report.example} at dt = {report.dt:g} with "
        f"Q = {lmi.q:g} I and gbar' = {lmi.g_bar:g} in (76); the equations: "
        f"{method_reference('controller', folder)}. Steps 1, 2 and 4 are the paper's; the RK4 step and the "
        "reference are reported, not required.",
        "",
        "| step | check | result |",
        "|:--|:--|:--|",
        f"| 1 | observer polynomial {polynomial_text(obs.gains)} Hurwitz, every k_i > 0 (16) "
        f"| {_verdict(obs.passed)} |",
        f"| 2 | inequality (76) has P = P^T > 0 | {_verdict(lmi.feasible)} |",
        f"| 4 | guideline inequalities: {violated} of {len(guidelines)} violated | {_verdict(violated == 0)} |",
        f"| numerics | RK4 step dt = {report.dt:g} against the fast linear modes | {_verdict(numerics_ok)} |",
        "",
        "## Step 1: observer polynomial (16)",
        "",
        f"- {polynomial_text(obs.gains)}: roots {', '.join(_complex(r) for r in obs.roots)}",
        f"- all k_i > 0: {'yes' if obs.positive else 'no'}; Hurwitz: {'yes' if obs.hurwitz else 'no'}",
        "",
        "## Step 2: inequality (76)",
        "",
        "A^T P + P A + 3(4/3 + u_m) P P + (gbar'^2/4) I <= -Q, P = P^T > 0, with "
        f"u_m = {lmi.u_m:g}, c = 3(4/3 + u_m) = {lmi.quad_coeff:g}, gbar' = {lmi.g_bar:g}, Q = {lmi.q:g} I.",
        "",
    ]
    if not obs.hurwitz:
        lines.append("- A is not Hurwitz: A^T P + P A < 0 has no P > 0, so (76) is infeasible")
    else:
        lines.append(f"- bounded-real norm ||(Q + gbar'^2/4 I)^(1/2) (sI - A)^(-1) sqrt(c)||_inf = "
                     f"{lmi.hinf_norm:.4g} (at w = {lmi.peak_frequency:.3g}); (76) is solvable iff it is < 1")
    if lmi.feasible:
        lines.append(f"- P = {_matrix(lmi.P)}, eig(P) = " + ", ".join(f"{v:.4g}" for v in lmi.P_eigenvalues)
                     + f"; max eig(A^T P + P A + c P P + gbar'^2/4 I + Q) = {lmi.residual_max_eig:.3g} (<= 0)")
    else:
        lines.append(f"- no P > 0 satisfies (76) with Q = {lmi.q:g} I")
    if obs.hurwitz:
        lines.append(f"- for Q -> 0 the norm is {lmi.hinf_norm_q0:.4g}: "
                     + (f"(76) is solvable for Q = q I with q < {lmi.q_max:.4g}" if lmi.hinf_norm_q0 < 1
                        else "(76) has no solution for any Q > 0"))
    lines.append(f"- gain-independent lower bound gbar' sqrt(c)/2 = {lmi.gain_free_bound:.4g}"
                 + (": no observer gain k can make (76) solvable" if lmi.gain_free_bound >= 1
                    else " < 1: other observer gains may help"))
    found = getattr(report, "feasible_gain", None)
    if found is not None:
        if found.feasible:
            gain = ", ".join(f"{v:.4g}" for v in found.observer_gain)
            lines.append(f"- an observer gain for which (76) holds: k = ({gain}), poles "
                         f"{', '.join(_complex(p) for p in found.poles)}, feasible for Q = q I with q < "
                         f"{found.q_max:.4g} (searched |p| <= {found.max_pole:.4g})")
        else:
            lines.append(f"- no observer gain satisfies (76): {found.reason}")
    lines += [f"- method: {lmi.method}", "",
              "## Step 3: RBF networks (8)", "",
              _table(report.networks, report.networks.columns), "",
              "## Step 4: guideline inequalities", "",
              "u_m = max(|u_min|, |u_max|).", "",
              _table(guidelines.assign(result=guidelines["passed"].map(_verdict)),
                     ["guideline", "lhs", "relation", "rhs", "result", "detail"]), "",
              f"## Numerics: RK4 step dt = {report.dt:g}", "",
              _table(steps.assign(result=steps["passed"].map(_verdict)),
                     ["mode", "quantity", "value", "limit", "result", "note"]), ""]
    if report.reference is not None:
        lines += ["## Reference against the actuator range", "", report.reference.summary, ""]
    return "\n".join(lines)


def write_check_markdown(report, out) -> Path:
    """Write ``out/check.md`` (atomically) and return its path."""
    from ._sweep import _write_text_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "check.md"
    _write_text_atomic(check_markdown(report, out), path)
    return path
