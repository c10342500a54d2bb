"""The batched simulator: fixed-grid Runge-Kutta with the tensor delay queue (spec §7).

``simulate(system, t_end, dt)`` integrates any *delay system* (a
:class:`~torch_adaptive.closed_loop.ClosedLoop`, or anything with the same five members:
``batch``, ``delay``, ``history``, ``pack()``/``commit()``, ``evaluate(t, state, u_delayed)`` and
``pushed_signal(signals)``) for B plants at once. A system whose ``evaluate`` also takes
``feature_major=True`` (state and derivative (N, B)) says so with ``supports_feature_major = True``; one
whose ``evaluate`` takes ``monitor_signals=False`` (skip recording-only signals at stages 2-4) says so with
``supports_monitor_signals = True``.

Scheme (normative, spec §7): at each grid point t_k = k dt the system is evaluated at (t_k, y_k)
and the saturated control u(t_k) is pushed into the queue; the stages of step k then read
u(s - tau(s)) by linear interpolation (so tau >= dt is required). Two paths implement it:

* ``path="torchdiffeq"``: the reference: ``torchdiffeq.odeint`` with a fixed grid, the queue pushed
  from its ``callback_step`` hook (which re-evaluates the system at t_k: one extra evaluation a step);
* ``path="fused"``: the same tableau in a loop of our own that reuses the stage-1 evaluation.

After each step a plant whose state is non-finite or exceeds ``divergence_bound`` is frozen at
its last finite state (its derivative is masked to exactly 0) and flagged with its divergence time;
no batch reduction mixes plants, so its neighbours are unaffected.
"""

from __future__ import annotations

import math
import time

import torch
import torchdiffeq
from torch import Tensor

from .delay import DelayLine, check_delay_on_grid, read_queue
from .metrics import OnlineMetrics
from .results import SimResult

SOLVERS = ("rk4", "euler", "midpoint")
PATHS = ("torchdiffeq", "fused", "compiled", "auto")
METRIC_SIGNALS = ("z1", "u", "v", "nussbaum", "nussbaum2", "zeta", "zeta2", "lambda", "obs_err")
AUTO_COMPILE_PLANT_STEPS = 1_000_000  # "auto" compiles when B * steps reaches this (compiling costs ~20-40 s)
DEFAULT_RECORD = ("y", "y_ref", "v", "u", "x", "x_hat", "zeta", "nussbaum", "lambda", "z1", "zeta2", "h_hat", "I")


def _grid(t_end: float, dt: float, dtype: torch.dtype, device, t_start: float = 0.0) -> tuple[int, Tensor]:
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: expected a positive finite step, got {dt!r}")
    if not (isinstance(t_end, (int, float)) and t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end: expected a positive finite horizon, got {t_end!r}")
    steps = round(t_end / dt)
    if steps < 1 or abs(steps * dt - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"t_end: expected a whole number of steps dt={dt}, got t_end={t_end} ({t_end / dt} steps)")
    return steps, t_start + torch.arange(steps + 1, dtype=dtype, device=device) * dt  # t_k = t_0 + k dt


class _Monitor:
    """Everything done once per grid point: divergence check, queue push, metrics, recording."""

    def __init__(self, system, queue: DelayLine, steps: int, dt: float, stride: int, record: tuple[str, ...],
                 metrics: OnlineMetrics, bound: float, state0: Tensor, progress: bool) -> None:
        self.system, self.queue, self.steps, self.dt, self.stride = system, queue, steps, dt, stride
        self.record_names, self.metrics, self.bound = record, metrics, bound
        batch = state0.shape[0]
        self.active = torch.ones(batch, dtype=torch.bool, device=state0.device)
        self.t_div = torch.full((batch,), math.nan, dtype=state0.dtype, device=state0.device)
        self.last_good = state0.clone()
        self.n_rec = steps // stride + 1 + (1 if steps % stride else 0)
        self.series: dict[str, Tensor] = {}
        self.rec_index = 0
        self.rec_t: list[float] = []
        self.k = 0
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=steps, desc="simulate", unit="step", mininterval=0.5)

    def check(self, t: float, state: Tensor, bad: Tensor | None = None) -> Tensor:
        """Freeze plants whose state is non-finite or beyond the bound (in place); return the state.

        ``bad`` is the (B,) divergence flag of ``state`` if the caller computed it already.
        """
        if bad is None:
            bad = _diverged(state, self.bound)
        newly = bad & self.active
        if bool(newly.any()):
            state[newly] = self.last_good[newly]
            self.t_div[newly] = t
            self.active &= ~newly
            self.last_good = state.clone()
        elif not bool(self.active.all()):
            self.last_good = state.clone()
        else:
            self.last_good = state
        return state

    def observe(self, k: int, t: float, signals: dict[str, Tensor]) -> None:
        """Push u(t_k), accumulate metrics, record every ``stride`` steps and at the end."""
        if k < self.steps:
            self.queue.push(self.system.pushed_signal(signals))
        self.metrics.update(t, signals, self.active)
        if k % self.stride == 0 or k == self.steps:
            if not self.series:
                if self.record_names is None:
                    self.record_names = tuple(n for n in DEFAULT_RECORD if n in signals)
                missing = [n for n in self.record_names if n not in signals]
                if missing:
                    raise ValueError(f"record: unknown signal(s) {missing}; this system produces {sorted(signals)}")
                for name in self.record_names:
                    if name in signals:
                        value = signals[name]
                        self.series[name] = torch.empty((self.n_rec, *value.shape), dtype=value.dtype,
                                                        device=value.device)
            for name, buf in self.series.items():
                buf[self.rec_index] = signals[name]
            self.rec_t.append(t)
            self.rec_index += 1
        if self.bar is not None and k % 200 == 0:
            self.bar.update(min(200, self.steps - self.bar.n))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.update(self.steps - self.bar.n)
            self.bar.close()


