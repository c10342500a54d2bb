"""One fused Runge-Kutta step as a pure function of tensors (spec §7), built once for a run.

:func:`make_step` returns ``step(k, t_start, windows, carry) -> (carry, signals)`` (:class:`~._carry.StepCarry`):
the body of the eager fused loop, of the checkpointed chunks and of the compiled call. One step is, in order:

1. stage 1 at t_k = t_0 + k dt, reading u(t_k - tau(t_k)) from the queue (linear interpolation, spec §7); its
   u(t_k) is the ``pending`` sample that the later stages' reads see;
2. the grid metrics at t_k (spec §9);
3. the tableau's other stages (:func:`rk_step`, torchdiffeq's arithmetic), the rates of frozen plants set to 0;
4. the push of u(t_k) into the queue;
5. the divergence check of the new state: a plant that diverges is frozen at its state at t_k and flagged at
   t_{k+1} (with ``StepConfig.guard``, under ``grad=True``, the step is redone with its rates masked, so its
   tape stays finite).

What the tableau integrates is the step's *frame*, a carry transform: the state as it is (dense), or, for the
states a system declares in ``lowrank_states()`` (sigma-modified networks on separable bases, e.g. W_S, (74)),
the coefficients of the low-rank update (:mod:`torch_adaptive.control._lowrank`), materialised into the state
once at the end of the step. Every other line of the step is shared. The order-4 scheme (``history="cubic_v"``)
has a step of its own (:func:`~._order4.make_order4_step`), with the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..base._protocols import LowRankCapable
from ..control._lowrank import LowRankStage, coefficient_rate, materialise
from ._carry import StepCarry
from ._history import DelayLine, read_queue
from ._metrics import MetricWindows, metric_update
from ._order4 import make_order4_step
from ._tableau import TABLEAUX

STAGES = {"euler": 1, "midpoint": 2, "rk4": 4}


@dataclass(frozen=True)
class StepConfig:
    """The static constants of a run's step (with the system and the shapes: the compiled step's cache key).

    The step dt, the clock t_0 and the metric windows are tensors passed at run time, and the queue's
    length is rounded up (``_simulate.queue_slots``), so runs of other steps, horizons, transients or warm
    starts reuse one compiled step.
    """

    method: str
    bound: float
    discontinuity: str
    present: tuple[str, ...]  # metric signals the system produces
    record: tuple[str, ...]  # signals recorded (in the order of the packed record rows)
    capacity: int  # queue slots L
    lowrank: bool = False  # carry the system's lowrank_states() in low rank (LOWRANK_NETWORKS)
    quadrature: object = None  # history="cubic_v": its QuadratureWindows (the order-4 scheme, spec §7); None: linear_u
    events: bool = False  # history="cubic_v": split steps at events, per plant (spec §7 item 2)
    # grad=True: a plant that diverges in a step has the step redone with its rates masked (finite tape, no NaN
    # gradients); eager only (a host sync on the rare step with a divergence)
    guard: bool = False


def diverged(state: Tensor, bound: float) -> Tensor:
    """(B,) True where a state entry is non-finite or |entry| > bound (NaN compares False), (B, N) state."""
    return ~(state.abs() <= bound).all(dim=1)


def diverged_columns(state_fm: Tensor, bound: float) -> Tensor:
    """:func:`diverged` of a feature-major (N, B) state (NaN propagates through amax and fails the comparison;
    one reduction, cheaper when compiled)."""
    return ~(state_fm.abs().amax(dim=0) <= bound)


def rk_step(f, method: str, t0: Tensor, t1: Tensor, y0: Tensor, k1: Tensor) -> Tensor:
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


def stage_kwargs(system) -> dict:
    """Keyword arguments for stage-only evaluations (signals unused): skip the monitoring signals."""
    return {"monitor_signals": False} if getattr(system, "supports_monitor_signals", False) else {}


def hold_kwargs(system, discontinuity: str, t_hold: Tensor) -> dict:
    """``t_hold`` (the step's start) for systems with known discontinuities (spec §7)."""
    if discontinuity == "step_start" and getattr(system, "supports_step_start", False):
        return {"t_hold": t_hold}
    return {}


# ------------------------------------------------------------------------------------------- the frames
@dataclass(frozen=True)
class LowRankRows:
    """One low-rank state of the fused step: its rows [start, start + size) of the (N, B) state."""

    name: str
    start: int
    size: int
    leak: Tensor  # sigma, (B,)
    weights_ref: float  # W^0


def lowrank_rows(system, cfg: StepConfig) -> list[LowRankRows]:
    """The low-rank states of the system (in state order), [] when off or not supported (feature-major only)."""
    if not (cfg.lowrank and isinstance(system, LowRankCapable) and system.supports_feature_major):
        return []
    declared = system.lowrank_states()
    out, start = [], 0
    for name, size in system.state_layout():
        if name in declared:
            _, leak, weights_ref = declared[name]
            out.append(LowRankRows(name, start, size, leak, float(weights_ref)))
        start += size
    return out


def _identity(y: Tensor) -> Tensor:
    return y


def _nothing() -> None:
    return None


def dense_frame(evaluate):
    """The identity carry transform: the tableau integrates the (N, B) state itself.

    ``begin(state_fm, t0) -> (y0, on, finish, restart)``: the tableau's initial value, its evaluation
    ``on(t, y, u_delayed, stage) -> (d, signals)`` (known discontinuities held at t0), the new state from the
    tableau's end value, and what the guard's rerun resets (nothing here).
    """

    def begin(state_fm: Tensor, t0: Tensor):
        def on(t: Tensor, y: Tensor, u_delayed: Tensor, stage: bool):
            return evaluate(t, y, u_delayed, t0, stage=stage)

        return state_fm, on, _identity, _nothing

    return begin


def lowrank_frame(system, cfg: StepConfig, lowrank: list[LowRankRows]):
    """The low-rank carry transform (:mod:`torch_adaptive.control._lowrank`), same ``begin`` as :func:`dense_frame`.

    The tableau runs on the dense rows plus, per low-rank state, the J + 1 coefficient rows (c, beta_1..beta_J)
    of W_stage = W_k + c (W_k - W^0) + sum_j beta_j S_j (J: the method's stages), which start at 0 each step;
    stage j's regressor factors are kept, and W_{k+1} is materialised once from the end coefficients (a frozen
    plant's coefficients stay exactly 0, so its weights stay bit for bit). The guard's rerun keeps stage 1's
    factors (its rate is reused) and drops the others.
    """
    only_stages = stage_kwargs(system)
    slots = STAGES[cfg.method]
    total = sum(size for _, size in system.state_layout())
    dense_slices, start = [], 0  # (start, stop) of the rows carried dense, in state order
    for block in lowrank:
        if block.start > start:
            dense_slices.append((start, block.start))
        start = block.start + block.size
    if total > start:
        dense_slices.append((start, total))
    dense_rows = sum(stop - begin for begin, stop in dense_slices)

    def begin(state_fm: Tensor, t0: Tensor):
        bases = [state_fm[b.start:b.start + b.size] for b in lowrank]  # W_k, (r, B) each
        factors: list[list[list[Tensor]]] = [[] for _ in lowrank]  # per state, per stage: the basis factors

        def on(t: Tensor, y: Tensor, u_delayed: Tensor, stage: bool):
            index = len(factors[0])  # 0-based stage of this evaluation
            coefficients = [y[dense_rows + i * (slots + 1):dense_rows + (i + 1) * (slots + 1)]
                            for i in range(len(lowrank))]  # (1 + J, B) each
            stages = {
                b.name: LowRankStage(bases[i], b.weights_ref, None if index == 0 else coefficients[i][0],
                                     [(coefficients[i][1 + j], factors[i][j]) for j in range(index)])
                for i, b in enumerate(lowrank)}
            kwargs = dict(hold_kwargs(system, cfg.discontinuity, t0), **(only_stages if stage else {}))
            d, signals, rates = system.evaluate_lowrank(t, y[:dense_rows], u_delayed, stages, feature_major=True,
                                                        **kwargs)
            parts = [d]
            for i, b in enumerate(lowrank):
                rate = rates[b.name]
                factors[i].append(rate.factors)
                parts.append(coefficient_rate(rate, coefficients[i], b.leak, index))  # (74) on (c, beta)
            return torch.cat(parts, dim=0), signals

        def finish(y1: Tensor) -> Tensor:
            parts, offset, position = [], 0, 0
            for i, b in enumerate(lowrank):  # reassemble the (N, B) state in state order
                while offset < len(dense_slices) and dense_slices[offset][0] < b.start:
                    first, stop = dense_slices[offset]
                    parts.append(y1[position:position + stop - first])
                    position += stop - first
                    offset += 1
                end = y1[dense_rows + i * (slots + 1):dense_rows + (i + 1) * (slots + 1)]  # (c, beta_1..beta_J)
                parts.append(materialise(bases[i], b.weights_ref, end, factors[i]))  # W_{k+1}
            for first, stop in dense_slices[offset:]:
                parts.append(y1[position:position + stop - first])
                position += stop - first
            return torch.cat(parts, dim=0)

        def restart() -> None:
            for stage_factors in factors:  # keep stage 1's factors (d0 is reused), drop the rest
                del stage_factors[1:]

        y0 = torch.cat([state_fm[first:stop] for first, stop in dense_slices]
                       + [state_fm.new_zeros(slots + 1, state_fm.shape[1]) for _ in lowrank], dim=0)
        return y0, on, finish, restart

    return begin


# --------------------------------------------------------------------------------------------- the step
def make_step(system, queue: DelayLine, cfg: StepConfig):
    """The whole step of a run: ``step(k, t_start, windows, carry) -> (carry, signals)`` (module docstring).

    ``signals`` are stage 1's (at t_k), for the record. The state is feature-major, (N, B): every per-plant signal
    is a contiguous row, so compiled loops vectorise along the plants.
    """
    history, rows = queue.history, queue._rows
    capacity = cfg.capacity
    only_stages = stage_kwargs(system)
    feature_major = getattr(system, "supports_feature_major", False)

    def evaluate(t: Tensor, state_fm: Tensor, u_delayed: Tensor, t_hold: Tensor, stage: bool):
        kwargs = dict(hold_kwargs(system, cfg.discontinuity, t_hold), **(only_stages if stage else {}))
        if feature_major:
            return system.evaluate(t, state_fm, u_delayed, feature_major=True, **kwargs)
        d, signals = system.evaluate(t, state_fm.t(), u_delayed, **kwargs)  # a plain system: (B, N) views
        return d.t(), signals

    if cfg.quadrature is not None:  # history="cubic_v": the order-4 scheme (spec §7), dense rows
        return make_order4_step(system, queue, cfg, TABLEAUX[cfg.method], cfg.quadrature, evaluate,
                                "quad_obs_tr" not in cfg.quadrature.keys, metric_update, diverged, events=cfg.events)
    lowrank = lowrank_rows(system, cfg)
    begin = lowrank_frame(system, cfg, lowrank) if lowrank else dense_frame(evaluate)

    def step(k: Tensor, t_start: Tensor, windows: MetricWindows, carry: StepCarry):
        state_fm, samples, count, active, t_div, metrics = carry
        dt = windows.dt  # the step, a float or a 0-d tensor
        steps_done = k.to(state_fm.dtype)
        t0 = t_start + steps_done * dt  # t_k = t_0 + k dt, 0-d (the grid's formula)
        t1 = t_start + (steps_done + 1) * dt

        def read(t: Tensor, pending: Tensor | None) -> Tensor:
            return read_queue(samples, count, history, rows, dt, t - system.delay(t), pending)  # u(t - tau)

        y0, on, finish, restart = begin(state_fm, t0)
        d0, signals = on(t0, y0, read(t0, None), stage=False)
        pending = system.pushed_signal(signals)  # u(t_k), pushed after the step
        metrics = metric_update(metrics, {n: signals[n] for n in cfg.present}, steps_done * dt, active,
                                windows)  # at t_k - t_0

        def stages(mask: Tensor) -> Tensor:  # the tableau with the rates of plants outside ``mask`` set to 0
            def f(t: Tensor, y: Tensor) -> Tensor:
                d, _ = on(t, y, read(t, pending), stage=True)
                return torch.where(mask[None, :], d, torch.zeros_like(d))

            k1 = torch.where(mask[None, :], d0, torch.zeros_like(d0))
            return finish(rk_step(f, cfg.method, t0, t1, y0, k1))

        new_state = stages(active)
        slot = torch.remainder(count, capacity).reshape(1)
        samples = samples.index_copy(1, slot, pending[:, None])  # push u(t_k) (spec §7)
        newly = diverged_columns(new_state, cfg.bound) & active  # freeze at the state at t_k, flag at t_{k+1}
        if cfg.guard and bool(newly.any()):
            restart()
            new_state = stages(active & ~newly)  # StepConfig.guard: the frozen plants' tape stays finite
        new_state = torch.where(newly[None, :], state_fm, new_state)
        t_div = torch.where(newly, t1.expand_as(t_div), t_div)
        return StepCarry(new_state, samples, count + 1, active & ~newly, t_div, metrics), signals

    return step
