"""Chunked, resumable batched simulations on any ``concurrent.futures.Executor``.

A study (a population ablation, a design search) is a list of :class:`ChunkTask`: one variant of
one example for a contiguous range of rows (plants or candidate parameter sets), each row with
its own sampled parameters. :func:`run_sweep` runs the chunks that are not on disk yet on an
executor, writes each finished chunk at once (atomically: a temporary file, then ``os.replace``)
to ``<chunk_dir>/<start>-<stop>_<key>.csv``, and reads every chunk back from disk, so that

* a killed sweep rerun with the same arguments skips the finished chunks and loses nothing: a
  chunk's file name carries its key, a hash of the study, example, variant, row range, seed,
  the study's configuration hash and the sampled values of its rows;
* the results do not depend on the chunk size or the executor: every row's parameters are
  fixed by the study before chunking, a plant's trajectory does not depend on the other plants
  of its batch (no batch reduction mixes plants), the chunks run on the eager ``"fused"`` path
  by default (whose per-plant arithmetic does not depend on the batch size), and the CSV files
  keep full float64 precision (``%.17g``, read back exactly by :func:`read_csv_exact`);
* a diverging plant is just a row with ``bounded = False`` (the simulator freezes it), and a
  chunk that raises is reported in :attr:`SweepOutcome.failures` while the others finish.

Executors (:func:`open_executor`): ``"process"`` (default; a ``ProcessPoolExecutor`` with the
``spawn`` start method, one worker per core, one torch thread per worker), ``"thread"`` and
``"serial"`` (in the calling process, one torch thread while open) and ``"dask"`` (``dask.distributed.LocalCluster`` on
localhost, one single-threaded worker process per core, through ``client.get_executor()``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from ..accuracy import default_record_every, is_multiple

EXECUTORS = ("process", "thread", "serial", "dask")
STUDY_DT = {"example1": 1e-3, "example2": 1e-2}  # spec §7: dt = 1e-2 is adequate for Example 2 studies


@dataclass(frozen=True)
class StudyRun:
    """Horizon and step of the simulations of a study.

    Attributes:
        t_end: T. dt: the RK4 step. transient: T_tr of the metrics (spec §9).
        record_every: recording interval of the trajectories kept for row 0 (the nominal plant).
        path: simulator path (``"fused"``: eager, batch-size invariant; ``"compiled"`` is faster on
            long runs but its kernels may depend on the batch size, so chunking invariance is then
            not guaranteed bit for bit).
    """

    t_end: float
    dt: float
    transient: float
    record_every: float = 0.05
    path: str = "fused"

    @property
    def steps(self) -> int:
        """T / dt."""
        return round(self.t_end / self.dt)


def study_transient(spec_transient: float, t_end: float) -> float:
    """T_tr of a study of horizon T: the example's T_tr, or T / 4 when that leaves less than half of T.

    Short horizons (the ``--quick`` studies, tests) would otherwise have no samples after the
    transient and every rms_z1 would be NaN.
    """
    return spec_transient if spec_transient < 0.5 * t_end else 0.25 * t_end


def default_run(example: str, t_end: float | None = None, dt: float | None = None,
                transient: float | None = None, path: str = "fused") -> StudyRun:
    """The :class:`StudyRun` of an example: T from the spec, dt from :data:`STUDY_DT` unless given.

    Raises:
        ValueError: if T is not a whole number of steps dt, or the recording interval is not a
            multiple of dt.
    """
    from ..examples import get_example

    spec = get_example(example)
    t_end = float(spec.t_end if t_end is None else t_end)
    dt = float(STUDY_DT.get(spec.name, spec.dt) if dt is None else dt)
    if not (dt > 0 and math.isfinite(dt) and t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"T={t_end!r}, dt={dt!r}: expected finite numbers > 0")
    steps = round(t_end / dt)
    if steps < 1 or abs(steps * dt - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"T={t_end:g}: expected a whole number of steps dt={dt:g} ({t_end / dt:g} steps)")
    record_every = default_record_every(dt)  # the smallest multiple of dt >= 0.05
    transient = study_transient(spec.transient, t_end) if transient is None else float(transient)
    return StudyRun(t_end=t_end, dt=dt, transient=transient, record_every=record_every, path=path)


def run_with_step(run: StudyRun, dt: float, record_every: float | None = None) -> StudyRun:
    """``run`` at another step (e.g. the one :func:`~torch_adaptive.accuracy.choose_step` chose).

    Args:
        record_every: a given recording interval (None: the smallest multiple of dt >= 0.05).

    Raises:
        ValueError: if T is not a whole number of steps, or ``record_every`` is not a multiple of dt.
    """
    if not is_multiple(run.t_end, dt):
        raise ValueError(f"T={run.t_end:g}: expected a whole number of steps dt={dt:g} ({run.t_end / dt:g} steps)")
    if record_every is None:
        record_every = default_record_every(dt)
    elif not is_multiple(record_every, dt):
        raise ValueError(f"--record-every {record_every:g}: expected a positive multiple of dt={dt:g}")
    return replace(run, dt=float(dt), record_every=float(record_every))


def stable_hash(payload) -> str:
    """SHA-256 (hex) of a JSON-serialisable payload (keys sorted, floats by repr)."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ChunkTask:
    """One batched simulation: rows ``start..stop-1`` of a study under one variant.

    Attributes:
        study: the study's name (``"ablation"``, ``"tune"``), part of the key.
        example, variant: what to simulate.
        index_name: the name of the row index column (``"plant"`` or ``"candidate"``).
        start, stop: the row range (stop exclusive).
        run: horizon, step, transient.
        sampled: parameter name -> the values of rows start..stop-1 (overrides of
            :func:`~torch_adaptive.examples.build_example`, one value a row).
        base: parameter name -> one value for every row (the study's nominal overrides).
        seed: the study's seed (part of the key).
        config_hash: a hash of everything else that defines the study's rows.
        chunk_dir: the folder of this chunk's files.
        keep_trajectory: keep the recorded series of row 0 (the nominal plant) when it is in range.
    """

    study: str
    example: str
    variant: str
    index_name: str
    start: int
    stop: int
    run: StudyRun
    sampled: dict = field(default_factory=dict)
    base: dict = field(default_factory=dict)
    seed: int | None = None
    config_hash: str = ""
    chunk_dir: str = "."
    keep_trajectory: bool = False

    @property
    def size(self) -> int:
        """Rows in the chunk."""
        return self.stop - self.start

    @property
    def key(self) -> str:
        """The chunk's identity: study, example, variant, row range, seed, config hash, sampled values."""
        return stable_hash({"study": self.study, "example": self.example, "variant": self.variant,
                            "start": self.start, "stop": self.stop, "seed": self.seed,
                            "config": self.config_hash, "run": asdict(self.run), "base": self.base,
                            "sampled": {k: [float(v) for v in vals] for k, vals in self.sampled.items()}})

    @property
    def chunk_id(self) -> str:
        """``<start>-<stop>_<key prefix>``, the stem of the chunk's files."""
        return f"{self.start:06d}-{self.stop:06d}_{self.key[:16]}"

    @property
    def path(self) -> Path:
        """The chunk's metrics file."""
        return Path(self.chunk_dir) / f"{self.chunk_id}.csv"

    @property
    def trajectory_path(self) -> Path:
        """The recorded series of row 0 (written before the metrics file, when kept)."""
        return Path(self.chunk_dir) / f"{self.chunk_id}.trajectory.csv"

    @property
    def has_trajectory(self) -> bool:
        """Whether this chunk keeps a trajectory (row 0 in range and asked for)."""
        return self.keep_trajectory and self.start == 0


