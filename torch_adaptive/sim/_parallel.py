"""One batched run on several cores: the plants split across worker processes (``simulate(workers=...)``).

Plants never interact (no operation of the step mixes them), so a run of B plants is the same as runs of
its parts: each worker process (forked, one intra-op thread) integrates a contiguous slice of the
batch, and the results are concatenated along the plant axis; a worker ends with its parent, however the
parent ends (:func:`~torch_adaptive.base._children.die_with_parent`). Processes, not threads: the compiled
kernels hold the GIL, and intra-op threads collapse when the machine is busy (measured: 60x slower at
B = 64 with two threads under load).
"""

from __future__ import annotations

import copy
import io
import multiprocessing
import os
import traceback

import torch
from torch import nn

from ..base._children import die_with_parent
from ..control._rbf import GaussianRegressor


def select_plants(system: nn.Module, index: slice) -> nn.Module:
    """A copy of a batched system holding only the plants ``index`` (a slice of range(B)).

    Every buffer whose first dimension is the batch is sliced, except those of the RBF regressors (their
    centers are shared by all plants); ``batch`` attributes are updated.
    """
    batch = system.batch
    compiled = system.__dict__.pop("_compiled_chunks", None)  # compiled functions are not copied
    try:
        part = copy.deepcopy(system)
    finally:
        if compiled is not None:
            system.__dict__["_compiled_chunks"] = compiled
    size = len(range(batch)[index])
    for module in part.modules():
        if isinstance(module, GaussianRegressor):
            continue
        for name, buf in list(module._buffers.items()):
            if buf is not None and buf.ndim >= 1 and buf.shape[0] == batch:
                module._buffers[name] = buf[index].clone()
        if getattr(module, "batch", None) == batch:
            module.batch = size
    return part


def _concat(results: list) -> object:
    from ._results import SimResult

    first = results[0]
    series = {name: torch.cat([r.series[name] for r in results], dim=1) for name in first.series}
    metrics = {name: torch.cat([r.metrics[name] for r in results]) for name in first.metrics}
    info = dict(first.info, batch=sum(r.batch for r in results), wall_s=max(r.info["wall_s"] for r in results),
                workers=len(results), path=first.info["path"])
    return SimResult(t=first.t, series=series, metrics=metrics, bounded=torch.cat([r.bounded for r in results]),
                     t_div=torch.cat([r.t_div for r in results]),
                     final_state=torch.cat([r.final_state for r in results]), info=info)


def _to_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def _worker(run, system, index, kwargs, conn, parent_pid: int | None = None) -> None:
    die_with_parent(parent_pid)  # never outlive the parent, however it ends (kill -9 included)
    try:
        import torch._inductor.config as inductor_config

        inductor_config.compile_threads = 1  # no compile-worker pool inherited across the fork
        torch.set_num_threads(1)
        from ..base._protocols import WarmStartable

        part = select_plants(system, index)
        result = run(part, workers=1, progress=False, **kwargs)
        history = (part.input_history, part.input_count, part.input_dt, part.clock) \
            if isinstance(part, WarmStartable) else None
        conn.send_bytes(_to_bytes(("ok", result, history)))  # bytes: no shared-memory handles to outlive us
    except BaseException as err:  # report, never hang the parent
        conn.send_bytes(_to_bytes(("error", f"{type(err).__name__}: {err}\n{traceback.format_exc()}", None)))
    finally:
        conn.close()


def simulate_in_processes(run, system, workers: int, kwargs: dict):
    """Run ``run(system, **kwargs)`` (the simulator's ``simulate``, passed in: this module does not import the
    simulator, which imports it) with the plants split over ``workers`` forked processes."""
    batch = system.batch
    bounds = [round(i * batch / workers) for i in range(workers + 1)]
    context = multiprocessing.get_context("fork")
    jobs = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        parent, child = context.Pipe(duplex=False)
        proc = context.Process(target=_worker, args=(run, system, slice(lo, hi), kwargs, child, os.getpid()),
                               daemon=True)
        proc.start()
        child.close()
        jobs.append((proc, parent))
    results, histories = [], []
    try:
        for _proc, conn in jobs:
            status, payload, history = torch.load(io.BytesIO(conn.recv_bytes()), weights_only=False)
            if status != "ok":
                raise RuntimeError(f"simulate: a worker process failed:\n{payload}")
            results.append(payload)
            histories.append(history)
    finally:
        for proc, _ in jobs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
    merged = _concat(results)
    if kwargs.get("commit", True):
        system.commit(merged.final_state)
        if histories[0] is not None:
            system.input_history = torch.cat([h[0] for h in histories])
            system.input_count, system.input_dt, system.clock = histories[0][1:]
    return merged


def default_workers(batch: int, estimated_seconds: float) -> int:
    """Worker processes for ``workers="auto"``: 2 (of the machine's cores) for long batched runs, else 1.

    A worker costs a fork and a warm compile (~5-10 s), so it pays only for runs of about 30 s and more,
    and only with enough plants to split (>= 128).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if cores < 2 or batch < 128 or estimated_seconds < 30.0:
        return 1
    return min(cores, 2)
