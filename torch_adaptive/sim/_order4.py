"""The order-4 scheme of spec §7 ("An order-4 scheme", normative since 2026-12-18): ``history="cubic_v"``.

Three changes to the earlier scheme (``history="linear_u"``), each removing a second-order term:

1. the queue stores the designed control v at the grid points (the stage-1 value of each step) and a stage
   at time t reads u(t - tau) = sat(vtilde(t - tau)), vtilde the 4-point cubic Lagrange interpolant
   (:func:`~torch_adaptive.sim._history.read_history_v`); s = 0 is a known discontinuity (u_pre for s < 0);
   v_k is a node for stages 2-4 of step k, never for its stage 1;
2. with ``events=True`` (fused path), each plant's step is split at its events: t - tau(t) = 0 and the
   crossings of u_min/u_max by v (the cubic through the step's stage values) and by the delayed argument (the
   history cubic), :mod:`torch_adaptive.sim._events`; the batch runs max_b m_b + 1 sub-steps, zero-length
   padded. ``sharp_crossings`` (default): a sub-step of a step with a crossing of v keeps one branch of sat on
   all its stages, t* Newton-corrected, unless the guard finds the branch astray (:func:`branch_astray`: at a
   stage the kept branch differs from sat(v) by more than half of u_max - u_min; the plant's step is then
   redone with plain sat, uncorrected); False: the literal reading, u = sat(stage v) on every stage. Without
   events the fused eager path still splits at the known discontinuities (t - tau(t) = 0, t_s + tau), the
   torchdiffeq and compiled paths cannot (:func:`make_order4_step`);
3. the integral metrics rms_z1, rms_z1_late, int_u2, int_abs_u and rms_obs_err_tr are quadrature states
   integrated through the same Runge-Kutta stages, each switched on by step index at its window's start
   (a grid point); they take no part in the divergence test. tv_u takes the extremum correction, and so do
   the grid maxima (max_z1, peak_zeta, peak_v, peak_lam, peak_obs_err: the extremum of the cubic through the
   neighbouring samples, :func:`refine_peaks`; a plant that diverges gets its last centre refined with the
   stencils shifted inwards, as at the end of a run).

``break_at_load_step`` (default): a piecewise-constant disturbance's jump t_s is a known discontinuity of the v
history like s = 0 (stencils never straddle it; with events a step is split at t - tau(t) = t_s). These two
options are not in spec §7; the numpy reference (tests/reference/spec_reference.py) has both, by these names,
and shows the literal reading is not order 4.

The quadrature states ride in the metric accumulator (keys :data:`QUADRATURE_KEYS`), so the fused step keeps
the interface of ``_step.make_step``.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from ._carry import StepCarry
from ._events import EVENT_TOLERANCE, _stationary_points, cubic, cubic_roots, merge_tagged, newton_coefficients
from ._history import DelayLine, history_stencil, read_history_v, stencil_bounds, step_side
from ._metrics import OnlineMetrics
from ._tableau import Tableau

HISTORY_SCHEMES = ("linear_u", "cubic_v")
# quadrature state -> (integrand signal, power, window): spec §9 via §7 item 3
QUADRATURE = {
    "quad_z1_tr": ("z1", 2, "transient"),  # int_{T_tr}^T z_1^2 dt
    "quad_z1_late": ("z1", 2, "late"),  # int_{0.75 T}^T z_1^2 dt
    "quad_u2": ("u", 2, "all"),  # int_0^T u^2 dt
    "quad_abs_u": ("u", 1, "all"),  # int_0^T |u| dt (|u| kinks where u crosses 0: lower order there)
    "quad_obs_tr": ("obs_err", 2, "transient"),  # int_{T_tr}^T (max_i |X_i - Xhat_i|)^2 dt (max: kinks)
}
QUADRATURE_KEYS = tuple(QUADRATURE)


@dataclass(frozen=True)
class QuadratureWindows:
    """Step indices at which the windowed quadrature states switch on (spec §7 item 3).

    Also the scheme's two options beyond the literal reading of spec §7 (they ride here so that the fused
    step's configuration keeps its fields):

    Attributes:
        transient_step: k_tr = T_tr / dt (whole), or steps + 1 for a transient beyond the horizon (empty: NaN).
        late_step: k_late = 0.75 T / dt (whole).
        keys: the quadrature states the system's signals allow.
        sharp_crossings: with events, a sub-step next to a crossing of v keeps one branch of sat on all its
            stages and t* gets one Newton correction (:func:`make_order4_step`).
        load_steps: per plant, the grid index k_s of a known discontinuity of the v history (Example 2's load
            step, ``break_at_load_step``; a large index where there is none), or None (no break).
    """

    transient_step: int
    late_step: int
    keys: tuple[str, ...]
    sharp_crossings: bool = False
    load_steps: tuple[float, ...] | None = None


def quadrature_windows(transient: float, t_end: float, dt: float, steps: int,
                       present: tuple[str, ...]) -> QuadratureWindows:
    """Validate the windows (grid points, else an error naming dt) and pick the states ``present`` allows."""

    def grid_index(x: float, what: str) -> int:
        n = round(x / dt)
        if abs(n * dt - x) > 1e-9 * max(1.0, abs(x)):
            raise ValueError(
                f"dt: {what} = {x:g} is not a grid point of dt = {dt:g} ({what}/dt = {x / dt:.6g}); the order-4 "
                f"scheme's quadrature-state metrics switch on by step index (spec §7 item 3): choose a dt "
                f"that divides {what}, or history='linear_u'")
        return int(n)

    keys = tuple(key for key, (signal, _, _) in QUADRATURE.items() if signal in present)
    windows = {QUADRATURE[key][2] for key in keys}  # only the windows in use must be grid points
    k_tr = steps + 1  # a transient beyond the horizon: an empty window (NaN)
    if "transient" in windows and transient <= t_end * (1 + 1e-12):
        k_tr = grid_index(transient, "transient (T_tr)")
    k_late = grid_index(0.75 * t_end, "0.75 t_end") if "late" in windows else steps + 1
    return QuadratureWindows(k_tr, k_late, keys)


DEFAULT_SHARP_CROSSINGS = True  # the options' defaults: those that reach order 4 (the literal reading: False)
DEFAULT_BREAK_AT_LOAD_STEP = True


def order4_windows(system, transient: float, t_end: float, dt: float, steps: int, present: tuple[str, ...], *,
                   sharp_crossings: bool, break_at_load_step: bool, discontinuity: str) -> QuadratureWindows:
    """:func:`quadrature_windows` with the scheme's options: the load-step break k_s = t_s / dt per plant where
    ``break_at_load_step``, the rule ``"step_start"`` and a jump 0 < t_s < T (else 2 steps + 8: no break)."""
    windows = quadrature_windows(transient, t_end, dt, steps, present)
    load = None
    jumps = system.discontinuities() if break_at_load_step and hasattr(system, "discontinuities") else None
    if jumps is not None and discontinuity == "step_start":
        t_s = jumps.detach().to(torch.float64).cpu().expand(system.batch)  # (B,), grid points (checked before)
        inside = (t_s > 0) & (t_s < t_end)
        load = tuple(float(x) for x in torch.where(inside, torch.round(t_s / dt), torch.full_like(t_s, 2 * steps + 8)))
    return replace(windows, sharp_crossings=bool(sharp_crossings), load_steps=load)


def load_break(windows: QuadratureWindows, dtype, device=None) -> Tensor | None:
    """k_s (B,) as a tensor, or None."""
    return None if windows.load_steps is None else torch.tensor(windows.load_steps, dtype=dtype, device=device)


def quadrature_state(batch: int, windows: QuadratureWindows, dtype, device=None) -> dict[str, Tensor]:
    """The quadrature states at t_0: zeros, (B,) each."""
    return {key: torch.zeros(batch, dtype=dtype, device=device) for key in windows.keys}


def integrands(signals: dict[str, Tensor], k: Tensor, windows: QuadratureWindows) -> list[Tensor]:
    """The quadrature states' integrands at one stage of step k (0-d), in ``windows.keys`` order, (B,) each."""
    on = {"all": None, "transient": k >= windows.transient_step, "late": k >= windows.late_step}
    out = []
    for key in windows.keys:
        signal, power, window = QUADRATURE[key]
        x = signals[signal]
        value = x * x if power == 2 else x.abs()
        if on[window] is not None:
            value = torch.where(on[window], value, torch.zeros_like(value))
        out.append(value)
    return out


