"""Chunked, resumable batched simulations on any ``concurrent.futures.Executor``.

A study (a population ablation, a design search) is a list of :class:`ChunkTask`: one variant of
one example for a contiguous range of rows (plants or candidate parameter sets), each row with
its own sampled parameters. :func:`run_sweep` runs the chunks that are not on disk yet on an
executor, writes each finished chunk at once (atomically: a temporary file, then ``os.replace``)
to ``<chunk_dir>/<start>-<stop>_<key>.csv``, and reads every chunk back from disk, so that

* a killed sweep rerun with the same arguments skips the finished chunks and loses nothing: a
  chunk's file name carries its key, a hash of the study, example, variant, row range, seed,
  the study's configuration hash, the run settings (T, dt, transient, recording, path, dtype),
  the overrides and sampled values of its rows, and the code identity (:func:`code_identity`:
  package version, a hash of the package's source, torch and torchdiffeq versions), so that a
  code change never reuses a chunk computed by other code;
* a chunk on disk is checked before it is reused (:func:`load_chunk`): its check record
  (``<chunk>.check.json``, written just before the metrics file, the commit point) gives the
  chunk's key, row count, columns, the metrics that were finite for its bounded rows and the
  SHA-256 of each file; an empty, truncated, edited or foreign file is recomputed with a
  :class:`ChunkIntegrityWarning` naming it, never trusted (the kept trajectory likewise);
* the results do not depend on the chunk size or the executor: every row's parameters are
  fixed by the study before chunking, a plant's trajectory does not depend on the other plants
  of its batch (no batch reduction mixes plants), the chunks run on the eager ``"fused"`` path
  by default (whose per-plant arithmetic does not depend on the batch size), and the CSV files
  keep full float64 precision (``%.17g``, read back exactly by :func:`read_csv_exact`);
* a diverging plant is just a row with ``bounded = False`` (the simulator freezes it), and a
  chunk that raises is reported in :attr:`SweepOutcome.failures` while the others finish;
* Ctrl-C (KeyboardInterrupt; SIGTERM, which the CLI turns into one) stops at once: the queued chunks are
  cancelled, a process pool's workers are terminated (:func:`stop_executor_now`), the finished chunks stay on
  disk; however the main process ends (kill -9 included), its workers end with it (:func:`init_process_worker`);
* before any chunk is computed, every chunk folder is checked writable and its device's free space against the
  chunks' estimate, and chunks of other code identities are removed with a note (:func:`prepare_chunk_dirs`).

Executors (:func:`open_executor`): ``"process"`` (default; a ``ProcessPoolExecutor`` with the
``spawn`` start method, one worker per core, one torch thread per worker), ``"thread"`` and
``"serial"`` (in the calling process, one torch thread while open) and ``"dask"`` (``dask.distributed.LocalCluster`` on
localhost, one single-threaded worker process per core, through ``client.get_executor()``). On a
thread pool, the chunks of a variant that is not thread-safe (:func:`variant_thread_safe`:
``no_dsc``'s forward-mode AD) run one at a time on a thread of their own beside the pool.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
import signal
import sys
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..base._children import die_with_parent
from ..base._grid import check_whole_steps, default_record_every, is_multiple
from ..base._provenance import PACKAGE_ROOT, package_source_digest, source_digest  # noqa: F401 - re-exported
from ..design._files import check_free_space, check_writable, remove_stale_failures, write_text_atomic
from ..design._parameters import RunSettings

EXECUTORS = ("process", "thread", "serial", "dask")
STUDY_DT = {"example1": 1e-3, "example2": 1e-2}  # spec §7: dt = 1e-2 is adequate for Example 2 studies


StudyRun = RunSettings
"""Deprecated alias (one release) of :class:`~torch_adaptive.design._parameters.RunSettings`, the one run-settings
record: a study's run is ``RunSettings(T=..., dt=..., transient=..., record_every=..., path=...)``; ``run.t_end`` is
``run.T``."""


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
        ValueError: if T is not a whole number of steps dt, the recording interval is not a multiple of dt, or a
            given transient is not a finite T_tr with 0 <= T_tr < T.
    """
    from ..base._checks import check_transient
    from ..design._examples import get_example

    spec = get_example(example)
    t_end = float(spec.t_end if t_end is None else t_end)
    dt = float(STUDY_DT.get(spec.name, spec.dt) if dt is None else dt)
    if not (dt > 0 and math.isfinite(dt) and t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"T={t_end!r}, dt={dt!r}: expected finite numbers > 0")
    check_whole_steps(t_end, dt, "T")
    record_every = default_record_every(dt)  # the smallest multiple of dt >= 0.05
    # the example's T_tr takes the T/4 rule; a T_tr the caller gives is used as it is, or refused (T_tr >= T)
    transient = study_transient(spec.transient, t_end) if transient is None else check_transient(transient, t_end)
    return RunSettings(T=t_end, dt=dt, transient=transient, record_every=record_every, path=path)


