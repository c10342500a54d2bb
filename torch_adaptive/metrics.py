"""Per-plant metrics of spec §9 plus IAE, ISE, ITAE of z_1, accumulated online on the grid t_k = k dt.

Memory is O(B): each step updates running sums from the stage-1 signals of that step. A plant's
metrics stop at its divergence step; a metric with no samples is NaN, never 0.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

METRIC_KEYS = (
    "bounded", "t_div", "rms_z1", "max_z1", "rms_z1_late", "z1_final", "int_abs_u", "int_u2", "tv_u",
    "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "frac_sat", "peak_obs_err", "rms_obs_err_tr",
    "peak_v", "peak_lam", "iae_z1", "ise_z1", "itae_z1",
)


class OnlineMetrics:
    """Running sums for the metrics of §9 (signals missing from a system are left out).

    Args:
        batch: B. dt: the grid step. t_end: T. transient: T_tr ("after the transient": t_k >= T_tr).
        late_fraction: rms_z1_late uses t_k >= late_fraction * T (0.75).
    """

    def __init__(self, batch: int, dt: float, t_end: float, transient: float, dtype: torch.dtype,
                 device=None, late_fraction: float = 0.75) -> None:
        self.dt, self.t_end, self.transient = dt, t_end, transient
        self.late_start = late_fraction * t_end
        z = lambda: torch.zeros(batch, dtype=dtype, device=device)  # noqa: E731
        self.sums = {k: z() for k in ("sq_z1", "n_tr", "max_z1", "sq_late", "n_late", "int_abs_u", "int_u2",
                                      "tv_u", "n_sign_N", "peak_zeta", "n_sign_N2", "peak_zeta2", "n_sat", "n",
                                      "peak_obs", "sq_obs", "peak_v", "peak_lam", "iae", "ise", "itae")}
        self.z1_final = torch.full((batch,), math.nan, dtype=dtype, device=device)
        self.prev: dict[str, Tensor] | None = None
        self.last_sign = {"nussbaum": z(), "nussbaum2": z()}
        self.present: set[str] = set()

    def update(self, t: float, signals: dict[str, Tensor], active: Tensor) -> None:
        """Add grid point t_k (signals at stage 1); ``active`` (B,) masks diverged plants."""
        S, a = self.sums, active.to(self.z1_final.dtype)
        self.present.update(signals)
        prev = self.prev
        both = a if prev is None else a * prev["_active"]

        def add(key, value, mask=a):
            S[key] += torch.where(mask > 0, value, torch.zeros_like(value))

        def peak(key, value):
            S[key] = torch.where(a > 0, torch.maximum(S[key], value), S[key])

        if "z1" in signals:
            z1 = signals["z1"]
            if t >= self.transient - 1e-12:
                add("sq_z1", z1**2)
                add("n_tr", torch.ones_like(z1))
                peak("max_z1", z1.abs())
            if t >= self.late_start - 1e-12:
                add("sq_late", z1**2)
                add("n_late", torch.ones_like(z1))
            self.z1_final = torch.where(a > 0, z1, self.z1_final)
            if prev is not None:  # trapezoid on the grid
                p = prev["z1"]
                add("iae", 0.5 * self.dt * (p.abs() + z1.abs()), both)
                add("ise", 0.5 * self.dt * (p**2 + z1**2), both)
                add("itae", 0.5 * self.dt * ((t - self.dt) * p.abs() + t * z1.abs()), both)
        if "u" in signals:
            u = signals["u"]
            add("n", torch.ones_like(u))
            if prev is not None:
                p = prev["u"]
                add("int_abs_u", 0.5 * self.dt * (p.abs() + u.abs()), both)
                add("int_u2", 0.5 * self.dt * (p**2 + u**2), both)
                add("tv_u", (u - p).abs(), both)
            if "v" in signals:
                add("n_sat", (u != signals["v"]).to(u.dtype))
                peak("peak_v", signals["v"].abs())
        for gain_key, count_key, zeta_key, peak_key in (("nussbaum", "n_sign_N", "zeta", "peak_zeta"),
                                                         ("nussbaum2", "n_sign_N2", "zeta2", "peak_zeta2")):
            if gain_key in signals:
                sign = torch.sign(signals[gain_key])
                last = self.last_sign[gain_key]
                changed = (sign != 0) & (last != 0) & (sign != last)
                add(count_key, changed.to(sign.dtype))
                self.last_sign[gain_key] = torch.where((sign != 0) & (a > 0), sign, last)
            if zeta_key in signals:
                peak(peak_key, signals[zeta_key].abs())
        if "lambda" in signals:
            peak("peak_lam", signals["lambda"].abs())
        if "obs_err" in signals:
            err = signals["obs_err"]
            peak("peak_obs", err)
            if t >= self.transient - 1e-12:
                add("sq_obs", err**2)
        keep = ("z1", "u")
        self.prev = {k: signals[k] for k in keep if k in signals}
        self.prev["_active"] = a

    def result(self, bounded: Tensor, t_div: Tensor) -> dict[str, Tensor]:
        """The metrics, (B,) each, keyed as in :data:`METRIC_KEYS` (those the signals allow)."""
        S = self.sums

        def ratio(num, den):
            return torch.where(den > 0, num / torch.clamp(den, min=1), torch.full_like(num, math.nan))

        out = {"bounded": bounded.to(S["n"].dtype), "t_div": t_div}
        if "z1" in self.present:
            out.update(rms_z1=torch.sqrt(ratio(S["sq_z1"], S["n_tr"])),
                       max_z1=torch.where(S["n_tr"] > 0, S["max_z1"], torch.full_like(S["n"], math.nan)),
                       rms_z1_late=torch.sqrt(ratio(S["sq_late"], S["n_late"])), z1_final=self.z1_final,
                       iae_z1=S["iae"], ise_z1=S["ise"], itae_z1=S["itae"])
        if "u" in self.present:
            out.update(int_abs_u=S["int_abs_u"], int_u2=S["int_u2"], tv_u=S["tv_u"])
            if "v" in self.present:
                out.update(frac_sat=ratio(S["n_sat"], S["n"]), peak_v=S["peak_v"])
        if "nussbaum" in self.present:
            out.update(n_sign_N=S["n_sign_N"], peak_zeta=S["peak_zeta"])
            out.update(n_sign_N2=S["n_sign_N2"], peak_zeta2=S["peak_zeta2"])
        if "lambda" in self.present:
            out["peak_lam"] = S["peak_lam"]
        if "obs_err" in self.present:
            out.update(peak_obs_err=S["peak_obs"], rms_obs_err_tr=torch.sqrt(ratio(S["sq_obs"], S["n_tr"])))
        return out
