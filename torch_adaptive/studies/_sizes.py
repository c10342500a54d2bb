"""Sizes of a command's work before it starts: one run of an example, or a study's chunks (issue 17, item 4).

The counts and the memory model are :mod:`torch_adaptive.sim._budget`'s; this module supplies what it needs
from an example (states a plant, recorded rows, the largest delay: read from a closed loop of one plant, built
in milliseconds) and, for a study, counts per chunk (B = the chunk's rows, as many chunks at once as workers,
each worker process with its own interpreter and torch) and in total (the chunk files on disk, against the free
space of the output folder).

Errors are one-line ``ValueError`` s that say the estimate and name ``--allow-large``, the override.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Sequence
from pathlib import Path

from ..sim._budget import (
    MEMORY_SHARE,
    RunSize,
    check_fits,
    delay_slots,
    estimate_run,
    format_bytes,
    memory_available,
    record_width_bound,
)

FLAG = "--allow-large"
WORKER_PROCESS_BYTES = 400 * 1024 ** 2  # RSS of a worker process with torch and a built loop (measured ~0.29 GB)
CSV_NUMBER_BYTES = 20  # a number as the chunk files write it (%.17g, a separator)
METRIC_COLUMNS = 40  # columns of a chunk's metrics file (spec §9's metrics, the row's sampled values), rounded up
RESULT_COPIES = 3  # a study's result rows in memory: the chunk frames read back, their concatenation, the summary
TASK_BYTES = 4096  # a planned chunk (its ChunkTask, sampled values and key), rounded up


def example_footprint(example: str, variant: str, overrides: dict,
                      record: tuple[str, ...] | None = None) -> tuple[int, int, float]:
    """(states a plant N, recorded rows a point W of ``record``, the largest delay) of an example under a variant.

    ``record`` None: the simulator's default signals. Built as one plant; a network too large to build even once
    is a ValueError naming the node counts.
    """
    from ..design._examples import build_example
    from ..sim._simulate import DEFAULT_RECORD

    try:
        loop = build_example(example, variant, batch=1, overrides=overrides)
    except RuntimeError as err:  # the allocator: nodes ** inputs centres do not fit
        if "allocate" not in str(err):
            raise
        nodes = {k: overrides[k] for k in ("nodes", "nodes_S") if k in overrides}
        raise ValueError(f"{' '.join(f'{k}={v:g}' for k, v in nodes.items()) or 'nodes'}: the RBF networks of a "
                         f"single plant do not fit in memory ({' '.join(str(err).split())[:160]})") from None
    return loop.state_size, record_width_bound(loop, record, DEFAULT_RECORD), float(loop.delay.max_delay)


def check_run(example: str, variant: str, params: dict, *, plants: int, t_end: float, dt: float,
              record_every: float | None, allow_large: bool = False, stages: int = 4) -> RunSize:
    """The :class:`~torch_adaptive.sim._budget.RunSize` of ``simulate``'s run, checked against the memory.

    Raises:
        ValueError: a count that overflows (naming T, dt, tau or record_every), or the estimate when the run
            does not fit (unless ``allow_large``).
    """
    from ..design._examples import record_for
    from ..sim._simulate import queue_slots

    state_size, width, max_delay = example_footprint(example, variant, params, record_for(variant))
    stride = None if record_every is None else max(1, round(record_every / dt))
    delay_slots(max_delay, dt)  # overflow: an error naming tau before queue_slots
    size = estimate_run(batch=plants, state_size=state_size, t_end=t_end, dt=dt, max_delay=max_delay,
                        record_stride=stride, record_width=width, stages=stages,
                        queue_slots=queue_slots(max_delay, dt))
    return check_fits(size, allow_large=allow_large, what="the run", flag=FLAG)


def check_study(tasks: Sequence, *, workers: int, out_dir: Path | str | None = None,
                allow_large: bool = False) -> dict:
    """Check a study's chunks (:class:`~torch_adaptive.studies._sweep.ChunkTask`) before the sweep.

    Memory: the largest chunk (its rows as B, the trajectory of row 0 where kept) times the chunks that run at
    once (``workers``), plus a worker process each (:data:`WORKER_PROCESS_BYTES`). Disk: every chunk's metrics
    file and kept trajectory, against the free space where ``out_dir`` is (or will be) created.

    Returns:
        ``{"chunk": RunSize of the largest chunk, "memory_bytes": ..., "disk_bytes": ...}``.

    Raises:
        ValueError: an overflowing count, or the estimate when memory or disk do not suffice (``allow_large``
            skips the memory check, not the disk check).
    """
    import torch

    from ..sim._simulate import queue_slots

    if not tasks:
        return {"chunk": None, "memory_bytes": 0, "disk_bytes": 0}
    footprints: dict[tuple, tuple[int, int, float]] = {}
    largest: RunSize | None = None
    disk = 0
    for task in tasks:
        key = (task.example, task.variant, repr(sorted(task.base.items())))
        if key not in footprints:
            footprints[key] = example_footprint(task.example, task.variant, dict(task.base))
        state_size, width, max_delay = footprints[key]
        taus = task.sampled.get("tau")
        if taus is not None and len(taus):
            max_delay = max(max_delay, max(float(v) for v in taus))
        run = task.run
        stride = max(1, round(run.record_every / run.dt)) if task.has_trajectory else None
        delay_slots(max_delay, run.dt)
        size = estimate_run(batch=max(2, task.size), state_size=state_size, t_end=run.t_end, dt=run.dt,
                            max_delay=max_delay, record_stride=stride,
                            record_width=width,
                            itemsize=torch.empty((), dtype=getattr(torch, run.dtype)).element_size(),
                            queue_slots=queue_slots(max_delay, run.dt))
        if largest is None or size.total_bytes > largest.total_bytes:
            largest = size
        disk += task.size * METRIC_COLUMNS * CSV_NUMBER_BYTES  # the chunk's metrics file
        if task.has_trajectory:
            disk += size.record_points * (size.record_width + 2) * CSV_NUMBER_BYTES  # row 0's trajectory
    concurrent = max(1, min(int(workers), len(tasks)))  # chunks at once
    results = RESULT_COPIES * sum(task.size for task in tasks) * METRIC_COLUMNS * 8  # the rows read back
    memory = concurrent * (largest.total_bytes + WORKER_PROCESS_BYTES) + results
    check_fits(largest, allow_large=allow_large, copies=concurrent,
               extra_bytes=concurrent * WORKER_PROCESS_BYTES + results,
               what=f"the study ({len(tasks)} chunks, {concurrent} at once)", flag=FLAG)
    if out_dir is not None:
        _check_disk(Path(out_dir), disk)
    return {"chunk": largest, "memory_bytes": memory, "disk_bytes": disk}


def _check_disk(out_dir: Path, need: int) -> None:
    """A ValueError naming ``--out`` when the estimated files exceed the free space of its file system."""
    where = out_dir
    while not where.exists() and where.parent != where:
        where = where.parent
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return  # unknown: the writability check of --out reports what is wrong with the folder
    if need > free and math.isfinite(need):
        raise ValueError(f"--out {out_dir}: the study's files need about {format_bytes(need)}, but {where} has "
                         f"{format_bytes(free)} free")


def check_study_rows(rows: int, *, variants: int, chunk_size: int | None, workers: int, rows_flag: str,
                     out_dir: Path | str | None = None, allow_large: bool = False) -> int:
    """Before a study is planned: its result rows in memory and its chunk files on disk, from the counts alone.

    ``rows`` rows a variant (plants, candidates, cells x plants) under ``variants`` variants, in chunks of
    ``chunk_size`` (None: one a worker): memory RESULT_COPIES x rows x variants x METRIC_COLUMNS numbers plus the
    planned chunks, disk rows x variants x METRIC_COLUMNS numbers as CSV text.

    Returns:
        the estimated memory in bytes.

    Raises:
        ValueError: naming ``rows_flag`` with the estimate (memory: unless ``allow_large``; disk: always).
    """
    rows, variants = int(rows), max(1, int(variants))
    chunks = variants * math.ceil(rows / max(1, int(chunk_size or math.ceil(rows / max(1, workers)))))
    memory = RESULT_COPIES * rows * variants * METRIC_COLUMNS * 8 + chunks * TASK_BYTES
    if not allow_large:
        available, total = memory_available()
        if memory > MEMORY_SHARE * available:
            raise ValueError(f"{rows_flag}: the study is too large: {rows} rows x {variants} variant(s) in {chunks} "
                             f"chunks need about {format_bytes(memory)} for their plan and results; this machine has "
                             f"{format_bytes(available)} available of {format_bytes(total)}; reduce {rows_flag}, or "
                             f"pass {FLAG} if you mean it")
    if out_dir is not None:
        _check_disk(Path(out_dir), rows * variants * METRIC_COLUMNS * CSV_NUMBER_BYTES)
    return memory


def concurrent_chunks(executor: str, workers: int | None) -> int:
    """How many chunks run at once: 1 on the serial executor, else ``workers`` (default: one a core)."""
    from ._sweep import default_workers

    return 1 if executor == "serial" else int(workers or default_workers())


def allow_large(plan):
    """``plan`` (an ablation, tuning or margin plan: ``tasks`` a list or a dict of lists) with every chunk marked
    ``allow_large`` (``--allow-large``: a chunk then runs even where its estimate exceeds the memory available)."""
    from dataclasses import replace

    if isinstance(plan.tasks, dict):
        plan.tasks = {name: [replace(task, allow_large=True) for task in tasks] for name, tasks in plan.tasks.items()}
    else:
        plan.tasks = [replace(task, allow_large=True) for task in plan.tasks]
    return plan