def run_with_step(run: StudyRun, dt: float, record_every: float | None = None) -> StudyRun:
    """``run`` at another step (e.g. the one :func:`~torch_adaptive.studies._accuracy.choose_step` chose).

    Args:
        record_every: a given recording interval (None: the smallest multiple of dt >= 0.05).

    Raises:
        ValueError: if T is not a whole number of steps, or ``record_every`` is not a multiple of dt.
    """
    check_whole_steps(run.t_end, dt, "T")
    if record_every is None:
        record_every = default_record_every(dt)
    elif not is_multiple(record_every, dt):
        raise ValueError(f"--record-every {record_every:g}: expected a positive multiple of dt={dt:g}")
    return replace(run, dt=float(dt), record_every=float(record_every))


def stable_hash(payload) -> str:
    """SHA-256 (hex) of a JSON-serialisable payload (keys sorted, floats by repr)."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _distribution_version(name: str) -> str:
    """The installed version of a distribution ("unknown" if it has no metadata)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


@functools.lru_cache(maxsize=1)
def code_identity() -> str:
    """The code that computes a chunk: package version and source hash, torch and torchdiffeq versions.

    Computed once per process (cached here): a chunk's key carries it, so after a change of the
    package's source (or of the numerical libraries) no chunk computed before is reused. Read
    at task creation and carried by the task, so a worker process never hashes the source again.
    """
    from .._version import __version__

    return (f"torch_adaptive {__version__} source {package_source_digest()} "
            f"torch {_distribution_version('torch')} torchdiffeq {_distribution_version('torchdiffeq')}")