def split_rows(n_rows: int, chunk_size: int) -> list[tuple[int, int]]:
    """[(start, stop)] covering 0..n_rows-1 in chunks of ``chunk_size`` (the last may be shorter)."""
    if n_rows < 1 or chunk_size < 1:
        raise ValueError(f"rows={n_rows!r}, chunk size={chunk_size!r}: expected integers >= 1")
    return [(start, min(start + chunk_size, n_rows)) for start in range(0, n_rows, chunk_size)]


def simulate_chunk(task: ChunkTask):
    """Simulate one chunk; return (metrics DataFrame, trajectory DataFrame or None).

    The metrics frame has the columns ``variant``, ``<index_name>`` (global row index), the
    sampled parameters, then every metric of spec §9 (``bounded`` as bool).
    """
    import torch

    from ..examples import build_example
    from ..simulate import simulate

    # A batch of one takes another summation order in the simulator's reductions over the network
    # nodes (a (r, 1) tensor is reduced as a contiguous vector), which changes the last bits; a chunk
    # of one row is therefore run as two copies of it, and the copy dropped.
    batch = max(2, task.size)
    overrides = dict(task.base)
    for name, values in task.sampled.items():
        values = [float(v) for v in values]
        overrides[name] = torch.tensor(values * (batch // len(values)), dtype=torch.float64)
    loop = build_example(task.example, task.variant, batch=batch, overrides=overrides)
    run = task.run
    result = simulate(loop, run.t_end, run.dt, record_every=run.record_every if task.has_trajectory else None,
                      transient=run.transient, path=run.path, commit=False)
    metrics = result.metrics_frame().iloc[:task.size].copy()
    metrics = metrics.rename(columns={"plant": task.index_name})
    metrics[task.index_name] += task.start
    metrics.insert(0, "variant", task.variant)
    for offset, name in enumerate(task.sampled, start=2):
        metrics.insert(offset, name, [float(v) for v in task.sampled[name]])
    trajectory = result.to_frame(plant=0) if task.has_trajectory else None
    return metrics, trajectory


def _write_atomic(frame, path: Path) -> None:
    """Write a CSV at full precision to a temporary file, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    frame.to_csv(tmp, index=False, float_format="%.17g")
    os.replace(tmp, path)


def read_csv_exact(path):
    """Read a CSV written by this module, floats bit for bit.

    pandas >= 3 parses floats exactly by default (and deprecates ``float_precision``); older
    versions need ``float_precision="round_trip"``.
    """
    import pandas as pd

    if int(pd.__version__.split(".")[0]) >= 3:
        return pd.read_csv(path)
    return pd.read_csv(path, float_precision="round_trip")


def execute_chunk(task: ChunkTask, compute: Callable = simulate_chunk) -> str:
    """Worker side: compute a chunk and store it (trajectory first, metrics last: the commit point)."""
    metrics, trajectory = compute(task)
    if trajectory is not None:
        _write_atomic(trajectory, task.trajectory_path)
    _write_atomic(metrics, task.path)
    return str(task.path)


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` returns.

    Attributes:
        frames: chunk key -> metrics DataFrame (read back from disk) of every chunk that succeeded.
        failures: [(task, one-line error, traceback)] of the chunks that raised.
        computed: chunks computed by this call. skipped: chunks found on disk.
    """

    frames: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    computed: int = 0
    skipped: int = 0

    @property
    def ok(self) -> bool:
        """No chunk failed."""
        return not self.failures

    def frame_of(self, tasks: Sequence[ChunkTask]):
        """The metrics of ``tasks`` (those that succeeded), concatenated in task order."""
        import pandas as pd

        parts = [self.frames[t.key] for t in tasks if t.key in self.frames]
        return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()

    def write_failures(self, path: Path) -> Path | None:
        """Write the failed chunks and their tracebacks (None if there are none)."""
        if not self.failures:
            return None
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as stream:
            for task, message, trace in self.failures:
                stream.write(f"{task.study} {task.example} {task.variant} rows {task.start}..{task.stop - 1}: "
                             f"{message}\n{trace}\n")
        return path


def _cost(task: ChunkTask) -> float:
    """A rough relative cost, to start the longest chunks first (no_dsc costs ~8x a step)."""
    per_step = 8.0 if task.variant == "no_dsc" else 1.0
    return task.run.steps * per_step * (1.0 + task.size / 128)


def run_sweep(tasks: Sequence[ChunkTask], executor: Executor | None = None, *, progress: bool = True,
              desc: str = "sweep", compute: Callable = simulate_chunk) -> SweepOutcome:
    """Run the chunks not on disk yet, store each when it finishes, read all back.

    Args:
        tasks: the chunks (keys must be unique).
        executor: where to run them (None: in the calling thread).
        progress: a tqdm bar over the chunks (nothing is printed per step).
        desc: the bar's label.
        compute: task -> (metrics, trajectory); a picklable module-level function for process pools.

    Returns:
        A :class:`SweepOutcome`; a chunk that raised is in ``failures`` and the others are complete.
    """
    from tqdm.auto import tqdm

    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("tasks: two chunks have the same key (duplicate row ranges?)")
    outcome = SweepOutcome()
    todo = [t for t in tasks if not t.path.exists()]
    outcome.skipped = len(tasks) - len(todo)
    todo.sort(key=_cost, reverse=True)  # longest first: better load balance
    bar = tqdm(total=len(tasks), initial=outcome.skipped, desc=desc, unit="chunk", disable=not progress,
               mininterval=1.0)
    failed: set[str] = set()
    if executor is None:
        executor = SerialExecutor()
    futures: dict[Future, ChunkTask] = {executor.submit(execute_chunk, t, compute): t for t in todo}
    for future in as_completed(futures):
        task = futures[future]
        try:
            future.result()
            outcome.computed += 1
        except Exception as err:  # noqa: BLE001 - a failing chunk is reported, the sweep goes on
            trace = "".join(traceback.format_exception(type(err), err, err.__traceback__))
            message = " ".join(f"{type(err).__name__}: {err}".split())
            outcome.failures.append((task, message, trace))
            failed.add(task.key)
            bar.write(f"{desc}: chunk {task.variant} rows {task.start}..{task.stop - 1} failed: {message}")
        bar.update()
    bar.close()
    for task in tasks:
        if task.key not in failed:
            outcome.frames[task.key] = read_csv_exact(task.path)
    return outcome


def read_trajectory(task: ChunkTask):
    """The trajectory of row 0 stored by ``task`` (None if it keeps none or it is missing)."""
    if not task.has_trajectory or not task.trajectory_path.exists():
        return None
    return read_csv_exact(task.trajectory_path)


class SerialExecutor(Executor):
    """An executor that runs each call at once in the calling thread (deterministic, no overhead)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as err:  # noqa: BLE001 - delivered through the future, as executors do
            future.set_exception(err)
        return future


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """One torch intra-op thread inside the block (the serial and thread executors), restored after."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def init_worker(threads: int = 1) -> None:
    """Worker initializer: one torch thread a worker (the per-step tensors are small)."""
    import torch

    torch.set_num_threads(threads)


def default_workers() -> int:
    """One worker a core (``os.cpu_count()``)."""
    return max(1, os.cpu_count() or 1)


@contextmanager
def open_executor(kind: str = "process", workers: int | None = None) -> Iterator[Executor]:
    """An executor for :func:`run_sweep`, shut down on exit.

    Args:
        kind: ``"process"``, ``"thread"``, ``"serial"`` or ``"dask"`` (see the module docstring).
        workers: worker count (default: one a core).

    Raises:
        ValueError: for an unknown kind or a worker count < 1.
    """
    if kind not in EXECUTORS:
        raise ValueError(f"--executor {kind!r}: expected one of {list(EXECUTORS)}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers {workers!r}: expected an integer >= 1")
    workers = workers or default_workers()
    if kind == "serial":
        with one_torch_thread():
            yield SerialExecutor()
    elif kind == "dask":
        with dask_executor(workers) as pool:
            yield pool
    elif kind == "thread":
        from concurrent.futures import ThreadPoolExecutor

        with one_torch_thread(), _shut_down_on_exit(ThreadPoolExecutor(max_workers=workers)) as pool:
            yield pool
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")  # no fork of a process that has torch's threads
        with _shut_down_on_exit(ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                    initializer=init_worker)) as pool:
            yield pool


@contextmanager
def _shut_down_on_exit(pool: Executor) -> Iterator[Executor]:
    """Wait for the pool on a normal exit; on an error (e.g. Ctrl-C) cancel the queued chunks at once."""
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)  # the finished chunks are on disk already
        raise
    pool.shutdown(wait=True)


@contextmanager
def dask_executor(workers: int) -> Iterator[Executor]:
    """``client.get_executor()`` of a local Dask cluster (worker processes, one thread each)."""
    import logging

    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.run(init_worker)
        yield client.get_executor()