def quadrature_metrics(metrics: dict[str, Tensor], grid_metrics: dict[str, Tensor], windows: QuadratureWindows,
                       samples: Tensor, dt: float) -> dict[str, Tensor]:
    """Replace the grid quadratures of ``grid_metrics`` by the quadrature states (spec §9 since 2026-12-18).

    ``samples`` (B,): grid points seen while the plant was bounded (its last valid index + 1); a window's
    length is (last - k_0) dt, NaN where empty.
    """
    out = dict(grid_metrics)
    last = samples - 1
    nan = torch.full_like(last, math.nan)

    def rms(key: str, first: int) -> Tensor:
        length = (last - first) * dt
        return torch.where(length > 0, torch.sqrt(metrics[key] / torch.where(length > 0, length, 1.0)), nan)

    if "quad_z1_tr" in metrics:
        out["rms_z1"] = rms("quad_z1_tr", windows.transient_step)
        out["rms_z1_late"] = rms("quad_z1_late", windows.late_step)
    if "quad_u2" in metrics:
        out["int_u2"] = metrics["quad_u2"].clone()
        out["int_abs_u"] = metrics["quad_abs_u"].clone()
    if "quad_obs_tr" in metrics:
        out["rms_obs_err_tr"] = rms("quad_obs_tr", windows.transient_step)
    return out


def _eager() -> bool:
    """True outside torch.compile: the early exits on data (a host sync) are taken only there."""
    return not torch.compiler.is_compiling()


TV_KEYS = ("tv_lag1", "tv_lag2", "tv_lag3", "tv_correction")  # u_{k-1}, u_{k-2}, u_{k-3}; the summed correction


def tv_state(batch: int, dtype, device=None) -> dict[str, Tensor]:
    """The lag buffer of u and the running extremum correction of tv_u (spec §7 item 3), (B,) each."""
    return {key: torch.zeros(batch, dtype=dtype, device=device) for key in TV_KEYS}


def tv_extremum_correction(samples: Tensor, count: Tensor, rows: Tensor, pending: Tensor, u_before: Tensor,
                           u_centre: Tensor, u_after: Tensor, centre: Tensor, limits, k_break=None) -> Tensor:
    """The change of tv_u at centre c (0-d grid index) when u_c is a strict discrete extremum (spec §7 item 3).

    u* = the extremum of sat(vtilde) on [t_{c-1}, t_{c+1}], vtilde the history cubics of the two segments
    (nodes up to ``pending`` = v at index ``count``, which must be >= c + 1); |u_c - u_{c-1}| + |u_{c+1} - u_c|
    is replaced by |u* - u_{c-1}| + |u_{c+1} - u*|. A plateau at a limit (d1 d2 = 0) is no extremum; a segment
    whose stencil has fewer than 4 nodes is not refined. Returns (B,), 0 where no correction applies.
    """
    d1, d2 = u_centre - u_before, u_after - u_centre
    strict = d1 * d2 < 0
    if _eager() and not bool((strict & (centre >= 1)).any()):  # no strict extremum: no correction (eager only)
        return torch.zeros_like(u_centre)
    direction = torch.where(d1 > 0, 1.0, -1.0).to(u_centre.dtype)  # +1: a maximum
    best = None
    for first in (centre - 1, centre):  # the segments [t_{c-1}, t_c] and [t_c, t_{c+1}]
        segment = first.to(u_centre.dtype).expand_as(u_centre)
        start, values, nodes = history_stencil(samples, count, rows, segment, pending, k_break)
        c = newton_coefficients(*values, nodes)
        lo = segment - start
        hi = lo + 1.0
        r1, r2 = _stationary_points(c, lo, hi)
        candidates = [cubic(c, lo), cubic(c, hi), cubic(c, r1), cubic(c, r2)]
        scores = torch.stack([direction * x for x in candidates])  # NaN where no stationary point
        piece = torch.nan_to_num(scores, nan=-torch.inf).amax(dim=0)
        piece = torch.where(nodes >= 4, piece, torch.full_like(piece, -torch.inf))
        best = piece if best is None else torch.maximum(best, piece)
    usable = strict & torch.isfinite(best)
    v_star = direction * best
    u_star = v_star if limits is None else torch.minimum(torch.maximum(v_star, limits[0]), limits[1])  # (2)
    change = (u_star - u_before).abs() + (u_after - u_star).abs() - d1.abs() - d2.abs()
    return torch.where(usable & (centre >= 1), change, torch.zeros_like(change))