class _TorchdiffeqFunc(torch.nn.Module):
    """The right-hand side for torchdiffeq, with ``callback_step`` pushing the delay queue."""

    def __init__(self, system, queue: DelayLine, monitor: _Monitor) -> None:
        super().__init__()
        self.system, self.queue, self.monitor = system, queue, monitor
        self.system_stage_kwargs = _stage_kwargs(system)

    def forward(self, t: Tensor, state: Tensor) -> Tensor:
        u_delayed = self.queue.read(t - self.system.delay(t))  # u(t - tau(t)), spec §7
        dstate, _ = self.system.evaluate(t, state, u_delayed, **self.system_stage_kwargs)
        return torch.where(self.monitor.active[:, None], dstate, torch.zeros_like(dstate))

    def callback_step(self, t0: Tensor, y0: Tensor, dt: Tensor) -> None:
        k = self.monitor.k
        t = self.monitor.t_start + k * self.monitor.dt
        self.monitor.check(t, y0)  # in place: frozen plants restart from their last finite state
        with torch.no_grad():
            _, signals = self.system.evaluate(t0, y0, self.queue.read(t0 - self.system.delay(t0)))
        self.monitor.observe(k, t, signals)
        self.monitor.k += 1


def _stage_kwargs(system) -> dict:
    """Keyword arguments for stage-only evaluations (signals unused): skip the monitoring signals."""
    return {"monitor_signals": False} if getattr(system, "supports_monitor_signals", False) else {}


def _rk_step(f, method: str, t0: Tensor, t1: Tensor, y0: Tensor, k1: Tensor) -> Tensor:
    """One step of the tableau torchdiffeq uses for ``method`` (rk4: the 3/8 rule), given k1 = f(t0, y0)."""
    dt = t1 - t0
    if method == "euler":
        return y0 + dt * k1
    if method == "midpoint":
        half = 0.5 * dt
        return y0 + dt * f(t0 + half, y0 + k1 * half)
    k2 = f(t0 + dt * (1 / 3), y0 + dt * k1 * (1 / 3))
    k3 = f(t0 + dt * (2 / 3), y0 + dt * (k2 - k1 * (1 / 3)))
    k4 = f(t1, y0 + dt * (k1 - k2 + k3))
    return y0 + (k1 + 3 * (k2 + k3) + k4) * dt * 0.125


def _diverged(state: Tensor, bound: float) -> Tensor:
    """(B,) True where a state entry is non-finite or |entry| > bound (NaN compares False)."""
    return ~(state.abs() <= bound).all(dim=1)