def _current_code_identity() -> str:
    """:func:`code_identity`, looked up when a task is created (the default of :attr:`ChunkTask.code`)."""
    return code_identity()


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
            :func:`~torch_adaptive.design._examples.build_example`, one value a row).
        base: parameter name -> one value for every row (the study's nominal overrides).
        seed: the study's seed (part of the key).
        config_hash: a hash of everything else that defines the study's rows.
        chunk_dir: the folder of this chunk's files.
        keep_trajectory: keep the recorded series of row 0 (the nominal plant) when it is in range.
        code: the code identity the chunk is computed with (default: :func:`code_identity` of the
            process that creates the task).
        allow_large: simulate even where the chunk's memory estimate exceeds what is available (``--allow-large``;
            not part of the key: it changes no number).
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
    code: str = field(default_factory=_current_code_identity)
    # a user's ExampleSpec / Design (registered by name in this process) travels with the task to a worker, and
    # the source of its modules is in the key (user_code): editing the user's plant recomputes its chunks
    example_spec: object = field(default=None, compare=False, repr=False)
    design: object = field(default=None, compare=False, repr=False)
    user_code: str = ""
    allow_large: bool = field(default=False, compare=False)  # sizes checked by the study (--allow-large)

    def __post_init__(self) -> None:
        from ..design._registry import user_code_digest, user_design, user_example

        if self.example_spec is None:
            object.__setattr__(self, "example_spec", user_example(self.example))
        if self.design is None:
            object.__setattr__(self, "design", user_design(self.variant))
        if not self.user_code and (self.example_spec is not None or self.design is not None):
            object.__setattr__(self, "user_code", user_code_digest(*(o for o in (self.example_spec, self.design)
                                                                     if o is not None)))

    @property
    def size(self) -> int:
        """Rows in the chunk."""
        return self.stop - self.start

    @property
    def key(self) -> str:
        """The chunk's identity: everything that changes one of its numbers.

        Study, example, variant, row range, seed, config hash, the run settings (T, dt, transient,
        record_every, path, dtype), the overrides of every row (``base``), the sampled values and the
        code identity. Every parameter is thereby fixed: a parameter that is neither overridden nor
        sampled takes the example's default or the variant's forced value, which are in the
        package's source, hashed into ``code``.
        """
        return stable_hash({"study": self.study, "example": self.example, "variant": self.variant,
                            "start": self.start, "stop": self.stop, "seed": self.seed,
                            "config": self.config_hash, "run": self.run.chunk_fields(), "base": self.base,
                            "sampled": {k: [float(v) for v in vals] for k, vals in self.sampled.items()},
                            "code": self.code, **({"user_code": self.user_code} if self.user_code else {})})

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
    def record_path(self) -> Path:
        """The check record of the chunk's files (written just before the metrics file)."""
        return Path(self.chunk_dir) / f"{self.chunk_id}.check.json"

    @property
    def has_trajectory(self) -> bool:
        """Whether this chunk keeps a trajectory (row 0 in range and asked for)."""
        return self.keep_trajectory and self.start == 0