def finish_tv(metrics: dict[str, Tensor], tv_u: Tensor, queue_samples: Tensor, count: Tensor, rows: Tensor,
              v_last: Tensor, u_last: Tensor, active: Tensor, limits, k_break=None) -> Tensor:
    """tv_u with every extremum correction: the summed ones and the last two centres K - 2, K - 1 (the queue holds
    v_0..v_{K-1}, ``v_last``/``u_last`` are v_K, u_K of the last grid point)."""
    last = count  # K
    change = tv_extremum_correction(queue_samples, count, rows, v_last, metrics["tv_lag3"], metrics["tv_lag2"],
                                    metrics["tv_lag1"], last - 2, limits, k_break)
    change = change + tv_extremum_correction(queue_samples, count, rows, v_last, metrics["tv_lag2"],
                                             metrics["tv_lag1"], u_last, last - 1, limits, k_break)
    return tv_u + metrics["tv_correction"] + torch.where(active, change, torch.zeros_like(change))


# grid maximum (metric key) -> signal, refined by the extremum of the cubic through neighbouring samples (§7 item 3)
PEAKS = {"max_z1": "z1", "peak_zeta": "zeta", "peak_zeta2": "zeta2", "peak_v": "v", "peak_lam": "lambda",
         "peak_obs_err": "obs_err"}
PEAK_LAG = 5  # samples k - 4 .. k: the stencils of centre k - 2 (and of K - 1 at the end)


def peak_state(batch: int, present, dtype, device=None) -> dict[str, Tensor]:
    """Per refined maximum: a lag buffer of its signal (B, 5) and the refined extremum so far (B,), -inf."""
    out = {}
    for key, signal in PEAKS.items():
        if signal in present:
            out[f"lag_{key}"] = torch.zeros(batch, PEAK_LAG, dtype=dtype, device=device)
            out[f"refined_{key}"] = torch.full((batch,), -math.inf, dtype=dtype, device=device)
    return out


def push_peaks(metrics: dict[str, Tensor], out: dict[str, Tensor], signals: dict[str, Tensor]) -> None:
    """Shift sample k (the signals at grid point k) into the lag buffers of ``metrics``, written to ``out``."""
    for key, signal in PEAKS.items():
        if f"lag_{key}" in metrics:
            lag = metrics[f"lag_{key}"]
            out[f"lag_{key}"] = torch.cat([lag[:, 1:], signals[signal].to(lag.dtype)[:, None]], dim=1)


def refine_peaks(metrics: dict[str, Tensor], out: dict[str, Tensor], last: Tensor, offset: int, active: Tensor,
                 transient_step: int, k_break: Tensor | None) -> None:
    """The extremum refinement of the grid maxima at centre j = last - ``offset`` (1 or 2), the lag buffers of
    ``out`` ending at sample ``last`` (0-d): where |x_j| is a strict discrete maximum of |x|, the extremum of
    the cubic through the neighbouring samples on [t_{j-1}, t_j] and [t_j, t_{j+1}] (the history stencils,
    :func:`~torch_adaptive.sim._history.stencil_bounds`, shifted inwards at the newest sample and at the load
    step; a piece with fewer than 4 samples is not refined) may raise the maximum (spec §7 item 3). max_z1
    only for j >= k_tr and pieces inside [T_tr, T]."""
    centre = last - offset
    column = lambda i: PEAK_LAG - 1 - (last - i)  # noqa: E731  lag column of sample i (0-d)
    for key in PEAKS:
        if f"lag_{key}" not in out:
            continue
        lag = out[f"lag_{key}"]  # (B, 5)
        x_m, x_0, x_p = lag[:, PEAK_LAG - 2 - offset], lag[:, PEAK_LAG - 1 - offset], lag[:, PEAK_LAG - offset]
        condition = active & (x_0.abs() > x_m.abs()) & (x_0.abs() > x_p.abs()) & (centre >= 1) & (last >= 3)
        if key == "max_z1":
            condition = condition & (centre >= transient_step)
        if _eager() and not bool(condition.any()):  # no strict maximum here: nothing to refine (eager only)
            continue
        direction = torch.where(x_0 < 0, -1.0, 1.0).to(lag.dtype)
        best = x_0.abs()
        for first in (centre - 1, centre):
            segment = first.to(lag.dtype).expand_as(x_0)
            start, nodes = stencil_bounds(segment, last, k_break)
            index = (column(start.long()))[:, None] + torch.arange(4, device=lag.device)  # (B, 4)
            f = torch.gather(lag, 1, index.clamp(0, PEAK_LAG - 1))
            c = newton_coefficients(f[:, 0], f[:, 1], f[:, 2], f[:, 3], 4)
            lo = segment - start
            r1, r2 = _stationary_points(c, lo, lo + 1.0)
            scores = torch.stack([direction * cubic(c, w) for w in (lo, lo + 1.0, r1, r2)])
            piece = torch.nan_to_num(scores, nan=-torch.inf).amax(dim=0)
            usable = torch.as_tensor(nodes >= 4)
            if key == "max_z1":
                usable = usable & (first >= transient_step)
            best = torch.where(usable, torch.fmax(best, piece), best)
        refined = out[f"refined_{key}"]
        out[f"refined_{key}"] = torch.where(condition, torch.maximum(refined, best), refined)