def _fused_step(system, queue: DelayLine, method: str, keep: tuple[str, ...], bound: float, compiled: bool):
    """One whole Runge-Kutta step as a pure function, optionally compiled (cached on the system).

    Stage 1 is evaluated once: its u(t_k) is handed to the later stages' queue reads as the
    ``pending`` sample (the monitor pushes it after the step), so the scheme is the one of the
    torchdiffeq path with one evaluation fewer.
    """
    history, rows, dt = queue.history, queue._rows, queue.dt
    if getattr(system, "supports_feature_major", False):
        stage_kwargs = _stage_kwargs(system)

        def evaluate(t: Tensor, state_fm: Tensor, u_delayed: Tensor, stage: bool = False):
            return system.evaluate(t, state_fm, u_delayed, feature_major=True, **(stage_kwargs if stage else {}))
    else:  # a plain five-member system: give it (B, N) views of the (N, B) state
        def evaluate(t: Tensor, state_fm: Tensor, u_delayed: Tensor, stage: bool = False):
            d, signals = system.evaluate(t, state_fm.t(), u_delayed)
            return d.t(), signals

    def step(t0: Tensor, t1: Tensor, state_fm: Tensor, samples: Tensor, count: Tensor, active: Tensor):
        """(N, B) state at t0 -> ((N, B) state at t1, (B,) divergence flags, stage-1 signals)."""
        def read(t: Tensor, pending: Tensor | None) -> Tensor:
            return read_queue(samples, count, history, rows, dt, t - system.delay(t), pending)

        d0, signals = evaluate(t0, state_fm, read(t0, None))
        pending = system.pushed_signal(signals)

        def f(t: Tensor, y: Tensor) -> Tensor:
            d, _ = evaluate(t, y, read(t, pending), stage=True)
            return torch.where(active[None, :], d, torch.zeros_like(d))

        k1 = torch.where(active[None, :], d0, torch.zeros_like(d0))
        new_state = _rk_step(f, method, t0, t1, state_fm, k1)
        kept = {k: v for k, v in signals.items() if k in keep}
        return new_state, _diverged(new_state.t(), bound), kept

    if not compiled:
        return step
    cache = system.__dict__.setdefault("_compiled_steps", {})
    # the closure captures u_pre (history) and dt: they are part of the key, with the shapes
    key = (method, keep, queue.samples.shape, dt, queue.samples.dtype, bound, tuple(history.tolist()))
    if key not in cache:
        cache[key] = torch.compile(step, fullgraph=True, dynamic=False)
    return cache[key]


