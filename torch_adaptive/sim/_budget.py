"""Sizes before work: a run's counts and memory, estimated from its arguments and checked (issue 17, item 4).

Pure functions: arguments -> a :class:`RunSize` (steps, queue slots, recorded samples, bytes by part), and
:func:`check_fits`, which raises a one-line ``ValueError`` with the estimate when the run would not fit in the
memory the machine has available (``allow_large=True`` / ``--allow-large`` lets it through). The counts are
checked first (:func:`step_count`, :func:`delay_slots`, :func:`record_points`): a ratio that overflows a float
(``T = 1e308``, ``dt = 5e-324``, ``tau = 1e308``) or exceeds :data:`MAX_COUNT` is an error naming the parameter.

The memory model of a run of B plants with N states each, K steps, L queue slots, P recorded grid points of
W rows, J stages (itemsize b bytes), as the fused step allocates it (``sim/_simulate.py``):

* states: :data:`STATE_COPIES` x B N b: the state, its feature-major copy, the stage states and the J
  derivatives of the tableau, the frozen-plant ``where`` and the evaluation's temporaries (the RBF bases of
  the networks are (r, B), like the weights they multiply);
* queue: :data:`QUEUE_COPIES` x B L b (the queue's buffer, the run's clone and the copy each push makes);
* grid: (K + 1) b (the time grid t_k = t_0 + k dt);
* sub-steps: ``substeps`` a step (1 today; the order-4 scheme of spec §7 splits a plant's step at its events,
  coming from another helper) multiply the work and the tape, not the stored arrays;
* record: :data:`RECORD_COPIES` x P W B b (the recorded rows, their stacked blocks, the concatenated record)
  and :data:`POINT_OVERHEAD_BYTES` a point (its tensor objects);
* fixed: :data:`FIXED_BYTES` (the run's Python objects and allocator arenas, what dominates at B = 1);
* quadrature: the metric accumulators, :data:`METRIC_SLOTS` x B b (spec §9's running integrals and extrema);
* tape: ``tape_bytes_per_step`` x K where gradients are asked for (``simulate(grad=True)``:
  :func:`tape_bytes_per_step`, measured; with ``checkpoint=C``, the simulator passes the per-step share of
  twice C steps' tape, the rebuilt chunk and its backward, plus one carried state a chunk; 0 without gradients).

Measured (2026-12-18, the shared 2-core development machine, Example 2 ``proposed``, T = 40, dt = 0.04 (1,000
steps), default recording (every 2 steps: 501 points; W bounded as 25 rows, 14 real), ``path="fused"``; real = peak
RSS (``resource.getrusage`` maxrss) minus the RSS just before ``simulate``, a fresh process each;
estimate = :attr:`RunSize.total_bytes`, MiB):

    B = 1:    estimate   4.8, real   3.0 (ratio estimate / real 1.6)
    B = 64:   estimate  25.5, real  15.0 (1.7)
    B = 1024: estimate 341.1, real 192.8 (1.8)

so the estimate is on the safe side within a factor of 2 (``tests/test_sizes.py`` counts the bytes of a small
case by hand). The process's own baseline (Python, torch, the built loop: 0.29 GB RSS measured) is not part of
the estimate: it is already counted as used in the available memory the check compares with.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

MAX_COUNT = 2 ** 53  # steps, slots, samples: beyond this a float64 grid index k dt is no longer exact
STATE_COPIES = 16  # B x N arrays alive at once in a step (see the module docstring), rounded up
QUEUE_COPIES = 3  # the (B, L) queue: its buffer, the run's clone, the copy of the last push
RECORD_COPIES = 3  # the recorded (P, W, B) samples: rows, stacked blocks, the concatenation
METRIC_SLOTS = 64  # (B,) metric accumulators and per-plant flags, rounded up
FIXED_BYTES = 4 * 1024 ** 2  # a run's fixed overhead (Python objects, allocator arenas): measured ~3 MB at B = 1
POINT_OVERHEAD_BYTES = 1024  # a recorded point's tensor objects (the rows list), measured < 1 KB
MEMORY_SHARE = 0.9  # a run may use at most this share of the available memory
GIB = 1024 ** 3
TAPE_STATE_FACTOR = 3.0  # (B, N) tensors a stage keeps for the backward pass (tape_bytes_per_step), measured ~2.2
TAPE_STAGE_NODE_BYTES = 400 * 1024  # a stage's autograd graph nodes (tape_bytes_per_step), measured ~0.32 MB


def _count(ratio: float, what: str, detail: str) -> float:
    """``ratio`` if finite and at most :data:`MAX_COUNT`, else a ValueError naming ``what``."""
    if not math.isfinite(ratio) or ratio > MAX_COUNT:
        raise ValueError(f"{what}: {detail} = {ratio:g}, expected at most 2**53 = {MAX_COUNT:.3g} (a value this "
                         f"large overflows the grid)")
    return ratio


def _positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return float(value)


def step_count(t_end: float, dt: float, t_name: str = "T", dt_name: str = "dt") -> int:
    """K = T / dt rounded (not checked for being whole here), or a ValueError naming T and dt.

    >>> step_count(40.0, 0.04)
    1000
    """
    t_end, dt = _positive(t_end, t_name), _positive(dt, dt_name)
    ratio = _count(t_end / dt, f"{t_name}={t_end:g}, {dt_name}={dt:g}", f"{t_name}/{dt_name}")  # steps K = T/dt
    return round(ratio)


def delay_slots(max_delay: float, dt: float, name: str = "tau (input delay)") -> int:
    """The fewest queue slots that serve ``max_delay`` at step dt, ceil(tau / dt) + 3 (spec §7), checked.

    >>> delay_slots(0.18, 0.04)
    8
    """
    if isinstance(max_delay, bool) or not isinstance(max_delay, (int, float)) or not (
            max_delay >= 0 and math.isfinite(max_delay)):
        raise ValueError(f"{name}: expected a finite delay >= 0, got {max_delay!r}")
    dt = _positive(dt, "dt")
    ratio = _count(max_delay / dt, f"{name}={max_delay:g} at dt={dt:g}", "tau/dt")
    return int(math.ceil(ratio)) + 3


def record_points(steps: int, stride: int) -> int:
    """Grid points recorded: every ``stride``-th of 0..K and the last (``_record_times`` of the simulator)."""
    return steps // stride + 1 + (1 if steps % stride else 0)


@dataclass(frozen=True)
class RunSize:
    """What a run allocates, counted from its arguments (see the module docstring for the model).

    Attributes:
        batch: B. state_size: N, states a plant. steps: K. queue_slots: L. record_points: P.
        record_width: W, recorded rows a plant and point. stages: J. itemsize: bytes a number (8: float64).
        substeps: sub-steps a step (1; the order-4 scheme's event splits). tape_bytes_per_step: the autograd
        tape a step where gradients are asked for (0: none).
    """

    batch: int
    state_size: int
    steps: int
    queue_slots: int
    record_points: int
    record_width: int
    stages: int = 4
    itemsize: int = 8
    substeps: int = 1
    tape_bytes_per_step: int = 0

    @property
    def state_bytes(self) -> int:
        """The states and the step's work arrays (sub-steps reuse them)."""
        return STATE_COPIES * self.batch * self.state_size * self.itemsize

    @property
    def queue_bytes(self) -> int:
        """The (B, L) delay queue."""
        return QUEUE_COPIES * self.batch * self.queue_slots * self.itemsize

    @property
    def grid_bytes(self) -> int:
        """The time grid t_0..t_K."""
        return (self.steps + 1) * self.itemsize

    @property
    def record_bytes(self) -> int:
        """The recorded samples (P, W, B)."""
        return self.record_points * (RECORD_COPIES * self.record_width * self.batch * self.itemsize
                                     + POINT_OVERHEAD_BYTES)

    @property
    def quadrature_bytes(self) -> int:
        """The metrics' running integrals (spec §9), a few (B,) vectors."""
        return METRIC_SLOTS * self.batch * self.itemsize

    @property
    def tape_bytes(self) -> int:
        """The autograd tape of K steps x sub-steps (0 without gradients)."""
        return self.tape_bytes_per_step * self.steps * self.substeps

    @property
    def total_bytes(self) -> int:
        """Everything above."""
        return sum(self.parts().values())

    def largest(self) -> str:
        """The name of the largest part (``"record"``, ``"queue"``, ...)."""
        parts = self.parts()
        return max(parts, key=parts.get)

    def parts(self) -> dict[str, int]:
        """Bytes by part."""
        return {"states": self.state_bytes, "queue": self.queue_bytes, "grid": self.grid_bytes,
                "record": self.record_bytes, "quadrature": self.quadrature_bytes, "tape": self.tape_bytes,
                "fixed": FIXED_BYTES}

    def describe(self) -> str:
        """One line: the total, the counts and the parts above 1 % of it."""
        total = self.total_bytes
        shown = ", ".join(f"{name} {format_bytes(size)}" for name, size in self.parts().items()
                          if size >= 0.01 * total)
        return (f"{format_bytes(total)} for {self.batch} plant(s) x {self.state_size} states, {self.steps} steps, "
                f"{self.queue_slots} queue slots, {self.record_points} recorded points x {self.record_width} rows "
                f"({shown})")


def estimate_run(*, batch: int, state_size: int, t_end: float, dt: float, max_delay: float,
                 record_stride: int | None, record_width: int, stages: int = 4, itemsize: int = 8,
                 queue_slots: int | None = None, substeps: int = 1, tape_bytes_per_step: int = 0) -> RunSize:
    """The :class:`RunSize` of a run, from its arguments (counts checked: one-line errors naming the parameter).

    Args:
        batch: B. state_size: N. t_end, dt: T and the step. max_delay: the largest tau.
        record_stride: record every this many steps (None: the start and the end only).
        record_width: W, rows recorded a plant and point. stages: J of the method. itemsize: of the dtype.
        queue_slots: L as the simulator rounds it (default: the fewest, :func:`delay_slots`).
        substeps: sub-steps a step. tape_bytes_per_step: bytes of autograd tape a step (0: no gradients).
    """
    steps = step_count(t_end, dt)
    slots = delay_slots(max_delay, dt) if queue_slots is None else int(queue_slots)
    stride = steps if record_stride is None else int(record_stride)
    return RunSize(batch=int(batch), state_size=int(state_size), steps=steps, queue_slots=slots,
                   record_points=record_points(steps, max(1, stride)), record_width=int(record_width),
                   stages=int(stages), itemsize=int(itemsize), substeps=int(substeps),
                   tape_bytes_per_step=int(tape_bytes_per_step))


def tape_bytes_per_step(*, batch: int, state_size: int, stages: int = 4, itemsize: int = 8,
                        queue_slots: int = 0) -> int:
    """Bytes of autograd tape one fused step keeps for the backward pass (``simulate(grad=True)``), on the safe side.

    Each of the J stages keeps :data:`TAPE_STAGE_NODE_BYTES` of graph nodes (the autograd graph's objects: at small
    B they are most of the tape) and the tensors its backward needs, about :data:`TAPE_STATE_FACTOR` (B, N)-sized
    ones (the RBF bases and their products, the stage states, the masks); the queue push keeps its (B, L) index
    copy's inputs (counted as one (B, L) buffer).

    Measured (2026-12-18, the shared 2-core development machine under load; Example 1 ``proposed``, N = 316,
    rk4, dt = 0.01, 400 steps; resident memory after the forward pass minus before, a fresh process each;
    the saved tensors' bytes counted with ``torch.autograd.graph.saved_tensors_hooks``, unique storages):

        B = 1:   RSS 1.26 MB a step (saved tensors 0.023 MB): the graph's nodes, ~0.32 MB a stage
        B = 64:  RSS 2.37 MB a step (17.5 KB a plant; saved tensors 22.6 KB a plant, also at B = 16, 128 and
                 for Example 2)

    so the model (1.6 MB + 30 KB a plant at N = 316) is 1.2-1.7x the measured tape.
    """
    return int(stages * (TAPE_STAGE_NODE_BYTES + TAPE_STATE_FACTOR * batch * state_size * itemsize)
               + batch * queue_slots * itemsize)


def format_bytes(size: float) -> str:
    """``1.5 GB``-style (powers of 1024)."""
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if abs(size) < 1024 or unit == "PB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} PB"  # pragma: no cover - the loop returns


def memory_available() -> tuple[int, int]:
    """(available, total) bytes of this machine's memory: /proc/meminfo's MemAvailable and MemTotal, else
    ``os.sysconf`` (SC_AVPHYS_PAGES, SC_PHYS_PAGES)."""
    try:
        with open("/proc/meminfo") as handle:
            fields = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in handle if ":" in line}
        if "MemAvailable" in fields and "MemTotal" in fields:
            return fields["MemAvailable"], fields["MemTotal"]
    except (OSError, ValueError, IndexError):
        pass
    page = os.sysconf("SC_PAGE_SIZE")
    return os.sysconf("SC_AVPHYS_PAGES") * page, os.sysconf("SC_PHYS_PAGES") * page