def finish_peaks(result: dict[str, Tensor], metrics: dict[str, Tensor]) -> None:
    """The refined maxima into ``result`` (in place): max(grid maximum, refined extremum); NaN stays NaN."""
    for key in PEAKS:
        if f"refined_{key}" in metrics and key in result:
            grid = result[key]
            result[key] = torch.where(torch.isnan(grid), grid, torch.maximum(grid, metrics[f"refined_{key}"]))


def order4_state(batch: int, windows: QuadratureWindows, present, dtype, device=None) -> dict[str, Tensor]:
    """Every accumulator the order-4 scheme adds to the grid metrics: quadrature states, tv_u's lags and
    correction, the refined maxima's lags."""
    out = quadrature_state(batch, windows, dtype, device)
    if "u" in present:
        out.update(tv_state(batch, dtype, device))
    out.update(peak_state(batch, present, dtype, device))
    return out


def order4_result(metrics: dict[str, Tensor], grid_result: dict[str, Tensor], windows: QuadratureWindows, system,
                  queue: DelayLine, signals: dict[str, Tensor], active: Tensor, dt: float) -> dict[str, Tensor]:
    """The metrics of the order-4 scheme at the end of a run: ``metrics`` holds the accumulators after the last
    grid point K's grid update (not yet its lags), ``signals`` that point's; the queue holds v_0..v_{K-1}."""
    k_break = load_break(windows, queue.samples.dtype, queue.samples.device)
    result = quadrature_metrics(metrics, grid_result, windows, metrics["n"], dt)
    if "tv_correction" in metrics:
        result["tv_u"] = finish_tv(metrics, result["tv_u"], queue.samples, queue.count, queue._rows,
                                   HistoryV(system).store(signals), signals["u"], active, tv_limits(system), k_break)
    lags = dict(metrics)
    push_peaks(metrics, lags, signals)
    last = queue.count.clone()  # K
    refine_peaks(metrics, lags, last, 2, active, windows.transient_step, k_break)
    refine_peaks(metrics, lags, last, 1, active, windows.transient_step, k_break)
    finish_peaks(result, lags)
    return result


@contextmanager
def sat_branch(system, branch: Tensor | None):
    """Evaluate the current u = sat(v) on one branch per plant ((B,) codes -1: u_min, 0: v, +1: u_max, 2: sat)
    inside the block (``sharp_crossings``); the delayed read is not affected (it is computed before)."""
    saturation = getattr(getattr(system, "controller", None), "saturation", None)
    if branch is None or saturation is None:
        yield
        return
    lo, hi = saturation.u_min, saturation.u_max

    def forward(v: Tensor) -> Tensor:
        clipped = torch.minimum(torch.maximum(v, lo), hi)  # (2)
        return torch.where(branch == 2, clipped, torch.where(branch < 0, lo, torch.where(branch > 0, hi, v)))

    saturation.forward = forward
    try:
        yield
    finally:
        del saturation.forward


BRANCH_TOLERANCE = 0.5  # the sharp-crossing guard: a kept branch may differ from sat(v) by half of u_max - u_min


def branch_astray(branch: Tensor, v_stages: Tensor, limits) -> Tensor:
    """The guard of ``sharp_crossings``: (B,) bool, True where the kept branch (codes -1 / 0 / +1; 2: plain sat)
    differs from sat(v) at some stage value v of the sub-step ((S, B)) by more than
    :data:`BRANCH_TOLERANCE` (u_max - u_min).

    Near a resolved crossing the stage values miss the bound by O(h^2) and the branch is what order 4 needs;
    where the crossing is not resolved (|v| >> |u_max - u_min| inside one step, so the cubic through the stage
    values misplaces t* or misclassifies a sub-step) the difference is of the size of the span, and the step is
    redone with plain sat (the literal reading) for that plant. As dt -> 0 the guard never fires on a smooth
    crossing, so it does not change the order.
    """
    lo, hi = limits
    clipped = torch.minimum(torch.maximum(v_stages, lo), hi)  # sat(v), (2)
    kept = torch.where(branch < 0, lo, torch.where(branch > 0, hi, v_stages))  # (S, B)
    gap = ((kept - clipped).abs() > BRANCH_TOLERANCE * (hi - lo)).any(dim=0)
    return gap & (branch != 2)


def tv_limits(system):
    """(u_min, u_max) of the system's actuator, or None (no saturation)."""
    return system.input_limits() if hasattr(system, "input_limits") else None


class HistoryV:
    """How a system meets the history of v: what it stores and how the read is saturated (spec §7 item 1).

    A system with ``pushed_design_signal`` (v) and ``saturate_input`` (sat) stores v and saturates after the
    read; any other delay system (e.g. :class:`~torch_adaptive.systems._dde.LinearDDE`) stores its
    ``pushed_signal`` and reads the cubic interpolant as it is.
    """

    def __init__(self, system) -> None:
        self.store = getattr(system, "pushed_design_signal", system.pushed_signal)
        self.saturate = getattr(system, "saturate_input", None)


