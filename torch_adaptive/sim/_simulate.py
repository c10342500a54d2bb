"""The batched simulator: fixed-grid Runge-Kutta with the tensor delay queue (spec §7).

``simulate(system, t_end, dt)`` integrates any *delay system* (a
:class:`~torch_adaptive.control._closed_loop.ClosedLoop`, or anything with the same five members:
``batch``, ``delay``, ``history``, ``pack()``/``commit()``, ``evaluate(t, state, u_delayed)`` and
``pushed_signal(signals)``) for B plants at once. Optional capabilities a system declares:
``supports_feature_major`` (``evaluate(..., feature_major=True)``: state and derivative (N, B)),
``supports_monitor_signals`` (``monitor_signals=False`` skips recording-only signals at stages 2-4),
``supports_step_start`` (``t_hold=``: known discontinuities, below) and ``discontinuities()``.

Scheme (normative, spec §7): at each grid point t_k = k dt the system is evaluated at (t_k, y_k)
and the saturated control u(t_k) is pushed into the queue; the stages of step k then read
u(s - tau(s)) by linear interpolation (so tau >= dt is required). Known discontinuities (Example 2's
load step) are evaluated at the step's start t_k at every stage of the step (``discontinuity=
"step_start"``, normative since 2026-12-15; the jump must be a grid point), or at the stage time
(``"stage"``, the earlier scheme). Three paths implement it:

* ``path="torchdiffeq"``: the reference: ``torchdiffeq.odeint`` with a fixed grid, the queue pushed
  from its ``callback_step`` hook (which re-evaluates the system at t_k: one extra evaluation a step);
* ``path="fused"``: the same tableau in a loop of our own that reuses the stage-1 evaluation; one
  pure function does a whole step (stages, queue push, metrics, divergence check);
* ``path="compiled"``: that step through ``torch.compile`` (one compiled step a call, driven from Python;
  inductor's on-disk caches keep the kernels, Dynamo re-traces the step in each process); it falls back to
  ``"fused"`` with a warning where the compiler toolchain is missing.

After each step a plant whose state is non-finite or exceeds ``divergence_bound`` is frozen at
its last finite state (its derivative is masked to exactly 0) and flagged with its divergence time;
no batch reduction mixes plants, so its neighbours are unaffected.

Threads: the step is a long chain of small per-plant operations, which intra-op threads slow down
(measured: 2 threads on the compiled path ran 60x slower than 1 at B = 64 with other work on the
machine), so ``simulate`` runs with one intra-op thread unless told otherwise (``threads=``);
parallelism comes from processes (``workers=``, the studies' process pools).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
import warnings

import torch
from torch import Tensor

from ..base._checks import check_transient
from ..base._grid import whole_steps
from ..base._protocols import DelaySystem, HasDiscontinuities, WarmStartable
from ._budget import (
    METRIC_SLOTS,
    check_fits,
    delay_slots,
    estimate_run,
    record_width_bound,
    step_count,
    tape_bytes_per_step,
)
from ._carry import CARRIED, StepCarry
from ._history import DelayLine, check_delay_on_grid
from ._metrics import METRIC_SIGNALS, MetricWindows, OnlineMetrics, metric_result, metric_state, metric_update
from ._order4 import (
    DEFAULT_BREAK_AT_LOAD_STEP,
    DEFAULT_SHARP_CROSSINGS,
    HISTORY_SCHEMES,
    HistoryV,
    final_read,
    order4_result,
    order4_state,
    order4_windows,
    run_order4_torchdiffeq,
)
from ._parallel import default_workers, simulate_in_processes
from ._precompiled import Precompiled, precompiled
from ._results import SimResult
from ._step import STAGES, StepConfig, diverged, hold_kwargs, lowrank_rows, make_step, stage_kwargs

SOLVERS = ("rk4", "euler", "midpoint")
PATHS = ("torchdiffeq", "fused", "compiled", "auto")
DISCONTINUITY_RULES = ("step_start", "stage")
DEFAULT_RECORD = ("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda", "z1", "zeta2", "h_hat", "I")
# "auto" compiles when the eager loop would take longer than a warm compile (~5-10 s): measured eager cost of
# W2 ~3 ms a step at B = 1 plus ~33 us a plant-step
EAGER_STEP_S, EAGER_PLANT_STEP_S, AUTO_COMPILE_ABOVE_S = 3e-3, 3.3e-5, 12.0
COMPILED_PLANT_STEP_S = 4e-6  # measured cost of a W2 plant-step, compiled path (one thread, B = 1024, low-rank W_S)
MIN_QUEUE_SLOTS = 128  # the queue's length is a power of two, at least this (queue_slots)
CHUNK_STEPS = 200  # about this many steps per compiled call
RECORD_ROWS = 8  # at most this many recorded grid points per compiled call
COMPILE_OPTIONS = {"cpp_wrapper": True}
DEFAULT_RECORD_EVERY = 0.05  # record_every="auto": the smallest multiple of dt at least this long
PROGRESS_MIN_STEPS = 2000  # progress=None shows a bar on runs at least this long, on a terminal
# the fused/compiled step carries the states a system declares in ``lowrank_states()`` (sigma-modified networks
# on separable bases, e.g. W_S (74)) in low rank (torch_adaptive.control._lowrank); False: every state dense
LOWRANK_NETWORKS = True


def _grid(t_end: float, dt: float, dtype: torch.dtype, device, t_start: float = 0.0) -> tuple[int, Tensor]:
    steps = _grid_steps(t_end, dt)
    return steps, _grid_times(steps, dt, dtype, device, t_start)


def _grid_steps(t_end: float, dt: float) -> int:
    """K = T / dt, checked: positive finite T and dt, a whole number of steps, no overflow (sim/_budget.py)."""
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: expected a positive finite step, got {dt!r}")
    if not (isinstance(t_end, (int, float)) and t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end: expected a positive finite horizon, got {t_end!r}")
    step_count(t_end, dt, "t_end")  # K = T / dt; a ratio that overflows names t_end and dt
    steps = whole_steps(t_end, dt)
    if steps is None:
        raise ValueError(f"t_end: expected a whole number of steps dt={dt}, got t_end={t_end} ({t_end / dt} steps)")
    return steps


def _grid_times(steps: int, dt: float, dtype: torch.dtype, device, t_start: float = 0.0) -> Tensor:
    return t_start + torch.arange(steps + 1, dtype=dtype, device=device) * dt  # t_k = t_0 + k dt


def queue_slots(max_delay: float, dt: float) -> int:
    """Slots of the run's delay queue: the fewest that serve the delay, rounded up to a power of two (>= 128),
    so that runs at different steps share one compiled step (its shapes)."""
    needed = int(math.ceil(max_delay / dt)) + 3
    return max(MIN_QUEUE_SLOTS, 1 << (needed - 1).bit_length())


def check_discontinuities(system, dt: float, t_start: float, t_end: float) -> None:
    """Spec §7: a known discontinuity inside the run must be a grid point (t_s - t_0 = whole steps of dt)."""
    jumps = system.discontinuities() if isinstance(system, HasDiscontinuities) else None
    if jumps is None:
        return
    for t_s in sorted({float(v) for v in torch.as_tensor(jumps).flatten()}):
        if not t_start < t_s <= t_start + t_end:
            continue
        position = (t_s - t_start) / dt
        if abs(position - round(position)) > 1e-9 * max(1.0, position):
            raise ValueError(
                f"dt: the known discontinuity at t_s = {t_s:g} (a load step) is not a grid point of dt = {dt:g} "
                f"(t_s/dt = {position:.6g}); choose a dt that divides t_s (spec §7), or discontinuity='stage'")


@contextlib.contextmanager
def intra_op_threads(threads: int | None):
    """Run a block with ``threads`` intra-op threads (None: leave torch's setting), restoring it after."""
    if threads is None:
        yield
        return
    if not (isinstance(threads, int) and threads >= 1):
        raise ValueError(f"threads: expected an integer >= 1 or None, got {threads!r}")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _pack_record(signals: dict[str, Tensor], names: tuple[str, ...]) -> Tensor:
    """Recorded signals as one (W, B) block: a (B,) signal is one row, a (B, n) signal n rows."""
    rows = [signals[n][None, :] if signals[n].ndim == 1 else signals[n].t() for n in names]
    return torch.cat(rows, dim=0)


def _unpack_record(block: Tensor, shapes: dict[str, tuple]) -> dict[str, Tensor]:
    """Inverse of :func:`_pack_record` for (T, W, B) blocks: name -> (T, B) or (T, B, n)."""
    out, start = {}, 0
    for name, shape in shapes.items():
        width = 1 if len(shape) == 1 else shape[1]
        part = block[:, start:start + width]
        out[name] = part[:, 0] if len(shape) == 1 else part.transpose(1, 2)
        start += width
    return out


def _compiled_chunk(system, step, cfg: StepConfig, rows: int, metric_keys: tuple[str, ...], shapes: tuple):
    """Many steps per call of a ``torch.compile``'d step (cached on the system).

    ``run(n, k0, stride, dt, t_start, transient, late_start, state_fm, samples, count, active, t_div, rec,
    *metrics)`` runs steps k0 .. k0 + n - 1 and writes the packed stage-1 signals of every step k with
    k % stride == 0 into row (k - k0) // stride of a (rows + 1, W, B) block like ``rec`` (the last row is
    scratch): the caller picks n so that at most ``rows`` such steps fall in one call.

    One compiled step a call, driven from Python (~0.1-0.3 ms of overhead a step; the compiled graph goes into
    inductor's on-disk FX graph cache, so a new process compiles in seconds). A ``torch.while_loop`` over the n
    steps (no per-step overhead) was measured and dropped: inductor does not cache graphs with a while_loop, so
    every process compiled from scratch (~1-2 min).
    """
    cache = system.__dict__.setdefault("_compiled_chunks", {})
    key = (cfg, rows, metric_keys, shapes)
    if key in cache:
        return cache[key]

    def one(k, dt, t_start, transient, late_start, *flat):  # flat: StepCarry.flat(metric_keys)
        windows = MetricWindows(dt, transient, late_start, cfg.present)
        carry, signals = step(k, t_start, windows, StepCarry.of_flat(flat, metric_keys))
        out = carry.flat(metric_keys)
        return (*out[:CARRIED], _pack_record(signals, cfg.record), *out[CARRIED:])

    def ordinary():
        return torch.compile(one, fullgraph=True, dynamic=False, options=COMPILE_OPTIONS)

    # a new process loads the step saved by an earlier one (no Dynamo tracing); None where that cache is off
    compiled = precompiled(one, ordinary, system, key, COMPILE_OPTIONS) or ordinary()
    calls = [0]

    def run(n, k0, stride, dt, t_start, transient, late_start, state_fm, samples, count, active, t_div, rec,
            *metric_values):
        first, every, total = int(k0), int(stride), int(n)
        out_rec = torch.empty_like(rec)
        carried = [state_fm, samples, count, active, t_div, *metric_values]
        if isinstance(compiled, Precompiled):
            compiled.begin()  # its saved guards are checked on this run's first call

        def advance(i: int) -> None:
            out = compiled(torch.tensor(first + i), dt, t_start, transient, late_start, *carried)
            carried[:CARRIED], row, carried[CARRIED:] = out[:CARRIED], out[CARRIED], out[CARRIED + 1:]
            calls[0] += 1
            if (first + i) % every == 0:
                out_rec[i // every] = row

        i = 0
        while i < total and calls[0] < 2:  # the first (guarded, compiling) calls
            advance(i)
            i += 1
        # from then on every call has the same shapes, strides, dtypes and closure: skip the guards
        with torch.compiler.set_stance(skip_guard_eval_unsafe=True):
            for j in range(i, total):
                advance(j)
        return (n, n, *carried[:CARRIED], out_rec, *carried[CARRIED:])

    cache[key] = run
    return run


def _resolve_workers(workers, system, path: str, steps: int) -> int:
    if workers == "auto":

        if path != "compiled" or not isinstance(system, torch.nn.Module):
            return 1
        return default_workers(system.batch, steps * system.batch * COMPILED_PLANT_STEP_S)
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise ValueError(f"workers: expected an integer >= 1 or 'auto', got {workers!r}")
    if workers > system.batch:
        raise ValueError(f"workers: {workers} processes for {system.batch} plants; expected at most one a plant")
    return workers


def _auto_path(system, steps: int) -> str:
    if not getattr(system, "compilable", True):
        return "fused"
    eager_s = steps * (EAGER_STEP_S + EAGER_PLANT_STEP_S * system.batch)
    return "compiled" if eager_s > AUTO_COMPILE_ABOVE_S else "fused"


class _Progress:
    def __init__(self, steps: int, show: bool) -> None:
        self.bar = None
        if show:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=steps, desc="simulate", unit="step", mininterval=0.5)

    def advance(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def simulate(system, t_end: float, dt: float, *, method: str = "rk4", path: str = "auto",
             record_every: float | str | None = "auto", record: tuple[str, ...] | None = None,
             transient: float = 0.0, divergence_bound: float = 1e6, progress: bool | None = None,
             commit: bool = True, discontinuity: str = "step_start", threads: int | None = 1,
             workers: int | str = "auto", history: str = "linear_u", events: bool = False,
             allow_large: bool = False, sharp_crossings: bool | None = None,
             break_at_load_step: bool | None = None, grad: bool = False,
             checkpoint: int | None = None) -> SimResult:
    """Integrate B delay systems on [t_0, t_0 + t_end] with a fixed step.

    Args:
        system: a :class:`~torch_adaptive.control._closed_loop.ClosedLoop` (or the same protocol).
        t_end: the horizon T, a whole number of steps; the run covers [t_0, t_0 + T], where t_0 is the
            system's committed clock (0 after building or ``reset()``; after a committed run, its end:
            a second call continues the trajectory, delay history included). Metric windows (transient,
            late window) are measured from t_0.
        dt: the step.
        method: ``"rk4"`` (torchdiffeq's 3/8 rule), ``"euler"`` or ``"midpoint"``.
        path: ``"auto"`` (default: ``"compiled"`` where the eager loop would take longer than a compile,
            else ``"fused"``), ``"fused"`` (our own loop, eager), ``"compiled"`` (the fused step through
            ``torch.compile``, many steps a call; the first call of a shape compiles, ~30-60 s, later calls
            and processes reuse the on-disk cache, ~5-10 s) or ``"torchdiffeq"`` (the reference).
        record_every: recording interval (a multiple of dt); ``"auto"`` (default): the smallest multiple of dt
            that is >= 0.05 time units; None records the start and end only.
        record: names of the signals to record (None: those of ``DEFAULT_RECORD`` the system has).
        transient: T_tr of the metrics (spec §9).
        divergence_bound: a plant with max |state| above this is frozen and flagged (spec §7: 1e6).
        progress: a progress bar; None (default): on for runs of at least 2,000 steps when stderr is a
            terminal.
        commit: write the final state back into the modules' buffers (a later call warm-starts).
        discontinuity: ``"step_start"`` (spec §7 since 2026-12-15: piecewise-constant disturbances held at
            the step's start; their jump times must be grid points) or ``"stage"`` (the earlier scheme).
        threads: intra-op threads during the run (default 1, see the module docstring; None: torch's).
        workers: processes the plants are split over (:mod:`torch_adaptive.sim._parallel`); ``"auto"``: two on a
            machine with two or more cores for compiled runs of >= 128 plants expected to take >= 30 s, else 1.
        history: ``"linear_u"`` (default: the earlier scheme of spec §7, u stored, linear interpolation, grid
            trapezoid metrics) or ``"cubic_v"`` (spec §7 "An order-4 scheme": v stored, cubic interpolation,
            saturation after the read, s = 0 a known discontinuity, the integral metrics as quadrature states,
            tv_u and the grid maxima (max_z1, peak_zeta, peak_v, peak_lam, peak_obs_err) refined by the
            extremum of the cubic through neighbouring samples; :mod:`torch_adaptive.sim._order4`; every path
            ("torchdiffeq" and "compiled" with events=False only; "auto" runs "fused"), a run from t_0 = 0,
            T_tr/dt and 0.75 T/dt whole).
        events: ``history="cubic_v"``, path ``"fused"``, method ``"rk4"`` only: split each plant's step at its
            events (t - tau(t) = 0, crossings of the saturation limits by v and by the delayed argument; spec
            §7 item 2); the batch runs max_b m_b + 1 sub-steps where any plant has events (zero-length padding).
            ``info["events_per_plant"]`` counts them, ``info["rhs_evaluations"]`` includes the sub-steps.
            Without events, the fused path still splits a plant's step at its known breaks (t - tau(t) = 0 where
            tau/dt is not whole, and t_s + tau with ``break_at_load_step``), as the reference does; the torchdiffeq
            (one grid for the batch) and compiled (fixed evaluations a step) paths do not.
        sharp_crossings: ``history="cubic_v"`` with events (default True; None: the default): a sub-step next to
            a crossing of v evaluates the current u on one branch of sat (u_min, v or u_max, classified at the
            sub-step's midpoint) on all its stages, and t* gets one Newton correction; False is the literal
            reading of spec §7 item 2 (u = sat(stage v) on every stage: an O(dt^3) local error at crossings).
        break_at_load_step: ``history="cubic_v"`` (default True; None: the default): a piecewise-constant
            disturbance's jump t_s (Example 2's load step, rule ``"step_start"``) is a known discontinuity of the
            v history too: no history stencil, crossing cubic or extremum refinement mixes samples across t_s,
            and with events the step is split at t - tau(t) = t_s. False: the literal reading (second order in y
            after t_s).
        allow_large: run even where the estimate of the run's memory (:mod:`torch_adaptive.sim._budget`) exceeds
            what the machine has available (default: a ValueError with the estimate, before any allocation).
        grad: record the autograd tape (default False: the run is under ``torch.no_grad()``, every result
            detached). With ``grad=True`` the metrics, the recorded series and the final state carry autograd
            history with respect to every tensor the system was built from: parameters passed as tensors with
            ``requires_grad=True`` (``build_example(..., overrides={"C_1": c1})``; a (B,) tensor per plant or a 0-d
            tensor for all plants; design, observer and plant parameters, initial values), so
            ``result.metrics["rms_z1"].sum().backward()`` fills ``c1.grad``. Path ``"fused"`` only (``"auto"``
            picks it; ``"compiled"`` and ``"torchdiffeq"`` are refused: no autograd through compiled kernels,
            in-place queue writes), ``history="linear_u"`` only, one process (``workers`` 1 or ``"auto"``). A
            plant that diverges is frozen as without gradients, and its step is redone with its rates masked, so
            its gradient stays finite (its own state is constant from then on) and its neighbours' are
            unaffected. The committed state (``commit=True``) is detached: a warm start begins a fresh tape; the
            loop's build is on the tape too (build it again for the next gradient, or ``retain_graph=True``). A
            system that holds a tensor requiring grad is refused with ``grad=False`` (an error naming ``grad``).
            The tape costs about :func:`~torch_adaptive.sim._budget.tape_bytes_per_step` a step, checked with the
            rest of the run's memory (``allow_large``). See docs/gradients.md.
        checkpoint: ``grad=True`` only: keep the tape of one chunk of this many steps at a time
            (gradient checkpointing: each chunk runs without a tape, and again with one during the backward pass,
            about one extra forward pass; the tape shrinks from K steps to ``checkpoint`` steps plus one carried
            state a chunk). The gradients are those of the plain tape (the same operations, in the same order).
            None (default): the whole tape.

    Returns:
        A :class:`~torch_adaptive.sim._results.SimResult`.
    """
    if method not in SOLVERS:
        raise ValueError(f"method: unknown solver {method!r}; expected one of {SOLVERS}")
    if not isinstance(system, DelaySystem):
        raise TypeError(f"system: expected a delay system (batch, delay, history, pack(), commit(), evaluate(), "
                        f"pushed_signal(): torch_adaptive.base._protocols.DelaySystem), got {type(system).__name__}")
    if path not in PATHS:
        raise ValueError(f"path: unknown path {path!r}; expected one of {PATHS}")
    if discontinuity not in DISCONTINUITY_RULES:
        raise ValueError(f"discontinuity: expected one of {DISCONTINUITY_RULES}, got {discontinuity!r}")
    if history not in HISTORY_SCHEMES:
        raise ValueError(f"history: expected one of {HISTORY_SCHEMES}, got {history!r}")
    if not divergence_bound > 0:
        raise ValueError(f"divergence_bound: expected > 0, got {divergence_bound!r}")
    if not isinstance(allow_large, bool):
        raise TypeError(f"allow_large: expected True or False, got {allow_large!r}")
    path = _check_grad_options(system, grad, checkpoint, path, history, workers)
    state0 = system.pack()
    dtype, device = state0.dtype, state0.device
    t_start = float(system.clock) if isinstance(system, WarmStartable) else 0.0
    steps = _grid_steps(t_end, dt)  # the grid itself once the run's size is checked
    check_transient(transient, t_end)  # 0 <= T_tr < T: spec §9's windows need a sample after T_tr
    if history == "cubic_v":
        _check_order4_options(method, path, t_start, events)
        for name, value in (("sharp_crossings", sharp_crossings), ("break_at_load_step", break_at_load_step)):
            if value is not None and not isinstance(value, bool):
                raise ValueError(f"{name}: expected True, False or None, got {value!r}")
        sharp_crossings = DEFAULT_SHARP_CROSSINGS if sharp_crossings is None else sharp_crossings
        break_at_load_step = DEFAULT_BREAK_AT_LOAD_STEP if break_at_load_step is None else break_at_load_step
    elif events:
        raise ValueError("events: event splits belong to history='cubic_v' (spec §7 item 2); history='linear_u' "
                         "is the earlier scheme, kept as it was")
    elif sharp_crossings is not None or break_at_load_step is not None:
        raise ValueError("sharp_crossings, break_at_load_step: options of history='cubic_v'; history='linear_u' "
                         "is the earlier scheme, kept as it was")
    if record_every is None:
        stride = steps
    elif record_every == "auto":
        stride = max(1, math.ceil(DEFAULT_RECORD_EVERY / dt - 1e-9))
    else:
        step_count(record_every, dt, "record_every")  # record_every / dt, no overflow
        stride = whole_steps(record_every, dt)
        if stride is None:
            raise ValueError(f"record_every: expected a positive multiple of dt={dt}, got {record_every!r}")
    # sizes before work (sim/_budget.py): counts and memory from the arguments, before the grid and the queue
    delay_slots(system.delay.max_delay, dt)  # tau / dt overflowing: an error naming tau
    check_fits(estimate_run(
        batch=system.batch, state_size=state0.shape[1], t_end=t_end, dt=dt, max_delay=system.delay.max_delay,
        record_stride=stride, record_width=record_width_bound(system, record, DEFAULT_RECORD),
        stages=STAGES[method], itemsize=state0.element_size(), queue_slots=queue_slots(system.delay.max_delay, dt),
        substeps=1, tape_bytes_per_step=_tape_per_step(system, state0, method, dt, t_end, grad, checkpoint)),
        allow_large=allow_large, what="simulate: the run")  # sub-steps (the order-4 scheme): none yet
    grid = _grid_times(steps, dt, dtype, device, t_start)
    if discontinuity == "step_start":
        check_discontinuities(system, dt, t_start, t_end)
    if path == "auto":
        path = _auto_path(system, steps) if history == "linear_u" else "fused"
    elif path == "compiled" and not getattr(system, "compilable", True):
        raise ValueError("path: 'compiled' is not available for this system (no_dsc's nested forward-mode AD "
                         "cannot be traced by torch.compile); use 'fused' or 'auto'")
    queue = DelayLine(system.batch, dt, system.delay.max_delay, system.history, dtype=dtype, device=device,
                      capacity=queue_slots(system.delay.max_delay, dt))
    check_delay_on_grid(system.delay, grid, dt, queue.capacity)
    workers = _resolve_workers(workers, system, path, steps)
    if workers > 1:  # every input is valid: split the plants over processes

        kwargs = dict(t_end=t_end, dt=dt, method=method, path=path, record_every=record_every, record=record,
                      transient=transient, divergence_bound=divergence_bound, commit=commit,
                      discontinuity=discontinuity, threads=1 if threads is None else threads, history=history,
                      events=events, allow_large=True,  # the whole batch was checked here
                      **({} if history == "linear_u" else dict(sharp_crossings=sharp_crossings,
                                                               break_at_load_step=break_at_load_step)))
        return simulate_in_processes(simulate, system, workers, kwargs)
    if isinstance(system, WarmStartable):
        system.restore_input_history(queue)  # a warm start continues the delay history
    if progress is None:
        progress = steps >= PROGRESS_MIN_STEPS and sys.stderr.isatty()
    bar = _Progress(steps, progress)
    started = time.perf_counter()
    with (torch.enable_grad() if grad else torch.no_grad()), intra_op_threads(threads):
        if path == "torchdiffeq" and history == "cubic_v":
            run = _run_order4_torchdiffeq(system, queue, grid, steps, stride, record, transient, t_end, dt, method,
                                          divergence_bound, discontinuity, state0, bar, break_at_load_step)
        elif path == "torchdiffeq":
            run = _run_torchdiffeq(system, queue, grid, steps, stride, record, transient, t_end, dt, method,
                                   divergence_bound, discontinuity, state0, bar)
        else:
            run = _run_fused(system, queue, grid, steps, stride, record, transient, t_end, dt, method,
                             divergence_bound, discontinuity, state0, bar, compiled=path == "compiled",
                             history=history, events=events,
                             order4=dict(sharp_crossings=sharp_crossings, break_at_load_step=break_at_load_step),
                             grad=grad, checkpoint=checkpoint)
            path = run.pop("path")
    extra = run.pop("extra", {})
    bar.close()
    wall = time.perf_counter() - started
    state = run["state"]
    if commit:
        if grad:  # the committed state and history are detached: a warm start begins a fresh tape
            queue.samples = queue.samples.detach()
        system.commit(state.detach() if grad else state)
        if isinstance(system, WarmStartable):
            saturate = HistoryV(system).saturate
            if history == "cubic_v" and saturate is not None:  # the stored v as u_k = sat(v_k), the linear_u queue
                queue.samples.copy_(saturate(queue.samples.t()).t())
            system.store_input_history(queue, t_start + steps * dt)
    return SimResult(
        t=run["t"], series=run["series"], metrics=run["metrics"], bounded=run["active"].clone(),
        t_div=run["t_div"], final_state=state,
        info=dict(dt=dt, t_end=t_end, steps=steps, method=method, path=path, wall_s=wall, batch=system.batch,
                  dtype=str(dtype).replace("torch.", ""), discontinuity=discontinuity,
                  threads=torch.get_num_threads() if threads is None else threads,
                  rhs_evaluations=steps * {"rk4": 4, "midpoint": 2, "euler": 1}[method] + extra.get("extra_rhs", 0),
                  **({} if history == "linear_u" else dict(history=history, events=events,
                                                           sharp_crossings=sharp_crossings and events,
                                                           break_at_load_step=break_at_load_step)),
                  **{k: v for k, v in extra.items() if k != "extra_rhs"}),
    )


def _grad_sources(system) -> dict[str, Tensor]:
    """The tensors of ``system`` (buffers, parameters, tensor attributes of its modules) requiring grad, by name
    (each tensor once)."""
    if not isinstance(system, torch.nn.Module):
        return {}
    found, seen = {}, set()
    for prefix, module in system.named_modules():
        tensors = dict(module.named_parameters(recurse=False))
        tensors.update(module.named_buffers(recurse=False))
        tensors.update((k, v) for k, v in vars(module).items() if isinstance(v, Tensor))
        for name, v in tensors.items():
            if v.requires_grad and id(v) not in seen:
                seen.add(id(v))
                found[f"{prefix}.{name}" if prefix else name] = v
    return found


def _check_grad_options(system, grad, checkpoint, path: str, history: str, workers) -> str:
    """The path of a run (``"auto"`` -> ``"fused"`` under ``grad``); an error naming the option otherwise."""
    if not isinstance(grad, bool):
        raise TypeError(f"grad: expected True or False, got {grad!r}")
    if checkpoint is not None:
        if isinstance(checkpoint, bool) or not isinstance(checkpoint, int) or checkpoint < 1:
            raise ValueError(f"checkpoint: expected None or a whole number of steps >= 1, got {checkpoint!r}")
        if not grad:
            raise ValueError("checkpoint: chunked recomputation of the tape needs grad=True")
    if not grad:
        sources = _grad_sources(system)
        if sources:
            raise ValueError(
                f"grad: the system holds tensors that require grad ({', '.join(list(sources)[:4])}"
                f"{', ...' if len(sources) > 4 else ''}: parameters passed as tensors with requires_grad=True); "
                f"pass grad=True to differentiate through the run, or pass detached values")
        return path
    if path == "compiled":
        raise ValueError("path: 'compiled' has no autograd (torch.compile'd steps run without a tape); with "
                         "grad=True use path='fused' or 'auto'")
    if path == "torchdiffeq":
        raise ValueError("path: 'torchdiffeq' writes its delay queue and the divergence freeze in place, which "
                         "autograd cannot differentiate; with grad=True use path='fused' or 'auto'")
    if history != "linear_u":
        raise ValueError(f"history: {history!r} has no gradient support yet (its order-4 step freezes diverged "
                         f"plants without the guard against NaN gradients); with grad=True use history='linear_u'")
    if workers not in (1, "auto"):
        raise ValueError(f"workers: the tape cannot cross processes; with grad=True expected 1 or 'auto', got "
                         f"{workers!r}")
    return "fused"


def _tape_per_step(system, state0: Tensor, method: str, dt: float, t_end: float, grad: bool,
                   checkpoint: int | None) -> int:
    """Bytes of autograd tape a step (sim/_budget.py's model; 0 without ``grad``), spread over the steps when
    ``checkpoint`` keeps one chunk of the tape plus a carried state a chunk."""
    if not grad:
        return 0
    batch, size = state0.shape
    slots = queue_slots(system.delay.max_delay, dt)
    per_step = tape_bytes_per_step(batch=batch, state_size=size, stages=STAGES[method],
                                   itemsize=state0.element_size(), queue_slots=slots)
    if checkpoint is None:
        return per_step
    steps = step_count(t_end, dt)
    chunk = min(checkpoint, steps)
    carried = (batch * (size + slots) + METRIC_SLOTS * batch) * state0.element_size()  # a chunk's saved inputs
    # the rebuilt chunk and its backward's work (measured peak: 1.7x one chunk's tape, B = 1, 400 steps by 50)
    return math.ceil((2 * per_step * chunk + carried * math.ceil(steps / chunk)) / steps)


def _check_order4_options(method: str, path: str, t_start: float, events) -> None:
    """What ``history="cubic_v"`` supports so far (an error naming the argument otherwise)."""
    if not isinstance(events, bool):
        raise ValueError(f"events: expected True or False, got {events!r}")
    if events and path == "torchdiffeq":
        raise ValueError("events: per-plant step splits need path='fused' (torchdiffeq's shared grid cannot split "
                         "per plant); compare with torchdiffeq under events=False")
    if events and method != "rk4":
        raise ValueError(f"events: crossings are located from the 3/8 rule's stage values; expected method='rk4', "
                         f"got {method!r}")
    if path == "compiled" and events:  # the sub-step count of a step is data-dependent (max_b m_b + 1)
        raise ValueError("path: 'compiled' runs history='cubic_v' with events=False only (a step's sub-step count "
                         "depends on the data); use path='fused' (or 'auto') with events=True")
    if t_start != 0.0:
        raise ValueError(f"history: 'cubic_v' runs from t_0 = 0 only (s = 0 is the history's known "
                         f"discontinuity); this system's clock is {t_start:g}: reset() it, or history='linear_u'")


def _run_order4_torchdiffeq(system, queue, grid, steps, stride, record, transient, t_end, dt, method, bound,
                            discontinuity, state0, bar, break_at_load_step=False) -> dict:
    """The reference path under history="cubic_v" (torch_adaptive.sim._order4)."""
    probe = system.evaluate(grid[0], state0, queue.history.clone(), **hold_kwargs(system, discontinuity, grid[0]))
    only_stages = {} if "obs_err" in probe[1] else stage_kwargs(system)  # obs_err: a quadrature integrand
    return run_order4_torchdiffeq(
        system, queue, grid, steps, stride, record, transient, t_end, dt, method, bound, state0, bar,
        hold_kwargs=lambda t_hold: hold_kwargs(system, discontinuity, t_hold), stage_kwargs=only_stages,
        record_names=_record_names, record_times=_record_times, diverged=diverged,
        break_at_load_step=break_at_load_step, discontinuity=discontinuity)


def _record_times(steps: int, stride: int) -> list[int]:
    """Grid indices recorded: every ``stride``-th step and the last grid point."""
    ks = list(range(0, steps + 1, stride))
    return ks if ks[-1] == steps else ks + [steps]


def _final_point(system, queue: DelayLine, t_last: Tensor, state: Tensor, discontinuity: str):
    """Stage-1 signals at the last grid point t_K (no step follows, no push)."""
    kwargs = hold_kwargs(system, discontinuity, t_last)
    _, signals = system.evaluate(t_last, state, queue.read(t_last - system.delay(t_last)), **kwargs)
    return signals


def _record_names(record, signals) -> tuple[str, ...]:
    names = tuple(n for n in DEFAULT_RECORD if n in signals) if record is None else tuple(record)
    missing = [n for n in names if n not in signals]
    if missing:
        raise ValueError(f"record: unknown signal(s) {missing}; this system produces {sorted(signals)}")
    return names


def _run_fused(system, queue, grid, steps, stride, record, transient, t_end, dt, method, bound, discontinuity,
               state0, bar, compiled: bool, history: str = "linear_u", events: bool = False,
               order4: dict | None = None, grad: bool = False, checkpoint: int | None = None) -> dict:
    """The fused loop: one pure step function, eager or compiled (many steps a call); ``grad``: eager, the
    divergence guard on (StepConfig.guard), ``checkpoint``: the steps in chunks of that many (:class:`_Checkpoint`)."""
    dtype, device, batch = state0.dtype, state0.device, state0.shape[0]
    probe_signals = _final_point(system, queue, grid[0], state0, discontinuity)  # names and shapes only
    names = _record_names(record, probe_signals)
    shapes = {n: tuple(probe_signals[n].shape) for n in names}
    present = tuple(n for n in METRIC_SIGNALS if n in probe_signals)
    windows = MetricWindows(dt, float(transient), 0.75 * t_end, present)
    quadrature = (order4_windows(system, float(transient), t_end, dt, steps, tuple(probe_signals),
                                 discontinuity=discontinuity, **(order4 or {}))
                  if history == "cubic_v" else None)
    cfg = StepConfig(method, float(bound), discontinuity, present, names, queue.capacity,
                     lowrank=bool(LOWRANK_NETWORKS), quadrature=quadrature, events=events, guard=grad)
    step = make_step(system, queue, cfg)
    t_start = grid[0]
    # feature-major (N, B), row-major strides even for B = 1 (.contiguous() would keep the (1, N) strides)
    state_fm = torch.empty(state0.shape[::-1], dtype=dtype, device=device).copy_(state0.t())
    active = ~diverged(state0, bound)
    t_div = torch.where(active, torch.full((batch,), math.nan, dtype=dtype, device=device), t_start.expand(batch))
    metrics = metric_state(batch, windows, dtype, device)
    if quadrature is not None:  # quadrature states, tv_u's and the maxima's extremum refinement (spec §7 item 3)
        metrics.update(order4_state(batch, quadrature, present, dtype, device))
    counted = events or (quadrature is not None and not compiled)  # the eager order-4 step splits, events or not
    if counted:  # per plant: events split at; the batch: evaluations beyond steps x stages (lockstep)
        metrics.update(events_n=torch.zeros(batch, dtype=dtype, device=device),
                       lockstep_rhs=torch.zeros(batch, dtype=dtype, device=device))
    carry = StepCarry(state_fm, queue.samples.clone(), queue.count.clone(), active, t_div, metrics)
    keys = tuple(metrics)  # the order of the metrics in the carry's flat form
    width = sum(1 if len(shape) == 1 else shape[1] for shape in shapes.values())  # W, rows of a packed record
    blocks: list[Tensor] = []  # recorded (rows, W, B) blocks, in time order
    path, k = "fused", 0
    runner = None
    if compiled:
        runner = _compiled_chunk(system, step, cfg, RECORD_ROWS, keys,
                                 (tuple(carry.state.shape), tuple(carry.samples.shape)))
        rec = torch.zeros(RECORD_ROWS + 1, width, batch, dtype=dtype, device=device)
        # steps a call: a multiple of the stride holding at most RECORD_ROWS recorded steps, or (sparse
        # recording) at most one stride
        chunk = stride * max(1, min(RECORD_ROWS, CHUNK_STEPS // stride)) if stride <= CHUNK_STEPS else CHUNK_STEPS
        scalars = dict(stride=torch.tensor(stride), dt=torch.tensor(float(dt), dtype=dtype), t_start=t_start,
                       transient=torch.tensor(float(transient), dtype=dtype),
                       late_start=torch.tensor(0.75 * t_end, dtype=dtype))
        path = "compiled"
        while k < steps:
            n = min(chunk, steps - k)
            flat = carry.flat(keys)
            try:
                out = runner(torch.tensor(n), torch.tensor(k), scalars["stride"], scalars["dt"], scalars["t_start"],
                             scalars["transient"], scalars["late_start"], *flat[:CARRIED], rec, *flat[CARRIED:])
            except Exception as err:
                if k > 0 or not _is_toolchain_error(err):
                    raise
                warnings.warn(f"simulate: the compiled path could not be built ({type(err).__name__}: "
                              f"{str(err)[:300]}); using the eager fused path", stacklevel=3)
                runner, path = None, "fused"
                break
            rec_out = out[2 + CARRIED]  # out: (n, n, *carried tensors, the record block, *metrics)
            carry = StepCarry.of_flat((*out[2:2 + CARRIED], *out[3 + CARRIED:]), keys)
            recorded = sum(1 for j in range(k, k + n) if j % stride == 0)
            blocks.append(rec_out[:recorded].clone())
            k += n
            bar.advance(n)
    if runner is None and checkpoint is not None:
        sources = list(_grad_sources(system).values())  # what the chunks' tape ends at (the outer graph goes on)
        sources += [b.leak for b in lowrank_rows(system, cfg) if b.leak.requires_grad
                    and all(b.leak is not v for v in sources)]

        def chunk_of(first: int, last: int):
            def run_chunk(*flat):  # steps first..last - 1; flat: StepCarry.flat(keys)
                carry, rows = StepCarry.of_flat(flat, keys), []
                for j in range(first, last):
                    carry, signals = step(torch.tensor(j), t_start, windows, carry)
                    if j % stride == 0:
                        rows.append(_pack_record(signals, names))
                block = torch.stack(rows) if rows else carry.state.new_zeros(0, width, batch)  # (rows, W, B)
                return (*carry.flat(keys), block)
            return run_chunk

        for first in range(k, steps, checkpoint):
            last = min(first + checkpoint, steps)
            out = _Checkpoint.apply(chunk_of(first, last), CARRIED + len(keys), *carry.flat(keys), *sources)
            carry = StepCarry.of_flat(out[:-1], keys)
            if out[-1].shape[0]:
                blocks.append(out[-1])
            bar.advance(last - first)
    elif runner is None:
        rows = []
        for j in range(k, steps):
            carry, signals = step(torch.tensor(j), t_start, windows, carry)
            if j % stride == 0:
                rows.append(_pack_record(signals, names))
            if j % 200 == 0:
                bar.advance(min(200, steps - j))
        if rows:
            blocks.append(torch.stack(rows))
    state_fm, samples, count, active, t_div, metrics = carry
    queue.samples.copy_(samples)
    queue.count.copy_(count)
    state = state_fm.t().clone()
    # the last grid point t_K = T: evaluate and account (no push)
    if quadrature is None:
        signals = _final_point(system, queue, grid[-1], state, discontinuity)
    else:
        _, signals = system.evaluate(grid[-1], state, final_read(system, queue, grid[-1], quadrature),
                                     **hold_kwargs(system, discontinuity, grid[-1]))
    metrics = metric_update(metrics, {n: signals[n] for n in present}, torch.tensor(steps * dt, dtype=dtype),
                            active, windows)
    ks = _record_times(steps, stride)  # every stride-th grid point from the loop, and t_K
    series = _unpack_record(torch.cat(blocks + [_pack_record(signals, names)[None]], dim=0), shapes)
    result = metric_result(metrics, windows, active, t_div)
    if quadrature is not None:
        result = order4_result(metrics, result, quadrature, system, queue, signals, active, dt)
    extra = {}
    if counted:
        extra = dict(events_per_plant=metrics["events_n"].clone(), extra_rhs=int(metrics["lockstep_rhs"][0]))
    return dict(state=state, t=grid[ks].clone(), series=series, active=active, t_div=t_div,
                metrics=result, path=path, extra=extra)


class _Checkpoint(torch.autograd.Function):
    """A chunk of steps whose tape is dropped after its forward and rebuilt during the backward pass.

    ``apply(run, n, *carried, *sources)``: ``run(*carried) -> outputs`` (the chunk: its first ``n`` inputs are
    the carried loop tensors); ``sources`` are the system's tensors that require grad (the parameters' buffers,
    which ``run`` reads from the modules). The forward runs under ``no_grad`` (no graph nodes: at small B the
    nodes, ~1 MB a step, are most of the tape); the backward runs the chunk again with the tape on, and takes
    the gradients with respect to the carried inputs and to ``sources`` (non-leaf tensors: the engine stops at
    them, and the outer graph carries their gradients on to the parameters). Unlike
    ``torch.utils.checkpoint(use_reentrant=True)`` this supports ``torch.autograd.grad`` and parameters that
    reach the chunk only through module buffers.
    """

    @staticmethod
    def forward(ctx, run, n, *tensors):
        ctx.run, ctx.n = run, n
        ctx.save_for_backward(*tensors[:n])
        ctx.sources = tensors[n:]
        with torch.no_grad():
            outputs = run(*tensors[:n])
        ctx.mark_non_differentiable(*(o for o in outputs if not o.is_floating_point()))
        return outputs

    @staticmethod
    def backward(ctx, *grads):
        carried = [t.detach().requires_grad_(t.is_floating_point()) for t in ctx.saved_tensors]
        with torch.enable_grad():
            outputs = ctx.run(*carried)
        pairs = [(o, g) for o, g in zip(outputs, grads) if g is not None and o.requires_grad]
        wanted = [t for t in carried if t.requires_grad] + list(ctx.sources)
        found = torch.autograd.grad([o for o, _ in pairs], wanted, [g for _, g in pairs], allow_unused=True) \
            if pairs else [None] * len(wanted)
        found = list(found)
        inputs = [found.pop(0) if t.requires_grad else None for t in carried]
        return (None, None, *inputs, *found)


def _is_toolchain_error(err: Exception) -> bool:
    """Errors of building compiled code (no C++ compiler, failed build), as opposed to a bug in the model."""
    text = f"{type(err).__name__} {err}".lower()
    return any(word in text for word in ("compiler", "invalid_cxx", "cppcompileerror", "inductorerror", "g++",
                                         "c++", "no such file", "calledprocesserror"))


class _TorchdiffeqFunc(torch.nn.Module):
    """The right-hand side for torchdiffeq, with ``callback_step`` pushing the delay queue."""

    def __init__(self, system, queue: DelayLine, discontinuity: str, active: Tensor) -> None:
        super().__init__()
        self.system, self.queue, self.discontinuity, self.active = system, queue, discontinuity, active
        self.stage_kwargs = stage_kwargs(system)
        self.t_hold: Tensor | None = None  # the current step's start (set by callback_step)
        self.on_step = None

    def forward(self, t: Tensor, state: Tensor) -> Tensor:
        u_delayed = self.queue.read(t - self.system.delay(t))  # u(t - tau(t)), spec §7
        kwargs = dict(self.stage_kwargs, **hold_kwargs(self.system, self.discontinuity, self.t_hold))
        dstate, _ = self.system.evaluate(t, state, u_delayed, **kwargs)
        return torch.where(self.active[:, None], dstate, torch.zeros_like(dstate))

    def callback_step(self, t0: Tensor, y0: Tensor, dt: Tensor) -> None:
        self.t_hold = t0
        self.on_step(t0, y0)


def _run_torchdiffeq(system, queue, grid, steps, stride, record, transient, t_end, dt, method, bound,
                     discontinuity, state0, bar) -> dict:
    """The reference path: torchdiffeq's fixed-grid solver, the queue pushed from ``callback_step``."""
    batch, dtype = state0.shape[0], state0.dtype
    metrics = OnlineMetrics(batch, dt, t_end, transient, dtype, state0.device)
    active = ~diverged(state0, bound)
    t_div = torch.where(active, torch.full((batch,), math.nan, dtype=dtype), grid[0].expand(batch))
    func = _TorchdiffeqFunc(system, queue, discontinuity, active)
    series: dict[str, list[Tensor]] = {}
    names: list[tuple[str, ...]] = []
    progress = {"k": 0, "last_good": state0.clone()}

    def observe(k: int, signals: dict[str, Tensor]) -> None:
        if not names:
            names.append(_record_names(record, signals))
        metrics.update(k * dt, signals, func.active)
        if k % stride == 0 or k == steps:
            for n in names[0]:
                series.setdefault(n, []).append(signals[n].clone())

    def on_step(t0: Tensor, y0: Tensor) -> None:
        k = progress["k"]
        newly = diverged(y0, bound) & func.active
        if bool(newly.any()):  # freeze at the last finite state (in place: torchdiffeq continues from y0)
            y0[newly] = progress["last_good"][newly]
            t_div[newly] = grid[k]
            func.active = func.active & ~newly
        progress["last_good"] = y0.clone()
        _, signals = system.evaluate(t0, y0, queue.read(t0 - system.delay(t0)),
                                     **hold_kwargs(system, discontinuity, t0))
        observe(k, signals)
        queue.push(system.pushed_signal(signals))
        progress["k"] = k + 1
        if k % 200 == 0:
            bar.advance(min(200, steps - k))

    func.on_step = on_step
    import torchdiffeq  # here, not at the top: it imports scipy.integrate (~0.5 s), which only this path needs

    solution = torchdiffeq.odeint(func, state0, grid[[0, -1]], method=method,
                                  options={"grid_constructor": lambda f, y0, t: grid})
    state = solution[-1].clone()
    newly = diverged(state, bound) & func.active
    if bool(newly.any()):
        state[newly] = progress["last_good"][newly]
        t_div[newly] = grid[-1]
        func.active = func.active & ~newly
    observe(steps, _final_point(system, queue, grid[-1], state, discontinuity))
    ks = _record_times(steps, stride)
    return dict(state=state, t=grid[ks].clone(), series={n: torch.stack(v) for n, v in series.items()},
                active=func.active, t_div=t_div, metrics=metrics.result(func.active, t_div))