def simulate(system, t_end: float, dt: float, *, method: str = "rk4", path: str = "auto",
             record_every: float | None = 0.05, record: tuple[str, ...] | None = None,
             transient: float = 0.0, divergence_bound: float = 1e6, progress: bool = False,
             commit: bool = True) -> SimResult:
    """Integrate B delay systems on [0, t_end] with a fixed step.

    Args:
        system: a :class:`~torch_adaptive.closed_loop.ClosedLoop` (or the same protocol).
        t_end: the horizon T, a whole number of steps; the run covers [t_0, t_0 + T], where t_0 is the
            system's committed clock (0 after building or ``reset()``; after a committed run, its end:
            a second call continues the trajectory, delay history included).
        dt: the step.
        method: ``"rk4"`` (torchdiffeq's 3/8 rule), ``"euler"`` or ``"midpoint"``.
        path: ``"auto"`` (default: ``"compiled"`` for long batched runs, else ``"fused"``), ``"fused"``
            (our own loop, eager), ``"compiled"`` (the fused step through ``torch.compile``; the first
            call of a shape compiles, ~30-60 s, later calls and processes reuse the on-disk cache) or
            ``"torchdiffeq"`` (the reference).
        record_every: recording interval (a multiple of dt); None records the start and end only.
        record: names of the signals to record (None: those of ``DEFAULT_RECORD`` the system has; a
            name the system does not produce raises ValueError at the first step).
        transient: T_tr of the metrics (spec §9).
        divergence_bound: a plant with max |state| above this is frozen and flagged (spec §7: 1e6).
        progress: show a progress bar.
        commit: write the final state back into the modules' buffers (a later call warm-starts).

    Returns:
        A :class:`~torch_adaptive.results.SimResult`.
    """
    if method not in SOLVERS:
        raise ValueError(f"method: unknown solver {method!r}; expected one of {SOLVERS}")
    if path not in PATHS:
        raise ValueError(f"path: unknown path {path!r}; expected one of {PATHS}")
    if not divergence_bound > 0:
        raise ValueError(f"divergence_bound: expected > 0, got {divergence_bound!r}")
    state0 = system.pack()
    dtype, device = state0.dtype, state0.device
    t_start = float(system.clock) if hasattr(system, "clock") else 0.0
    steps, grid = _grid(t_end, dt, dtype, device, t_start)
    if record_every is None:
        stride = steps
    else:
        stride = round(record_every / dt)
        if stride < 1 or abs(stride * dt - record_every) > 1e-9 * max(1.0, record_every):
            raise ValueError(f"record_every: expected a positive multiple of dt={dt}, got {record_every!r}")
    compilable = getattr(system, "compilable", True)
    if path == "auto":
        path = "compiled" if compilable and system.batch * steps >= AUTO_COMPILE_PLANT_STEPS else "fused"
    elif path == "compiled" and not compilable:
        raise ValueError("path: 'compiled' is not available for this system (no_dsc's nested forward-mode AD "
                         "cannot be traced by torch.compile); use 'fused' or 'auto'")
    queue = DelayLine(system.batch, dt, system.delay.max_delay, system.history, dtype=dtype, device=device)
    check_delay_on_grid(system.delay, grid, dt, queue.capacity)
    if hasattr(system, "restore_input_history"):
        system.restore_input_history(queue)  # a warm start continues the delay history
    metrics = OnlineMetrics(system.batch, dt, t_end, transient, dtype, device)
    monitor = _Monitor(system, queue, steps, dt, stride, record, metrics, divergence_bound, state0, progress)
    monitor.t_start = t_start
    started = time.perf_counter()
    with torch.no_grad():
        if path == "torchdiffeq":
            func = _TorchdiffeqFunc(system, queue, monitor)
            solution = torchdiffeq.odeint(func, state0, grid[[0, -1]], method=method,
                                          options={"grid_constructor": lambda f, y0, t: grid})
            state = solution[-1]
        else:
            step = _fused_step(system, queue, method, tuple(record or DEFAULT_RECORD) + METRIC_SIGNALS,
                               divergence_bound,
                               compiled=path == "compiled")
            # internally feature-major, (N, B): every per-plant signal is a contiguous row, so the
            # generated loops vectorise along the plants (ClosedLoop.evaluate(feature_major=True))
            state_fm = torch.empty(state0.shape[::-1], dtype=dtype, device=device).copy_(state0.t())  # row-major
            # strides even for B = 1 (.contiguous() would keep the (1, N) strides of a size-1 dimension)
            bad = _diverged(state0, divergence_bound)
            for k in range(steps):
                monitor.check(t_start + k * dt, state_fm.t(), bad)  # in place on the (B, N) view
                # after the first (guarded, maybe compiling) calls every call has the same shapes, strides,
                # dtypes and closure: evaluate only the guards that tell graphs apart (torch.compiler.set_stance)
                with torch.compiler.set_stance(skip_guard_eval_unsafe=path == "compiled" and k > 1):
                    state_fm, bad, signals = step(grid[k], grid[k + 1], state_fm, queue.samples, queue.count,
                                                  monitor.active)
                monitor.observe(k, t_start + k * dt, signals)  # pushes u(t_k) after the step (stages used `pending`)
            state = state_fm.t()
        # the last grid point t_K = T: check, evaluate, account (no push)
        state = monitor.check(t_start + steps * dt, state.clone())
        t_last = grid[-1]
        _, signals = system.evaluate(t_last, state, queue.read(t_last - system.delay(t_last)))
        monitor.observe(steps, t_start + steps * dt, signals)
    monitor.close()
    wall = time.perf_counter() - started
    if commit:
        system.commit(state)
        if hasattr(system, "store_input_history"):
            system.store_input_history(queue, t_start + steps * dt)
    bounded = monitor.active.clone()
    return SimResult(
        t=torch.tensor(monitor.rec_t, dtype=dtype), series=monitor.series,
        metrics=metrics.result(bounded, monitor.t_div), bounded=bounded, t_div=monitor.t_div, final_state=state,
        info=dict(dt=dt, t_end=t_end, steps=steps, method=method, path=path, wall_s=wall, batch=system.batch,
                  dtype=str(dtype).replace("torch.", "")),
    )