def make_order4_step(system, queue: DelayLine, cfg, tableau: Tableau, quad: QuadratureWindows, evaluate,
                     skip_monitor: bool, metric_update, diverged, events: bool = False):
    """The fused step of the order-4 scheme, same interface as ``_step.make_step``'s.

    ``step(k, t_start, windows, carry) -> (carry, signals)`` (:class:`~._carry.StepCarry`); ``carry.metrics`` also
    carries the order-4 accumulators (:func:`order4_state`;
    with ``events``, ``events_n``: a plant's event count, ``lockstep_rhs``: the batch's extra evaluations).
    ``evaluate(t, state_fm, u_delayed, t_hold, stage)`` is the simulator's stage evaluation (feature-major state;
    ``stage=True`` skips the recording-only signals, allowed where ``skip_monitor``: no quadrature state needs
    the observer error), ``metric_update`` and ``diverged`` the simulator's grid metrics and divergence test.

    ``events`` (spec §7 item 2): after a trial step, each plant's events inside the step (t - tau(t) = 0,
    crossings of u_min/u_max by v, from the cubic through the step's stage values, and by the delayed
    argument, from the history cubic; with a load-step break also t - tau(t) = t_s) are located; a step with
    events anywhere runs max_b m_b + 1 sub-steps, each plant between its own event times, padded with
    sub-steps of zero length; plants without events keep the trial step. With ``quad.sharp_crossings``, a
    plant with a crossing of v in the step evaluates the current u on one branch of sat per sub-step
    (u_min, v or u_max, classified by the stage cubic at the sub-step's midpoint) on all its stages, and each
    crossing time gets one Newton correction t* -= (v(t*) - bound) / v'(t*) (v(t*) from the sub-step's first
    stage, v' from the stage cubic), after which the sub-steps are run again. The guard (:func:`branch_astray`,
    the reference's ``_branch_astray``, the same rule): a plant whose kept branch differs from sat(v) at any
    stage of a sub-step of nonzero length by more than :data:`BRANCH_TOLERANCE` (u_max - u_min) gets no Newton
    correction and plain sat on every stage of the rerun (the crossing is not resolved by the step: Example 1
    plants where |v| reaches 1e5 within a step).

    Without ``events`` a step is split only at the known discontinuities: t - tau(t) = 0 where tau/dt is not
    whole (spec §7 item 1) and, with the load-step break, t - tau(t) = t_s, as in the reference's events-off
    mode. Only this eager path splits there: the torchdiffeq path (one grid for the batch) and the compiled
    path (a fixed number of evaluations a step, :func:`_eager` is False while tracing) cannot split per
    plant, so with events off they equal this path (and the reference) only where tau/dt is whole and t_s +
    tau a grid point. Without events the split's evaluations are not in ``info["rhs_evaluations"]`` (the
    simulator keeps the count with events only).
    """
    history, rows, capacity = queue.history, queue._rows, cfg.capacity
    rule = HistoryV(system)
    limits = system.input_limits() if hasattr(system, "input_limits") else None
    k_break = load_break(quad, history.dtype, history.device)  # (B,) or None
    sharp = quad.sharp_crossings and limits is not None

    def step(k: Tensor, t_start: Tensor, windows, carry: StepCarry):
        state_fm, samples, count, active, t_div, metrics = carry
        dt = windows.dt
        steps_done = k.to(state_fm.dtype)
        t0 = t_start + steps_done * dt  # t_k = t_0 + k dt
        t1 = t_start + (steps_done + 1) * dt
        after_zero = step_side(t0, system.delay(t0), dt)  # (B,) the step's side of s = 0 (§7 item 1)

        def read(t: Tensor, pending: Tensor | None, side: Tensor) -> Tensor:  # u(t - tau) = sat(vtilde), (B,)
            return read_history_v(samples, count, history, rows, dt, t - system.delay(t), pending, side,
                                  rule.saturate, k_break)

        def masked(x: Tensor) -> Tensor:
            return torch.where(active, x, torch.zeros_like(x))

        def slope_of(d: Tensor) -> Tensor:
            return torch.where(active[None, :], d, torch.zeros_like(d))

        def evaluate_on(t, y, u_delayed, stage, branch):  # the current u on one branch of sat (sharp crossings)
            with sat_branch(system, branch):
                return evaluate(t, y, u_delayed, t0, stage=stage)

        d0, signals = evaluate(t0, state_fm, read(t0, None, after_zero), t0, stage=False)  # v_k: no node here
        pending = rule.store(signals)  # v_k, a node for stages 2..s, pushed after the step
        grid_metrics = metric_update(metrics, {n: signals[n] for n in cfg.present}, steps_done * dt, active,
                                     windows)
        if "tv_correction" in metrics:  # centre k - 2 (its two segments need v up to v_k)
            u = signals["u"]
            change = tv_extremum_correction(samples, count, rows, pending, metrics["tv_lag3"], metrics["tv_lag2"],
                                            metrics["tv_lag1"], k - 2, limits, k_break)
            grid_metrics["tv_correction"] = metrics["tv_correction"] + torch.where(active, change, 0.0)
            grid_metrics["tv_lag3"], grid_metrics["tv_lag2"] = metrics["tv_lag2"], metrics["tv_lag1"]
            grid_metrics["tv_lag1"] = torch.where(active, u, metrics["tv_lag1"])
        push_peaks(metrics, grid_metrics, signals)  # the grid maxima's refinement at centre k - 2 (§7 item 3)
        refine_peaks(metrics, grid_metrics, k, 2, active, quad.transient_step, k_break)

        def substep(a: Tensor, b: Tensor, y0: Tensor, slope1: Tensor, rates1: list[Tensor], v1: Tensor,
                    side: Tensor, branch: Tensor | None = None):
            """One RK step from a to b (0-d or (B,)) whose first stage is given; every read on ``side``."""
            h = b - a
            slopes, rates, v_stages = [slope1], [rates1], [v1]
            for index in range(1, tableau.stages):
                t_stage = b if tableau.c[index] == 1.0 else a + h * tableau.c[index]
                y_stage = tableau.stage_state(index, y0, h, slopes)
                d, stage_signals = evaluate_on(t_stage, y_stage, read(t_stage, pending, side), skip_monitor, branch)
                slopes.append(slope_of(d))
                rates.append([masked(g) for g in integrands(stage_signals, k, quad)])
                v_stages.append(rule.store(stage_signals))
            increments = [tableau.combine(0.0, h, [r[i] for r in rates]) for i in range(len(quad.keys))]
            return tableau.combine(y0, h, slopes), increments, v_stages  # dt sum_i b_i g_i per quadrature state

        slope1, rates1 = slope_of(d0), [masked(g) for g in integrands(signals, k, quad)]
        new_state, increments, v_stages = substep(t0, t1, state_fm, slope1, rates1, pending, after_zero)
        if events or _eager():  # events off: only the known splits t - tau(t) = 0, t_s + tau (§7 item 1), eager
            # v on the step, w = 3 (t - t_k) / dt (3/8 rule); without events no crossing is looked for
            stage_cubic = newton_coefficients(*v_stages, 4) if events else None
            candidates, tags, has_crossing = _events(system, samples, count, rows, dt, t0, t1, pending, stage_cubic,
                                                     limits if events else None, k_break)
            times, tags = merge_tagged(candidates, tags, t0, t1, dt, keep=active)
            n_events = (~torch.isnan(times)).sum(dim=1)  # m_b
            most = int(n_events.max())
            if "events_n" in metrics:
                grid_metrics["events_n"] = metrics["events_n"] + torch.where(active, n_events, 0).to(state_fm.dtype)
            extra = 0
            if most > 0:  # max_b m_b + 1 sub-steps, each plant between its own events, zero-length padding
                classify = stage_cubic if events and sharp and bool(has_crossing.any()) else None

                def run_substeps(times: Tensor, most: int, keep: Tensor):
                    """The sub-steps at ``times``; ``keep`` (B,): plants that keep a branch of sat per sub-step.
                    Returns the state, the increments, v at the events (B, M) and (B,) bool: a kept branch
                    that disagreed with sat(v) at some stage by more than the branch tolerance."""
                    ends = torch.where(torch.isnan(times[:, :most]), t1, times[:, :most])  # (B, M)
                    bounds = torch.cat([t0.expand(ends.shape[0], 1), ends, t1.expand(ends.shape[0], 1)], dim=1)
                    y, total, v_at = state_fm, [torch.zeros_like(x) for x in increments], []
                    astray = torch.zeros_like(keep)
                    for i in range(most + 1):
                        a, b = bounds[:, i], bounds[:, i + 1]
                        side = step_side(a, system.delay(a), dt)
                        branch = None
                        if classify is not None:  # the sub-step's branch of sat, by v at its midpoint
                            v_mid = cubic(classify, (0.5 * (a + b) - t0) / dt * 3.0)
                            on = torch.where(v_mid < limits[0], -1, torch.where(v_mid > limits[1], 1, 0))
                            branch = torch.where(keep, on, 2)
                        if i == 0:
                            first, first_rates, v_first = slope1, rates1, pending
                        else:
                            d, sub_signals = evaluate_on(a, y, read(a, pending, side), skip_monitor, branch)
                            first = slope_of(d)
                            first_rates = [masked(g) for g in integrands(sub_signals, k, quad)]
                            v_first = rule.store(sub_signals)
                            v_at.append(v_first)
                        y, parts, v_sub = substep(a, b, y, first, first_rates, v_first, side, branch)
                        total = [x + p for x, p in zip(total, parts)]
                        if branch is not None:
                            astray = astray | (branch_astray(branch, torch.stack(v_sub), limits) & (b > a))
                    return y, total, torch.stack(v_at, dim=1), astray  # v at the events, (B, M)

                keep = has_crossing
                y, total, v_at, astray = run_substeps(times, most, keep)
                extra += (most + 1) * tableau.stages - 1  # the sub-steps' evaluations beyond the trial's stage 1
                if classify is not None:  # one Newton step on each crossing of v (kept branches only)
                    keep = has_crossing & ~astray  # the guard: a branch astray from sat(v) -> plain sat
                    e, tag = times[:, :most], tags[:, :most]
                    level = torch.where(tag == 1, limits[0][:, None], limits[1][:, None])
                    w = (e - t0) / dt * 3.0
                    c = classify
                    slope = (c[1][:, None] + (2.0 * c[2][:, None] + 3.0 * c[3][:, None] * w) * w) * 3.0 / dt
                    corrected = e - (v_at - level) / slope
                    tol = EVENT_TOLERANCE * dt
                    ok = ((tag > 0) & (slope != 0) & torch.isfinite(corrected) & (corrected > t0 + tol)
                          & (corrected < t1 - tol) & keep[:, None])
                    corrected = torch.where(ok, corrected, e)
                    if bool((ok & (corrected != e)).any()) or bool(astray.any()):
                        times, tags = merge_tagged(corrected, tag, t0, t1, dt)
                        most = int((~torch.isnan(times)).sum(dim=1).max())
                        y, total, _, _ = run_substeps(times, most, keep)
                        extra += (most + 1) * tableau.stages - 1
                split = (~torch.isnan(times)).sum(dim=1) > 0
                new_state = torch.where(split[None, :], y, new_state)
                increments = [torch.where(split, x, p) for x, p in zip(total, increments)]
            if "lockstep_rhs" in metrics:
                grid_metrics["lockstep_rhs"] = metrics["lockstep_rhs"] + extra
        slot = torch.remainder(count, capacity).reshape(1)
        samples = samples.index_copy(1, slot, pending[:, None])  # push v_k (spec §7 item 1)
        newly = diverged(new_state.t(), cfg.bound) & active  # quadrature states take no part (§7 item 3)
        new_state = torch.where(newly[None, :], state_fm, new_state)
        # a plant that stops here saw its last sample k: its last centre k - 1, stencils shifted inwards (§7 item 3)
        refine_peaks(metrics, grid_metrics, k, 1, newly, quad.transient_step, k_break)
        if "tv_correction" in metrics:
            change = tv_extremum_correction(samples, count, rows, pending, grid_metrics["tv_lag3"],
                                            grid_metrics["tv_lag2"], grid_metrics["tv_lag1"], k - 1, limits, k_break)
            grid_metrics["tv_correction"] = grid_metrics["tv_correction"] + torch.where(newly, change, 0.0)
        t_div = torch.where(newly, t1.expand_as(t_div), t_div)
        kept = active & ~newly
        for key, increment in zip(quad.keys, increments):
            grid_metrics[key] = metrics[key] + torch.where(kept, increment, torch.zeros_like(increment))
        return StepCarry(new_state, samples, count + 1, kept, t_div, grid_metrics), signals

    return step


