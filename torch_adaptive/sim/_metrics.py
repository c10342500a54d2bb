"""Per-plant metrics of spec §9 plus IAE, ISE, ITAE of z_1, accumulated online on the grid t_k = k dt.

Memory is O(B): each step updates running sums from the stage-1 signals of that step. A plant's
metrics stop at its divergence step; a metric with no samples is NaN, never 0.

The accumulation is a pure function of tensors (:func:`metric_update`), so the same code runs in the
eager loop and inside a compiled multi-step kernel. Times are relative to the run's start (a second,
warm-started ``simulate`` call measures its windows from its own start). Integrals use the trapezoid
rule on the grid (spec §9, normative since 2026-12-15: rms_z1, rms_z1_late and rms_obs_err_tr are
sqrt(trapezoid integral / window length)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

METRIC_KEYS = (
    "bounded", "t_div", "rms_z1", "max_z1", "rms_z1_late", "z1_final", "int_abs_u", "int_u2", "tv_u",
    "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "frac_sat", "peak_obs_err", "rms_obs_err_tr",
    "peak_v", "peak_lam", "iae_z1", "ise_z1", "itae_z1",
)
# signals the metrics read (a system may lack some: their metrics are then absent)
METRIC_SIGNALS = ("z1", "u", "v", "nussbaum", "nussbaum2", "zeta", "zeta2", "lambda", "obs_err")
_GAINS = (("nussbaum", "n_sign_N", "zeta", "peak_zeta"), ("nussbaum2", "n_sign_N2", "zeta2", "peak_zeta2"))
_EPS = 1e-12


@dataclass(frozen=True)
class MetricWindows:
    """The run's constants: grid step and windows, in time since the run's start.

    Attributes:
        dt: grid step. transient: T_tr ("after the transient": t_k >= T_tr). late_start: 0.75 T.
        present: the metric signals the system produces (fixes the accumulator's keys).
    """

    dt: float
    transient: float
    late_start: float
    present: tuple[str, ...]


def metric_state(batch: int, windows: MetricWindows, dtype: torch.dtype, device=None) -> dict[str, Tensor]:
    """The accumulator before the first grid point: (B,) tensors keyed by name."""
    p = windows.present
    keys = ["n", "started"]
    if "z1" in p:
        keys += ["sq_z1", "span_tr", "n_tr", "max_z1", "sq_late", "span_late", "z1_final", "iae", "ise", "itae",
                 "prev_z1"]
    if "u" in p:
        keys += ["int_abs_u", "int_u2", "tv_u", "prev_u"]
        if "v" in p:
            keys += ["n_sat", "peak_v"]
    for gain, count, zeta, peak in _GAINS:
        if gain in p:
            keys += [count, f"last_sign_{gain}"]
        if zeta in p:
            keys += [peak]
    if "lambda" in p:
        keys += ["peak_lam"]
    if "obs_err" in p:
        keys += ["peak_obs", "sq_obs", "prev_obs"]
    state = {k: torch.zeros(batch, dtype=dtype, device=device) for k in keys}
    if "z1" in p:
        state["z1_final"] = torch.full((batch,), math.nan, dtype=dtype, device=device)
    return state


def metric_update(state: dict[str, Tensor], signals: dict[str, Tensor], t: Tensor, active: Tensor,
                  windows: MetricWindows) -> dict[str, Tensor]:
    """Add grid point t_k (time since the run's start, 0-d tensor) from stage-1 signals; pure.

    ``active`` (B,) bool masks diverged plants: their sums stop. An interval [t_{k-1}, t_k] enters a
    trapezoid sum when the plant was active at both ends (``started`` marks that t_{k-1} was seen).
    """
    S = dict(state)
    dt = windows.dt
    a = active
    both = a & (S["started"] > 0)  # the interval ending at t_k has both end points
    zero = torch.zeros_like(S["n"])

    def add(key, value, mask=a):
        S[key] = S[key] + torch.where(mask, value, zero)

    def peak(key, value):
        S[key] = torch.where(a, torch.maximum(S[key], value), S[key])

    t_prev = t - dt
    after_tr = t >= windows.transient - _EPS  # grid point in [T_tr, T]
    interval_tr = both & (t_prev >= windows.transient - _EPS)  # interval inside [T_tr, T]
    interval_late = both & (t_prev >= windows.late_start - _EPS)
    ones = torch.ones_like(zero)
    if "z1" in signals:
        z1, p = signals["z1"], S["prev_z1"]
        add("sq_z1", 0.5 * dt * (p**2 + z1**2), interval_tr)  # trapezoid of z_1^2 over [T_tr, T] (§9)
        add("span_tr", dt * ones, interval_tr)
        add("n_tr", ones, a & after_tr)
        S["max_z1"] = torch.where(a & after_tr, torch.maximum(S["max_z1"], z1.abs()), S["max_z1"])
        add("sq_late", 0.5 * dt * (p**2 + z1**2), interval_late)  # over [0.75 T, T]
        add("span_late", dt * ones, interval_late)
        S["z1_final"] = torch.where(a, z1, S["z1_final"])
        add("iae", 0.5 * dt * (p.abs() + z1.abs()), both)
        add("ise", 0.5 * dt * (p**2 + z1**2), both)
        add("itae", 0.5 * dt * (t_prev * p.abs() + t * z1.abs()), both)
        S["prev_z1"] = torch.where(a, z1, p)
    if "u" in signals:
        u, p = signals["u"], S["prev_u"]
        add("int_abs_u", 0.5 * dt * (p.abs() + u.abs()), both)  # trapezoid over [0, T]
        add("int_u2", 0.5 * dt * (p**2 + u**2), both)
        add("tv_u", (u - p).abs(), both)  # total variation
        S["prev_u"] = torch.where(a, u, p)
        if "v" in signals:
            add("n_sat", (u != signals["v"]).to(u.dtype))  # saturated grid points
            peak("peak_v", signals["v"].abs())
    for gain, count, zeta, peak_key in _GAINS:
        if gain in signals:
            sign = torch.sign(signals[gain])
            last = S[f"last_sign_{gain}"]
            changed = (sign != 0) & (last != 0) & (sign != last)  # exact zeros skipped (§9)
            add(count, changed.to(sign.dtype))
            S[f"last_sign_{gain}"] = torch.where((sign != 0) & a, sign, last)
        if zeta in signals:
            peak(peak_key, signals[zeta].abs())
    if "lambda" in signals:
        peak("peak_lam", signals["lambda"].abs())
    if "obs_err" in signals:
        err, p = signals["obs_err"], S["prev_obs"]
        peak("peak_obs", err)
        add("sq_obs", 0.5 * dt * (p**2 + err**2), interval_tr)  # trapezoid over [T_tr, T]
        S["prev_obs"] = torch.where(a, err, p)
    add("n", ones)
    S["started"] = torch.where(a, ones, S["started"])
    return S


def metric_result(state: dict[str, Tensor], windows: MetricWindows, bounded: Tensor,
                  t_div: Tensor) -> dict[str, Tensor]:
    """The metrics, (B,) each, keyed as in :data:`METRIC_KEYS` (those the signals allow)."""
    S, p = state, windows.present
    nan = torch.full_like(S["n"], math.nan)

    def ratio(num, den):
        return torch.where(den > 0, num / torch.clamp(den, min=_EPS), nan)

    out = {"bounded": bounded.to(S["n"].dtype), "t_div": t_div}
    if "z1" in p:
        out.update(rms_z1=torch.sqrt(ratio(S["sq_z1"], S["span_tr"])),
                   max_z1=torch.where(S["n_tr"] > 0, S["max_z1"], nan),
                   rms_z1_late=torch.sqrt(ratio(S["sq_late"], S["span_late"])), z1_final=S["z1_final"],
                   iae_z1=S["iae"], ise_z1=S["ise"], itae_z1=S["itae"])
    if "u" in p:
        out.update(int_abs_u=S["int_abs_u"], int_u2=S["int_u2"], tv_u=S["tv_u"])
        if "v" in p:
            out.update(frac_sat=ratio(S["n_sat"], S["n"]), peak_v=S["peak_v"])
    if "nussbaum" in p:
        out.update(n_sign_N=S["n_sign_N"], peak_zeta=S.get("peak_zeta", nan))
        # not applicable (NaN) for designs without a second Nussbaum state (spec §8(c), §9)
        out.update(n_sign_N2=S.get("n_sign_N2", nan), peak_zeta2=S.get("peak_zeta2", nan))
    if "lambda" in p:
        out["peak_lam"] = S["peak_lam"]
    if "obs_err" in p:
        out.update(peak_obs_err=S["peak_obs"], rms_obs_err_tr=torch.sqrt(ratio(S["sq_obs"], S["span_tr"])))
    return out


class OnlineMetrics:
    """Running sums for the metrics of §9 (signals missing from a system are left out).

    A thin stateful wrapper of :func:`metric_update` for the eager loops.

    Args:
        batch: B. dt: the grid step. t_end: T. transient: T_tr ("after the transient": t_k >= T_tr).
        late_fraction: rms_z1_late uses t_k >= late_fraction * T (0.75).
    """

    def __init__(self, batch: int, dt: float, t_end: float, transient: float, dtype: torch.dtype,
                 device=None, late_fraction: float = 0.75) -> None:
        self.batch, self.dtype, self.device = batch, dtype, device
        self.dt, self.t_end, self.transient = dt, t_end, transient
        self.late_start = late_fraction * t_end
        self.windows: MetricWindows | None = None
        self.state: dict[str, Tensor] | None = None

    def start(self, present) -> None:
        """Fix the accumulated signals (the first grid point's signal names)."""
        present = tuple(name for name in METRIC_SIGNALS if name in present)
        self.windows = MetricWindows(self.dt, self.transient, self.late_start, present)
        self.state = metric_state(self.batch, self.windows, self.dtype, self.device)

    def update(self, t: float, signals: dict[str, Tensor], active: Tensor) -> None:
        """Add grid point t_k (time since the run's start) from stage-1 signals; ``active`` (B,) bool."""
        if self.state is None:
            self.start(signals)
        used = {k: signals[k] for k in self.windows.present}
        t_k = torch.tensor(t, dtype=self.dtype, device=self.device)
        self.state = metric_update(self.state, used, t_k, active.to(torch.bool), self.windows)

    def result(self, bounded: Tensor, t_div: Tensor) -> dict[str, Tensor]:
        """The metrics, (B,) each, keyed as in :data:`METRIC_KEYS` (those the signals allow)."""
        if self.state is None:
            self.start(())
        return metric_result(self.state, self.windows, bounded, t_div)