def run_identity(tasks: Sequence[ChunkTask]) -> str:
    """A digest of the chunk keys of a study without their code identity: two runs with the same identity compute
    the same rows with the same settings (one run, resumed), whatever code computes them."""
    return stable_hash(sorted(replace(task, code="").key for task in tasks))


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

    from ..design._examples import build_example
    from ..sim._simulate import simulate

    dtype = getattr(torch, task.run.dtype)
    # A batch of one takes another summation order in the simulator's reductions over the network
    # nodes (a (r, 1) tensor is reduced as a contiguous vector), which changes the last bits; a chunk
    # of one row is therefore run as two copies of it, and the copy dropped.
    batch = max(2, task.size)
    overrides = dict(task.base)
    for name, values in task.sampled.items():
        values = [float(v) for v in values]
        overrides[name] = torch.tensor(values * (batch // len(values)), dtype=dtype)
    loop = build_example(task.example_spec or task.example, task.design or task.variant, batch=batch,
                         overrides=overrides, dtype=dtype)
    run = task.run
    result = simulate(loop, run.t_end, run.dt, record_every=run.record_every if task.has_trajectory else None,
                      transient=run.transient, path=run.path, commit=False, allow_large=task.allow_large)
    metrics = result.metrics_frame().iloc[:task.size].copy()
    metrics = metrics.rename(columns={"plant": task.index_name})
    metrics[task.index_name] += task.start
    metrics.insert(0, "variant", task.variant)
    for offset, name in enumerate(task.sampled, start=2):
        metrics.insert(offset, name, [float(v) for v in task.sampled[name]])
    trajectory = result.to_frame(plant=0) if task.has_trajectory else None
    return metrics, trajectory


# ----------------------------------------------------------------------------------- chunk files
class ChunkIntegrityWarning(UserWarning):
    """A chunk file on disk failed its check and is recomputed (or, for a trajectory, not used)."""


class InvalidChunk(ValueError):
    """A chunk's file failed its check; the message is the reason."""


def _csv_text(frame) -> str:
    """A frame as CSV text at full precision (``%.17g``: every float64 back bit for bit)."""
    return frame.to_csv(index=False, float_format="%.17g")


def _write_text_atomic(text: str, path: Path) -> None:
    """Write text to a temporary file, then rename it into place (a reader never sees a partial file; a full
    disk removes the temporary file and is a one-line :class:`~torch_adaptive.design._files.DiskFullError`)."""
    write_text_atomic(path, text)


def read_csv_exact(path):
    """Read a CSV written by this module, floats bit for bit.

    pandas >= 3 parses floats exactly by default (and deprecates ``float_precision``); older
    versions need ``float_precision="round_trip"``.

    Args:
        path: a path or a file-like object.
    """
    import pandas as pd

    if int(pd.__version__.split(".")[0]) >= 3:
        return pd.read_csv(path)
    return pd.read_csv(path, float_precision="round_trip")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _finite_when_bounded(frame) -> list[str]:
    """The numeric columns that are finite in every bounded row (the metrics a reader must find finite).

    A bounded plant may have NaN metrics (t_div; a metric not applicable to its design; a metric
    with no samples), so which columns must be finite is recorded from the computed frame.
    """
    import numpy as np

    if "bounded" not in frame.columns or frame["bounded"].dtype != bool:
        return []
    bounded = frame[frame["bounded"]]
    return [name for name in frame.columns
            if name != "bounded" and frame[name].dtype.kind in "fiu" and bool(np.isfinite(bounded[name]).all())]


def execute_chunk(task: ChunkTask, compute: Callable = simulate_chunk) -> str:
    """Worker side: compute a chunk and store it.

    Order: the trajectory, then the check record, then the metrics file (the commit point: a chunk
    whose metrics file exists has its record and trajectory on disk).
    """
    metrics, trajectory = compute(task)
    record = {"key": task.key, "code": task.code}
    if trajectory is not None:
        text = _csv_text(trajectory)
        _write_text_atomic(text, task.trajectory_path)
        record["trajectory"] = {"sha256": _sha256(text.encode()), "rows": len(trajectory),
                                "columns": [str(c) for c in trajectory.columns]}
    text = _csv_text(metrics)
    record["metrics"] = {"sha256": _sha256(text.encode()), "rows": len(metrics),
                         "columns": [str(c) for c in metrics.columns],
                         "finite_when_bounded": _finite_when_bounded(metrics)}
    _write_text_atomic(json.dumps(record, indent=1), task.record_path)
    _write_text_atomic(text, task.path)
    return str(task.path)


def _read_record(task: ChunkTask) -> dict:
    """The chunk's check record; InvalidChunk if it is missing, unreadable or of another chunk."""
    try:
        record = json.loads(task.record_path.read_text())
    except FileNotFoundError:
        raise InvalidChunk(f"no check record {task.record_path.name}") from None
    except (OSError, ValueError) as err:
        raise InvalidChunk(f"unreadable check record {task.record_path.name} ({type(err).__name__})") from None
    if not isinstance(record, dict) or record.get("key") != task.key:
        raise InvalidChunk(f"check record {task.record_path.name} is not this chunk's")
    return record


def _read_checked_csv(path: Path, expected: dict | None, what: str):
    """Parse a CSV and check it against its record (columns, rows, SHA-256); (frame, raw bytes).

    Raises:
        InvalidChunk: empty, unparseable (e.g. truncated mid-row), other columns or row count, or
            contents other than those written.
    """
    import pandas as pd

    if not isinstance(expected, dict):
        raise InvalidChunk(f"the check record has no entry for the {what}")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InvalidChunk(f"unreadable ({type(err).__name__}: {err})") from None
    if not data:
        raise InvalidChunk("empty file (0 bytes)")
    try:
        frame = read_csv_exact(io.BytesIO(data))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError, UnicodeDecodeError) as err:
        raise InvalidChunk(f"unparseable CSV ({' '.join(str(err).split())})") from None
    columns = [str(c) for c in frame.columns]
    if columns != list(expected.get("columns", [])):
        missing = [c for c in expected.get("columns", []) if c not in columns]
        raise InvalidChunk(f"columns differ from those written (missing: {missing or 'none'}; "
                           f"{len(columns)} columns, expected {len(expected.get('columns', []))})")
    if len(frame) != expected.get("rows"):
        raise InvalidChunk(f"{len(frame)} rows, expected {expected.get('rows')}")
    return frame, data


def load_chunk(task: ChunkTask):
    """The metrics of a chunk on disk, checked (and its trajectory, when it keeps one).

    Checks: the check record is this chunk's; the file parses; its columns are those written;
    one row a row of the chunk, the row ids are ``start..stop-1`` and the variant is the task's;
    ``bounded`` is boolean; the metrics recorded as finite for bounded rows are finite there;
    the bytes are those written (SHA-256). The trajectory: parses, columns, rows, SHA-256.

    Raises:
        InvalidChunk: with the reason of the first failed check.
    """
    import numpy as np

    record = _read_record(task)
    expected = record.get("metrics")
    frame, data = _read_checked_csv(task.path, expected, "metrics")
    if len(frame) != task.size:
        raise InvalidChunk(f"{len(frame)} rows, expected {task.size} (rows {task.start}..{task.stop - 1})")
    if task.index_name not in frame.columns or frame[task.index_name].tolist() != list(range(task.start, task.stop)):
        raise InvalidChunk(f"column {task.index_name!r} is not {task.start}..{task.stop - 1}")
    if "variant" in frame.columns and not (frame["variant"] == task.variant).all():
        raise InvalidChunk(f"column 'variant' is not {task.variant!r} throughout")
    if "bounded" in frame.columns:
        if frame["bounded"].dtype != bool:
            raise InvalidChunk("column 'bounded' is not True/False throughout")
        bounded = frame[frame["bounded"]]
        for name in expected.get("finite_when_bounded", []):
            values = bounded[name] if name in bounded.columns else None
            if values is None or values.dtype.kind not in "fiu" or not bool(np.isfinite(values).all()):
                raise InvalidChunk(f"metric {name!r} is not finite in every bounded row")
    if _sha256(data) != expected.get("sha256"):
        raise InvalidChunk("contents differ from those written (SHA-256 mismatch: edited or damaged)")
    if task.has_trajectory:
        try:
            load_trajectory(task, record)
        except InvalidChunk as bad:
            raise InvalidChunk(f"trajectory {task.trajectory_path.name}: {bad}") from None
    return frame


def load_trajectory(task: ChunkTask, record: dict | None = None):
    """The trajectory of row 0 stored by ``task``, checked against the chunk's check record.

    Raises:
        InvalidChunk: missing record or file, unparseable, other columns or rows, other contents.
    """
    record = _read_record(task) if record is None else record
    expected = record.get("trajectory")
    if not task.trajectory_path.exists():
        raise InvalidChunk("missing")
    frame, data = _read_checked_csv(task.trajectory_path, expected, "trajectory")
    if _sha256(data) != expected.get("sha256"):
        raise InvalidChunk("contents differ from those written (SHA-256 mismatch: edited or damaged)")
    return frame


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` returns.

    Attributes:
        frames: chunk key -> metrics DataFrame (read back from disk) of every chunk that succeeded.
        failures: [(task, one-line error, traceback)] of the chunks that raised.
        computed: chunks computed by this call. skipped: chunks found on disk (and valid).
        recomputed: chunks found on disk that failed their check, so were computed again.
    """

    frames: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    computed: int = 0
    skipped: int = 0
    recomputed: int = 0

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
        """Write the failed chunks and their tracebacks (None if there are none: a stale file of an earlier run
        is then removed)."""
        if not self.failures:
            if path.name == "failures.txt":
                remove_stale_failures(path.parent)
            return None
        write_text_atomic(path, "".join(f"{task.study} {task.example} {task.variant} rows {task.start}.."
                                        f"{task.stop - 1}: {message}\n{trace}\n"
                                        for task, message, trace in self.failures))
        return path


def _cost(task: ChunkTask) -> float:
    """A rough relative cost, to start the longest chunks first (a design that cannot be compiled, no_dsc's
    nested forward-mode AD, costs ~8x a step)."""
    from ..design._variants import DESIGNS

    design = DESIGNS.get(task.variant)
    per_step = 8.0 if design is not None and not design.compilable else 1.0
    return task.run.steps * per_step * (1.0 + task.size / 128)


# ----------------------------------------------------------------------------------- before the work
CSV_FIELD_BYTES = 24  # a %.17g float and its comma
CHUNK_RECORD_BYTES = 4096  # a chunk's check record (JSON)


def estimate_chunk_bytes(task: ChunkTask) -> int:
    """An upper estimate of the bytes of a chunk's files: its metrics rows (about 48 columns), its check record
    and, when kept, the recorded trajectory of row 0 (about 32 columns a sample)."""
    size = task.size * 48 * CSV_FIELD_BYTES + CHUNK_RECORD_BYTES
    if task.has_trajectory:
        samples = int(task.run.t_end / task.run.record_every) + 2
        size += samples * 32 * CSV_FIELD_BYTES
    return size


def remove_foreign_chunks(chunk_dir: Path, code: str) -> int:
    """Remove the chunks of ``chunk_dir`` computed by other code (their check record names another code
    identity): never read, they would only pile up. Returns how many were removed."""
    removed = 0
    for record_path in sorted(Path(chunk_dir).glob("*.check.json")):
        try:
            recorded = json.loads(record_path.read_text()).get("code")
        except (OSError, ValueError, AttributeError):
            continue  # unreadable: load_chunk reports it when a task meets it
        if recorded is None or recorded == code:
            continue
        stem = record_path.name[: -len(".check.json")]
        for path in (record_path, chunk_dir / f"{stem}.csv", chunk_dir / f"{stem}.trajectory.csv"):
            path.unlink(missing_ok=True)
        removed += 1
    return removed


def prepare_chunk_dirs(tasks: Sequence[ChunkTask], *, log=None) -> None:
    """Before any chunk is computed: every chunk folder writable (created), the free space enough for the chunks
    not on disk, and the chunks of other code identities removed (a one-line note a folder, to ``log``).

    Raises:
        ValueError: naming the folder that cannot be written, or that lacks the space.
    """
    by_dir: dict[Path, list[ChunkTask]] = {}
    for task in tasks:
        by_dir.setdefault(Path(task.chunk_dir), []).append(task)
    for chunk_dir, own in by_dir.items():
        check_writable(chunk_dir, "chunk folder")
        codes = {task.code for task in own}
        if len(codes) == 1 and chunk_dir.is_dir():
            removed = remove_foreign_chunks(chunk_dir, codes.pop())
            if removed and log is not None:
                log(f"removed {removed} chunk(s) of other code from {chunk_dir} (never read: the code changed)")
    needed = sum(estimate_chunk_bytes(t) for t in tasks if not t.path.exists())
    for chunk_dir in by_dir:
        check_free_space(chunk_dir, needed, "chunk folder")
        chunk_dir.mkdir(parents=True, exist_ok=True)


# ----------------------------------------------------------------------------------- thread safety
@functools.cache
def variant_thread_safe(example: str, variant: str) -> bool:
    """Whether the chunks of ``variant`` may run concurrently on a thread pool: what its design's parts
    declare (:attr:`~torch_adaptive.design._variants.Design.thread_safe`). Not ``no_dsc``: the nested
    ``torch.func.jvp`` of its exact derivatives uses forward-mode AD, whose dual levels torch keeps per
    process, so two threads' levels collide ("Trying to access a forward AD level with an invalid index").
    An unknown variant is taken as unsafe (its chunks then fail with the builder's error). ``example`` is
    kept for the callers: the answer does not depend on it.
    """
    from ..design._variants import design_of

    try:
        return design_of(variant).thread_safe
    except ValueError:
        return False


# ----------------------------------------------------------------------------------- the sweep
def run_sweep(tasks: Sequence[ChunkTask], executor: Executor | None = None, *, progress: bool = True,
              desc: str = "sweep", compute: Callable = simulate_chunk) -> SweepOutcome:
    """Run the chunks not on disk yet (or failing their check), store each when it finishes, read all back.

    Args:
        tasks: the chunks (keys must be unique).
        executor: where to run them (None: in the calling thread). On a ``ThreadPoolExecutor``, the
            chunks of a variant that is not thread-safe (:func:`variant_thread_safe`) run one at a
            time on a thread of their own beside the pool (a one-line note says so).
        progress: a tqdm bar over the chunks (nothing is printed per step).
        desc: the bar's label.
        compute: task -> (metrics, trajectory); a picklable module-level function for process pools.

    Returns:
        A :class:`SweepOutcome`; a chunk that raised is in ``failures`` and the others are complete.

    Raises:
        ValueError: before any chunk is computed, if a chunk folder cannot be written or its device lacks the
            space the chunks need (:func:`prepare_chunk_dirs`).
        KeyboardInterrupt: on Ctrl-C (or SIGTERM, from the CLI), after cancelling the chunks not started (the
            finished ones are on disk; the executor's owner stops the running ones, see :func:`stop_executor_now`).
    """
    from tqdm.auto import tqdm

    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("tasks: two chunks have the same key (duplicate row ranges?)")
    prepare_chunk_dirs(tasks, log=lambda line: print(f"{desc}: {line}", file=sys.stderr))
    outcome = SweepOutcome()
    todo = []
    for task in tasks:
        if task.path.exists():
            try:
                outcome.frames[task.key] = load_chunk(task)
                continue
            except InvalidChunk as bad:
                warnings.warn(f"chunk {task.path}: {bad}; recomputing it", ChunkIntegrityWarning, stacklevel=2)
                outcome.recomputed += 1
        todo.append(task)
    outcome.skipped = len(tasks) - len(todo)
    todo.sort(key=_cost, reverse=True)  # longest first: better load balance
    bar = tqdm(total=len(tasks), initial=outcome.skipped, desc=desc, unit="chunk", disable=not progress,
               mininterval=1.0)
    if executor is None:
        executor = SerialExecutor()
    lane = None  # one thread for the chunks that must not run concurrently (thread pools only)
    unsafe: list[ChunkTask] = []
    if isinstance(executor, ThreadPoolExecutor):
        unsafe = [t for t in todo if not variant_thread_safe(t.example, t.variant)]
    if unsafe:
        lane = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sweep-serial-lane")
        names = sorted({t.variant for t in unsafe})
        bar.write(f"{desc}: {len(unsafe)} chunk(s) of {', '.join(names)} use forward-mode AD, which is not "
                  f"thread-safe: running them one at a time beside the thread pool", file=sys.stderr)
    unsafe_keys = {t.key for t in unsafe}
    futures: dict[Future, ChunkTask] = {}
    try:
        for task in todo:
            pool = lane if task.key in unsafe_keys else executor
            futures[pool.submit(execute_chunk, task, compute)] = task
        for future in as_completed(futures):
            task = futures[future]
            try:
                future.result()
                outcome.frames[task.key] = load_chunk(task)  # what later runs will reuse, checked
                outcome.computed += 1
            except Exception as err:  # noqa: BLE001 - a failing chunk is reported, the sweep goes on
                trace = "".join(traceback.format_exception(type(err), err, err.__traceback__))
                message = " ".join(f"{type(err).__name__}: {err}".split())
                outcome.failures.append((task, message, trace))
                bar.write(f"{desc}: chunk {task.variant} rows {task.start}..{task.stop - 1} failed: {message}")
            bar.update()
    except BaseException as stop:  # Ctrl-C (or an error of this loop): start nothing more
        for future in futures:
            future.cancel()
        if lane is not None:
            lane.shutdown(wait=False, cancel_futures=True)
        if isinstance(stop, KeyboardInterrupt):
            finished = outcome.skipped + outcome.computed
            bar.write(f"{desc}: interrupted; {finished} of {len(tasks)} chunks are on disk (a rerun "
                      f"reuses them)", file=sys.stderr)
        raise
    finally:
        bar.close()
    if lane is not None:
        lane.shutdown(wait=True)
    return outcome


def read_trajectory(task: ChunkTask):
    """The trajectory of row 0 stored by ``task``, checked (None if it keeps none, or it is missing or bad).

    A bad file (e.g. truncated) is reported with a :class:`ChunkIntegrityWarning` and not used:
    :func:`run_sweep` recomputes it on the next run.
    """
    if not task.has_trajectory or not task.trajectory_path.exists():
        return None
    try:
        return load_trajectory(task)
    except InvalidChunk as bad:
        warnings.warn(f"trajectory {task.trajectory_path}: {bad}; not used (a rerun recomputes it)",
                      ChunkIntegrityWarning, stacklevel=2)
        return None


class SerialExecutor(Executor):
    """An executor that runs each call at once in the calling thread (deterministic, no overhead).

    An ``Exception`` is delivered through the future, as executors do; a KeyboardInterrupt or
    SystemExit propagates at once, so that Ctrl-C stops the calls not made yet.
    """

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as err:  # noqa: BLE001 - delivered through the future, as executors do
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


def init_process_worker(threads: int = 1, parent_pid: int | None = None) -> None:
    """Process-pool worker initializer: :func:`init_worker`, SIGINT ignored, and the worker ends with its parent.

    Ctrl-C reaches the whole process group; the parent handles it (it terminates the workers,
    :func:`stop_executor_now`), so a worker neither prints a KeyboardInterrupt traceback nor goes on
    with the chunks already queued to it. However the parent ends (kill -9 included) the worker gets
    SIGTERM (:func:`~torch_adaptive.base._children.die_with_parent`), so no idle worker is left behind; nor
    is the pool's resource tracker, which exits when the last process holding its pipe has.
    """
    die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    init_worker(threads)


def init_dask_worker(threads: int = 1) -> None:
    """Dask worker setup (``client.run``): :func:`init_worker`, and the worker process ends with the process that
    started it (its nanny's, the main process)."""
    die_with_parent()
    init_worker(threads)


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
        with one_torch_thread(), _shut_down_on_exit(ThreadPoolExecutor(max_workers=workers)) as pool:
            yield pool
    else:
        import multiprocessing

        context = multiprocessing.get_context("spawn")  # no fork of a process that has torch's threads
        with _shut_down_on_exit(ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                    initializer=init_process_worker,
                                                    initargs=(1, os.getpid()))) as pool:
            yield pool


def stop_executor_now(pool: Executor, grace_s: float = 2.0) -> None:
    """Shut a pool down without waiting for its running calls (Ctrl-C).

    The queued calls are cancelled. A process pool's workers are terminated (SIGTERM, then SIGKILL
    after ``grace_s``) and reaped: a running chunk's work is lost, but it had written nothing
    but a temporary file (chunks are committed by an atomic rename), and the finished chunks are on
    disk. A thread cannot be stopped: a thread pool's running chunks finish in the background.
    """
    workers = []
    if isinstance(pool, ProcessPoolExecutor):
        workers = list((getattr(pool, "_processes", None) or {}).values())  # no public API before 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for process in workers:
        process.terminate()
    for process in workers:
        process.join(grace_s)
        if process.is_alive():
            process.kill()
            process.join(grace_s)


@contextmanager
def _shut_down_on_exit(pool: Executor) -> Iterator[Executor]:
    """Wait for the pool on a normal exit; on an error (e.g. Ctrl-C) stop it at once (:func:`stop_executor_now`)."""
    try:
        yield pool
    except BaseException:
        stop_executor_now(pool)  # the finished chunks are on disk already
        raise
    pool.shutdown(wait=True)


@contextmanager
def dask_executor(workers: int) -> Iterator[Executor]:
    """``client.get_executor()`` of a local Dask cluster (worker processes, one thread each)."""
    import logging

    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.run(init_dask_worker)
        yield client.get_executor()