def _events(system, samples: Tensor, count: Tensor, rows: Tensor, dt, t0: Tensor, t1: Tensor, pending: Tensor,
            stage_cubic: tuple[Tensor, ...], limits, k_break: Tensor | None):
    """Candidate event times of a step (spec §7 item 2): (B, E) times (NaN: none), (B, E) tags (1 / 2: a
    crossing of v at u_min / u_max, 0: any other event) and (B,) bool: a crossing of v inside the step."""
    tau0, tau1 = system.delay(t0), system.delay(t1)
    s0, s1 = t0 - tau0, t1 - tau1  # (B,) the delayed argument at the step's ends
    nan = torch.full_like(s0, float("nan"))
    zero_at = tau0
    for _ in range(3):  # t* = tau(t*), a contraction (taudot < 1); exact at once for a constant delay
        zero_at = system.delay(zero_at)
    candidates = [torch.where((s0 < 0) & (s1 > 0), zero_at, nan)]
    tags = [0.0]
    if k_break is not None:  # t - tau(t) = t_s: the delayed read crosses the load step (a kink of u(t - tau))
        t_s = k_break * dt
        at = t_s + system.delay(t_s)
        for _ in range(3):
            at = t_s + system.delay(at)
        candidates.append(at)
        tags.append(0.0)
    has_crossing = torch.zeros_like(s0, dtype=torch.bool)
    if limits is not None:
        levels = [x.expand_as(s0) for x in limits]
        tol = EVENT_TOLERANCE * dt
        # current crossings: the cubic through the step's stage values of v (3/8 rule: theta = 0, 1/3, 2/3, 1)
        for tag, level in ((1.0, levels[0]), (2.0, levels[1])):
            for w in cubic_roots(stage_cubic, torch.zeros_like(s0), torch.full_like(s0, 3.0), level):
                t = t0 + (w / 3.0) * (t1 - t0)
                candidates.append(t)
                tags.append(tag)
                has_crossing = has_crossing | ((t > t0 + tol) & (t < t1 - tol))
        # delayed crossings: the history cubic (nodes up to v_k) over the step's delayed arguments
        p0, p1 = torch.clamp(s0, min=0.0) / dt, s1 / dt
        j0 = torch.floor(p0)
        for segment in (j0, j0 + 1):
            start, nodes_v, nodes = history_stencil(samples, count, rows, segment, pending, k_break)
            lo = torch.maximum(p0, segment) - start
            hi = torch.minimum(p1, segment + 1) - start
            valid = (hi > lo) & (s1 > 0)
            c = newton_coefficients(*nodes_v, nodes)
            for level in levels:
                for w in cubic_roots(c, lo, torch.where(valid, hi, lo), level):
                    s = (start + w) * dt  # the delayed argument at the crossing; t from s(t) linear on the step
                    candidates.append(t0 + (s - s0) / (s1 - s0) * (t1 - t0))
                    tags.append(0.0)
    times = torch.stack(candidates, dim=1)
    tag_tensor = torch.tensor(tags, dtype=times.dtype, device=times.device).expand_as(times).clone()
    return times, tag_tensor, has_crossing