def check_fits(size: RunSize, *, allow_large: bool = False, what: str = "the run", copies: int = 1,
               extra_bytes: int = 0, available: int | None = None, total: int | None = None,
               flag: str = "allow_large=True") -> RunSize:
    """``size``, or a ValueError with the estimate when ``copies`` such runs at once (a study's concurrent chunks)
    plus ``extra_bytes`` (their worker processes) need more than :data:`MEMORY_SHARE` of the available memory
    (``available`` / ``total`` default: :func:`memory_available`); ``allow_large`` skips the memory check.

    The message gives the estimate, says which parameters set its largest part (the plants for the states,
    tau / dt for the queue, T / dt for the grid and the record) and names ``flag``, the override.
    """
    if allow_large:
        return size
    if available is None or total is None:
        free, whole = memory_available()
        available = free if available is None else available
        total = whole if total is None else total
    need = copies * size.total_bytes + extra_bytes
    if need <= MEMORY_SHARE * available:
        return size
    causes = {"states": "the plants (B) and their states", "queue": "tau (input delay) / dt",
              "grid": "T / dt", "record": "T / record_every and the plants", "quadrature": "the plants (B)",
              "tape": "the gradients' tape (T / dt steps)",
              "fixed": "the run's fixed overhead"}
    at_once = "" if copies == 1 and not extra_bytes else (
        f" ({copies} at once with their processes: {format_bytes(need)})")
    raise ValueError(f"{what} is too large: needs about {size.describe()}{at_once}; this machine has "
                     f"{format_bytes(available)} available of {format_bytes(total)} (mostly set by "
                     f"{causes[size.largest()]}); reduce it, or pass {flag} if you mean it")


def record_width_bound(system, record, default_record: tuple[str, ...]) -> int:
    """W, the rows a plant and recorded point, bounded from above before the first evaluation.

    A name the system's ``state_layout()`` lists has that width; any other (a signal such as ``y`` or ``X``) is
    counted as wide as the plant's order n (``system.plant.order``, 1 where the system has no plant), which
    is on the safe side: signals are scalars or n-vectors. ``record`` None: the ``default_record`` names.
    """
    names = tuple(default_record if record is None else record)
    layout = dict(system.state_layout()) if callable(getattr(system, "state_layout", None)) else {}
    order = getattr(getattr(system, "plant", None), "order", 1)
    order = order if isinstance(order, int) and order >= 1 else 1
    return sum(int(layout.get(name, order)) for name in names)