def final_read(system, queue: DelayLine, t_last: Tensor, windows: QuadratureWindows | None = None) -> Tensor:
    """u(t_K - tau) at the last grid point (nodes 0..K-1, as a stage 1; the load-step break of ``windows``)."""
    rule = HistoryV(system)
    after_zero = step_side(t_last, system.delay(t_last), queue.dt)
    k_break = None if windows is None else load_break(windows, queue.samples.dtype, queue.samples.device)
    return read_history_v(queue.samples, queue.count, queue.history, queue._rows, queue.dt,
                          t_last - system.delay(t_last), None, after_zero, rule.saturate, k_break)


class _Order4Func(torch.nn.Module):
    """The torchdiffeq right-hand side of the order-4 scheme: (B, N + Q), the quadrature states appended.

    The push of v_k is deferred to the next ``callback_step`` so that stage 1 of step k (torchdiffeq's first
    call after the callback) reads nodes 0..k-1 and stages 2..s read v_k too (spec §7 item 1).
    """

    def __init__(self, system, queue: DelayLine, size: int, quad: QuadratureWindows, kwargs_of, active: Tensor):
        super().__init__()
        self.system, self.queue, self.size, self.quad, self.kwargs_of = system, queue, size, quad, kwargs_of
        self.rule = HistoryV(system)
        self.active = active
        self.pending: Tensor | None = None  # v_k of the current step
        self.calls = 0  # evaluations since the last callback
        self.step_index = torch.zeros((), dtype=torch.long)
        self.t_hold: Tensor | None = None
        self.after_zero: Tensor | None = None
        self.on_step = None
        self.k_break = load_break(quad, queue.samples.dtype, queue.samples.device)

    def read(self, t: Tensor, pending: Tensor | None) -> Tensor:
        q = self.queue
        return read_history_v(q.samples, q.count, q.history, q._rows, q.dt, t - self.system.delay(t), pending,
                              self.after_zero, self.rule.saturate, self.k_break)

    def forward(self, t: Tensor, y: Tensor) -> Tensor:
        pending = self.pending if self.calls > 0 else None
        self.calls += 1
        state = y[:, :self.size]
        dstate, signals = self.system.evaluate(t, state, self.read(t, pending), **self.kwargs_of(self.t_hold))
        rates = integrands(signals, self.step_index, self.quad)
        d = torch.cat([dstate] + [r[:, None] for r in rates], dim=1)
        return torch.where(self.active[:, None], d, torch.zeros_like(d))

    def callback_step(self, t0: Tensor, y0: Tensor, dt: Tensor) -> None:
        if self.pending is not None:
            self.queue.push(self.pending)  # v_{k-1}
        self.t_hold = t0
        self.after_zero = step_side(t0, self.system.delay(t0), self.queue.dt)
        self.calls = 0
        self.on_step(t0, y0)


def run_order4_torchdiffeq(system, queue: DelayLine, grid: Tensor, steps: int, stride: int, record, transient: float,
                           t_end: float, dt: float, method: str, bound: float, state0: Tensor, bar, *, hold_kwargs,
                           stage_kwargs: dict, record_names, record_times, diverged, break_at_load_step: bool = False,
                           discontinuity: str = "step_start") -> dict:
    """The torchdiffeq path of the order-4 scheme (shared grid: no event splits)."""
    batch, dtype, size = state0.shape[0], state0.dtype, state0.shape[1]
    metrics = OnlineMetrics(batch, dt, t_end, transient, dtype, state0.device)
    active = ~diverged(state0, bound)
    t_div = torch.where(active, torch.full((batch,), math.nan, dtype=dtype), grid[0].expand(batch))
    _, probe = system.evaluate(grid[0], state0, queue.history.clone(), **hold_kwargs(grid[0]))
    quad = order4_windows(system, transient, t_end, dt, steps, tuple(probe), sharp_crossings=False,
                          break_at_load_step=break_at_load_step, discontinuity=discontinuity)
    func = _Order4Func(system, queue, size, quad, lambda t_hold: dict(stage_kwargs, **hold_kwargs(t_hold)), active)
    series: dict[str, list[Tensor]] = {}
    names: list[tuple[str, ...]] = []
    progress = {"k": 0, "last_good": None}
    tv = tv_state(batch, dtype, state0.device) if "u" in probe else None
    limits = tv_limits(system)
    peaks = peak_state(batch, tuple(probe), dtype, state0.device)

    def observe(k: int, signals: dict[str, Tensor]) -> None:
        if not names:
            names.append(record_names(record, signals))
        metrics.update(k * dt, signals, func.active)
        if k < steps:  # the grid maxima's refinement at centre k - 2 (spec §7 item 3); the last point: below
            push_peaks(peaks, peaks, signals)
            refine_peaks(peaks, peaks, torch.tensor(k), 2, func.active, quad.transient_step, func.k_break)
        if k % stride == 0 or k == steps:
            for n in names[0]:
                series.setdefault(n, []).append(signals[n].clone())

    def close(newly: Tensor, last: int, pending: Tensor | None) -> None:
        """Plants that stop after sample ``last``: their last centre last - 1, stencils shifted inwards
        (§7 item 3); ``pending``: v at index queue.count, or None."""
        refine_peaks(peaks, peaks, torch.tensor(last), 1, newly, quad.transient_step, func.k_break)
        if tv is not None:
            change = tv_extremum_correction(queue.samples, queue.count, queue._rows, pending, tv["tv_lag3"],
                                            tv["tv_lag2"], tv["tv_lag1"], torch.tensor(last - 1), limits,
                                            func.k_break)
            tv["tv_correction"] = tv["tv_correction"] + torch.where(newly, change, 0.0)

    def on_step(t0: Tensor, y0: Tensor) -> None:
        k = progress["k"]
        newly = diverged(y0[:, :size], bound) & func.active
        if bool(newly.any()):  # freeze at the last finite state, quadrature states included (in place)
            close(newly, k - 1, None)  # the queue holds v_0..v_{k-1}
            y0[newly] = progress["last_good"][newly]
            t_div[newly] = grid[k]
            func.active = func.active & ~newly
        progress["last_good"] = y0.clone()
        func.step_index = torch.tensor(k)
        _, signals = system.evaluate(t0, y0[:, :size], func.read(t0, None), **hold_kwargs(t0))
        observe(k, signals)
        func.pending = func.rule.store(signals)
        if tv is not None:  # tv_u's extremum correction at centre k - 2 (spec §7 item 3)
            change = tv_extremum_correction(queue.samples, queue.count, queue._rows, func.pending, tv["tv_lag3"],
                                            tv["tv_lag2"], tv["tv_lag1"], torch.tensor(k - 2), limits, func.k_break)
            tv["tv_correction"] = tv["tv_correction"] + torch.where(func.active, change, 0.0)
            tv["tv_lag3"], tv["tv_lag2"] = tv["tv_lag2"], tv["tv_lag1"]
            tv["tv_lag1"] = torch.where(func.active, signals["u"], tv["tv_lag1"])
        progress["k"] = k + 1
        if k % 200 == 0:
            bar.advance(min(200, steps - k))

    func.on_step = on_step
    y0 = torch.cat([state0, state0.new_zeros(batch, len(quad.keys))], dim=1)
    import torchdiffeq  # here, not at the top: it pulls scipy.integrate into every simulate process

    solution = torchdiffeq.odeint(func, y0, grid[[0, -1]], method=method,
                                  options={"grid_constructor": lambda f, y, t: grid})
    end = solution[-1].clone()
    newly = diverged(end[:, :size], bound) & func.active
    if bool(newly.any()):
        close(newly, steps - 1, func.pending)  # the queue holds v_0..v_{K-2}, pending v_{K-1}
        end[newly] = progress["last_good"][newly]
        t_div[newly] = grid[-1]
        func.active = func.active & ~newly
    queue.push(func.pending)  # v_{K-1}: the queue holds nodes 0..K-1
    state = end[:, :size].clone()
    _, signals = system.evaluate(grid[-1], state, final_read(system, queue, grid[-1], quad),
                                 **hold_kwargs(grid[-1]))
    observe(steps, signals)
    accumulators = {key: end[:, size + i].clone() for i, key in enumerate(quad.keys)}
    accumulators.update(tv or {}, n=metrics.state["n"], **peaks)
    ks = record_times(steps, stride)
    result = order4_result(accumulators, metrics.result(func.active, t_div), quad, system, queue, signals,
                           func.active, dt)
    return dict(state=state, t=grid[ks].clone(), series={n: torch.stack(v) for n, v in series.items()},
                active=func.active, t_div=t_div, metrics=result)
