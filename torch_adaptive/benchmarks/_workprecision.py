"""Work-precision diagrams: the error of what the tables report against wall seconds per plant.

The SciMLBenchmarks / DiffEqDevTools ``WorkPrecisionSet`` way of comparing solvers, for the closed
loops of the examples:

* **Reference.** The library's own scheme (fixed-step RK4, the 3/8 rule, the tensor delay queue) at
  dt_ref = (finest dt of the sweep) / 10, on the first ``n_ref`` (>= 32) plants of a population:
  plant 0 nominal, plants 1.. drawn by :func:`torch_adaptive.design._population.sample_population`
  with a stated seed (its ``dt`` argument, the tau >= 2 dt floor, is the finest dt of the sweep).
* **Error** (:func:`error_measure`): the largest relative error, over those plants, of the metrics
  :data:`METRICS` and of max_t |y - y*| / max_t |y*| on the common recording grid; a metric's relative
  error is |m - m*| / max(|m*|, floor). Plants whose reference run diverged are left out; so are plants
  whose run diverged where the reference did not (or the reverse), counted per point
  (``n_status_mismatch``): a chaotic example diverges on different plants at different steps.
* **Work.** Wall seconds per plant for the whole horizon, each timed call in a fresh process with one
  intra-op thread (``torch.set_num_threads``, ``OMP_NUM_THREADS``). Library calls are preceded by a
  warm-up (a 2-step ``path="compiled"`` run when ``path="auto"`` will compile, then a 2-step eager run),
  so compilation is excluded from the time and reported beside it.
* **Curves.** The library over a dt sweep at B = ``batch`` (the reference plants are its first ``n_ref``)
  and at B = 1; ``torch_adaptive.benchmarks._baseline_scipy.solve_plant`` one plant at a time over relative
  tolerances (RK45, DOP853); the independent numpy implementation ``tests/reference/spec_reference.py``
  batched over the dt sweep.
* **Equal error** (:func:`time_at_error`): each curve's lower envelope interpolated linearly in log-log;
  speed claims are ratios of two curves' times at one error.

Every timed call runs through this module's worker (``python -m torch_adaptive.benchmarks._workprecision JOB``).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..base._grid import is_multiple

METRICS = ("rms_z1", "rms_z1_late", "tv_u", "int_u2")
ERROR_KEYS = (*METRICS, "y")  # "y": max_t |y - y*| relative to max_t |y*|
ERROR_FLOOR = 1e-6  # denominator floor of a relative error, in the metric's own unit
SEED = 0
SCIPY_SOLVER = "torch_adaptive.benchmarks._baseline_scipy:solve_plant"
NUMPY_SOLVER = "tests/reference/spec_reference.py:simulate_reference_batch"  # relative to the checkout
REPO_ROOT = Path(__file__).resolve().parents[2]  # the checkout (torch_adaptive/benchmarks/ -> root)


# ------------------------------------------------------------------------------------------------ setup
@dataclass(frozen=True)
class SweepSetup:
    """What one example's work-precision study runs.

    Attributes:
        example: ``"example1"`` or ``"example2"``.
        t_end: the horizon T. transient: T_tr of the metrics.
        dts: the fixed-step sweep of the library and numpy curves (each must divide T, T_tr, 0.75 T and
            the load step time; ``record_every`` must be a multiple of each).
        record_every: the common recording interval (the y error is measured on this grid).
        batch: B of the batched curves; the reference plants are its first ``n_ref``.
        n_ref: plants of the reference (and of the scipy curve).
        seed: the population's seed.
        rtols: the scipy curve's relative tolerances (atol: solve_plant's default).
        scipy_methods: the scipy methods.
        budget_s: an optional point (B = 1, scipy, numpy) whose call is projected, from the point before it
            on its curve, to take longer than this is skipped and listed; the library at B = ``batch`` and the
            reference always run.
        per_curve_process: run each curve's points in one process (quick mode) instead of one each.
        scipy_solver, numpy_solver: ``"module:function"`` or ``"path.py:function"`` (a relative path is
            taken from the checkout); tests point them at stubs.
        note: a sentence the report prints after the horizon (why this horizon).
    """

    example: str
    t_end: float
    transient: float
    dts: tuple[float, ...]
    record_every: float
    batch: int = 1024
    n_ref: int = 32
    seed: int = SEED
    rtols: tuple[float, ...] = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
    scipy_methods: tuple[str, ...] = ("RK45", "DOP853")
    budget_s: float = 120.0
    per_curve_process: bool = False
    scipy_solver: str = SCIPY_SOLVER
    numpy_solver: str = NUMPY_SOLVER
    note: str = ""

    @property
    def dt_ref(self) -> float:
        """The reference step: the finest dt of the sweep / 10."""
        return min(self.dts) / 10

    @property
    def population_dt(self) -> float:
        """The ``dt`` given to the population sampler (tau >= 2 dt): the finest dt of the sweep."""
        return min(self.dts)

    def check(self) -> None:
        """Validate the sweep against the grid rules before any work.

        Raises:
            ValueError: naming the offending step.
        """
        from ..design._examples import get_example

        spec = get_example(self.example)
        times = {"T": self.t_end, "T_tr": self.transient, "0.75 T (rms_z1_late)": 0.75 * self.t_end}
        t_step = spec.plant_params.get("t_step")
        if t_step is not None and t_step < self.t_end:
            times["the load step"] = float(t_step)
        if self.n_ref < 1 or self.batch < self.n_ref:
            raise ValueError(f"batch {self.batch} must hold the {self.n_ref} reference plants")
        for dt in (*self.dts, self.dt_ref):
            for what, value in times.items():
                if not _divides(dt, value):
                    raise ValueError(f"dt {dt:g}: must divide {what} = {value:g} ({self.example})")
            if not _divides(dt, self.record_every):
                raise ValueError(f"record_every {self.record_every:g}: must be a multiple of dt {dt:g}")
        tau = float(spec.parameters().actuator.delay)
        if max(self.dts) > tau / 2 * (1 + 1e-9):
            raise ValueError(f"dt {max(self.dts):g}: above tau/2 = {tau / 2:g} ({self.example})")


def _divides(dt: float, value: float) -> bool:
    return is_multiple(value, dt)


EXAMPLE1_HORIZON_NOTE = (
    "Example 1 runs a finite horizon: after a few seconds its closed loop amplifies perturbations at the level of the "
    "step's truncation error, so its metrics over the paper's T = 20 s stop converging in dt (an error floor of "
    "5-9 %; the studies report that as a spread). Up to T = 2 s they converge, and the scheme's order shows.")


def full_setups() -> dict[str, SweepSetup]:
    """The sweeps of the full benchmark (see the report for the sizes)."""
    return {
        # T = 2 s, T_tr = 1.5 (issue 16: Example 1's finite horizon, before the loop turns chaotic): every dt
        # divides 1.5 and 2; record every 0.1 (a multiple of each)
        "example1": SweepSetup("example1", 2.0, 1.5, (2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1), 0.1,
                               rtols=(1e-3, 1e-5, 1e-7), budget_s=40.0, note=EXAMPLE1_HORIZON_NOTE),
        # T = 40 min, T_tr = 10, load step at 20: every dt divides 10, 20, 30, 40; record every 0.08
        "example2": SweepSetup("example2", 40.0, 10.0, (2e-3, 4e-3, 1e-2, 2e-2, 4e-2, 8e-2), 0.08,
                               rtols=(1e-3, 1e-4, 1e-5, 1e-7, 1e-9), budget_s=40.0),
    }


def quick_setups() -> dict[str, SweepSetup]:
    """The quick (CI) sweeps: the same code path on tiny sizes (short T, 3 dts, B = 8, 4 reference plants)."""
    common = dict(batch=8, n_ref=4, rtols=(1e-3, 1e-6), budget_s=60.0, per_curve_process=True)
    return {
        "example1": SweepSetup("example1", 2.0, 0.5, (2e-2, 5e-2, 0.1), 0.1, **common),
        "example2": SweepSetup("example2", 1.6, 0.4, (2e-2, 4e-2, 8e-2), 0.08, **common),
    }


def population_overrides(example: str, n_plants: int, seed: int, dt: float) -> dict[str, np.ndarray]:
    """The population's per-plant parameters by spec name, (n_plants,) float64 arrays (plant 0 nominal)."""
    from ..design._examples import get_example
    from ..design._population import sample_population

    frame = sample_population(example, n_plants, seed, get_example(example).defaults(), dt)
    return {name: frame[name].to_numpy(dtype=np.float64) for name in frame.columns if name != "plant"}


# ------------------------------------------------------------------------------------------------ errors
def relative_errors(metrics: dict, ref_metrics: dict, y: np.ndarray | None, y_ref: np.ndarray | None, *,
                    bounded=None, ref_bounded=None, floor: float = ERROR_FLOOR) -> dict[str, np.ndarray]:
    """Per-plant relative errors of one run against the reference.

    Args:
        metrics, ref_metrics: metric name -> (P,) values of the same P plants (names of :data:`METRICS`).
        y, y_ref: (n_rec, P) outputs on the same recording grid (None: no "y" entry).
        bounded, ref_bounded: (P,) flags (None: all bounded). Plants not bounded in the reference get NaN
            (left out); plants bounded in the reference but not in the run get inf.
        floor: the denominator floor.

    Returns:
        key of :data:`ERROR_KEYS` -> (P,) array: |m - m*| / max(|m*|, floor); for "y",
        max_t |y - y*| / max(max_t |y*|, floor). A non-finite value against a finite reference is inf.
    """
    out: dict[str, np.ndarray] = {}
    n = len(np.asarray(ref_metrics[METRICS[0]]))
    ok_ref = np.ones(n, bool) if ref_bounded is None else np.asarray(ref_bounded, bool)
    ok_run = np.ones(n, bool) if bounded is None else np.asarray(bounded, bool)

    def finish(err: np.ndarray) -> np.ndarray:
        err = np.where(np.isnan(err), np.inf, err)  # finite reference, non-finite run
        err = np.where(ok_run, err, np.inf)
        return np.where(ok_ref, err, np.nan)

    for key in METRICS:
        m, ref = np.asarray(metrics[key], np.float64), np.asarray(ref_metrics[key], np.float64)
        with np.errstate(invalid="ignore"):
            err = np.abs(m - ref) / np.maximum(np.abs(ref), floor)
        err = np.where(np.isnan(ref) & np.isnan(m), 0.0, err)  # undefined for both (e.g. no late samples)
        out[key] = finish(err)
    if y is not None and y_ref is not None:
        y, y_ref = np.asarray(y, np.float64), np.asarray(y_ref, np.float64)
        with np.errstate(invalid="ignore"):
            scale = np.maximum(np.nanmax(np.abs(y_ref), axis=0), floor)
            err = np.max(np.abs(y - y_ref), axis=0) / scale
        out["y"] = finish(err)
    return out


def error_measure(errors: dict[str, np.ndarray]) -> float:
    """The largest error over metrics and plants (NaN entries, left-out plants, ignored; inf if any is inf)."""
    values = np.concatenate([np.ravel(v) for v in errors.values()]) if errors else np.array([])
    values = values[~np.isnan(values)]
    return float(values.max()) if values.size else math.nan


# ------------------------------------------------------------------------------------------------ equal error
def lower_envelope(errors, times) -> tuple[np.ndarray, np.ndarray]:
    """The points of a curve no other point beats on both axes, by increasing time (and decreasing error).

    Points with a non-finite or non-positive error or time are dropped.
    """
    e, t = np.asarray(errors, np.float64), np.asarray(times, np.float64)
    keep = np.isfinite(e) & np.isfinite(t) & (e > 0) & (t > 0)
    e, t = e[keep], t[keep]
    order = np.lexsort((e, t))  # by time, ties by error
    env_e, env_t = [], []
    for i in order:
        if not env_e or e[i] < env_e[-1]:
            env_e.append(e[i])
            env_t.append(t[i])
    return np.array(env_e), np.array(env_t)


def time_at_error(errors, times, target: float) -> tuple[float, str]:
    """A curve's time to reach error ``target``, interpolated linearly in log-log on its lower envelope.

    Returns:
        (time, qualifier): ``"="`` interpolated between two measured points (or a point at exactly
        ``target``); ``"<="`` the cheapest measured point already reaches ``target`` (its time is an upper
        bound); ``">"`` not reached: the time is that of the most expensive point (a lower bound);
        (nan, "none") for a curve with no finite point.
    """
    env_e, env_t = lower_envelope(errors, times)
    if not env_e.size:
        return math.nan, "none"
    if target >= env_e[0]:
        return float(env_t[0]), "=" if target == env_e[0] else "<="
    if target < env_e[-1]:
        return float(env_t[-1]), ">"
    i = int(np.nonzero(env_e > target)[0][-1])  # env_e[i] > target >= env_e[i + 1]
    if env_e[i + 1] == target:
        return float(env_t[i + 1]), "="
    le, lt = np.log(env_e[i:i + 2]), np.log(env_t[i:i + 2])
    frac = (math.log(target) - le[0]) / (le[1] - le[0])
    return float(math.exp(lt[0] + frac * (lt[1] - lt[0]))), "="


def speedup_at_error(fast: tuple[float, str], slow: tuple[float, str]) -> tuple[float, str]:
    """slow / fast from two :func:`time_at_error` results, with what the ratio is: "=", ">=", "<=" or "n/a"."""
    (tf, qf), (ts, qs) = fast, slow
    if qf in ("none", ">") or qs == "none":
        return math.nan, "n/a"  # the fast curve does not reach the error: no claim
    ratio = ts / tf
    if qs == ">":  # the slow curve would need more than its most expensive point
        return ratio, ">=" if qf in ("=", "<=") else "n/a"
    table = {("=", "="): "=", ("<=", "="): ">=", ("=", "<="): "<=", ("<=", "<="): "n/a"}
    return ratio, table[(qf, qs)]


def common_error(curves: dict[str, tuple]) -> float:
    """The smallest error every curve reaches: the largest of the curves' smallest finite errors."""
    smallest = []
    for errors, _times in curves.values():
        e = np.asarray(errors, np.float64)
        e = e[np.isfinite(e) & (e > 0)]
        if e.size:
            smallest.append(float(e.min()))
    return max(smallest) if smallest else math.nan


def observed_order(dts, errors) -> float:
    """Least-squares slope of log(error) against log(dt) over the finite points (NaN under 2 points)."""
    d, e = np.asarray(dts, np.float64), np.asarray(errors, np.float64)
    keep = np.isfinite(e) & (e > 0)
    if keep.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(d[keep]), np.log(e[keep]), 1)[0])


# ------------------------------------------------------------------------------------------------ worker
def _load_function(target: str):
    """``"module:function"`` or ``"path.py:function"`` (relative paths from the checkout) -> the function."""
    where, _, name = target.rpartition(":")
    if where.endswith(".py"):
        path = Path(where)
        path = path if path.is_absolute() else REPO_ROOT / path
        if not path.exists():
            raise FileNotFoundError(f"{path} is absent")
        spec = importlib.util.spec_from_file_location(f"_wp_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(where)
    if not hasattr(module, name):
        raise AttributeError(f"{where} has no {name}()")
    return getattr(module, name)


def solver_available(target: str) -> str | None:
    """None if ``target`` can be loaded here, else why not (one line)."""
    try:
        _load_function(target)
    except Exception as err:  # noqa: BLE001 - reported, the curve is skipped
        return f"{type(err).__name__}: {err}"
    return None


def _rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _single_process_kwargs(simulate) -> dict:
    """``workers=1, threads=1`` where :func:`~torch_adaptive.sim._simulate.simulate` takes them."""
    import inspect

    names = inspect.signature(simulate).parameters
    return {k: 1 for k in ("workers", "threads") if k in names}


def _will_compile(loop, steps: int, path: str) -> bool:
    """Whether ``simulate(path=path)`` will compile: mirrors the library's "auto" rule to choose the warm-up.

    The row's ``path`` says what ran; ``compile_in_wall`` flags a compiled run that was not warmed up.
    """
    if path != "auto":
        return path == "compiled"
    module = importlib.import_module("torch_adaptive.sim._simulate")  # the library whose rule is mirrored
    rule = getattr(module, "_auto_path", None)
    if rule is not None:
        return rule(loop, steps) == "compiled"
    threshold = getattr(module, "AUTO_COMPILE_PLANT_STEPS", None)
    return threshold is None or loop.batch * steps >= threshold


def _library_run(job: dict, run: dict, pop: dict) -> tuple[dict, dict]:
    import torch

    from ..design._examples import build_example
    from ..sim._simulate import simulate

    batch, dt, t_end = run["batch"], run["dt"], run["t_end"]
    dtype = getattr(torch, run.get("dtype", "float64"))
    first = run.get("first", 0)  # plants first .. first + batch - 1 of the population
    overrides = {name: torch.as_tensor(values[first:first + batch], dtype=torch.float64)
                 for name, values in pop.items()}
    loop = build_example(job["example"], "proposed", batch=batch, overrides=overrides, dtype=dtype)
    steps = round(t_end / dt)
    path = run.get("path", "auto")
    warmup = run.get("warmup", "auto")  # "auto": as the real call will need; "compiled": always; "none"
    scalars = {"compile_s": math.nan, "dtype": run.get("dtype", "float64")}
    # one process, one thread (the library's own process split is for the whole-process rows)
    pinned = {} if run.get("library_defaults") else _single_process_kwargs(simulate)
    compiled_warmup = warmup == "compiled" or (warmup == "auto" and _will_compile(loop, steps, path))
    if compiled_warmup:
        started = time.perf_counter()
        simulate(loop, 2 * dt, dt, path="compiled", record_every=dt, commit=False, **pinned)
        scalars["compile_s"] = time.perf_counter() - started
    if warmup != "none":
        simulate(loop, 2 * dt, dt, path="fused", record_every=dt, commit=False, **pinned)
    started = time.perf_counter()
    result = simulate(loop, t_end, dt, transient=run["transient"], record_every=run["record_every"], path=path,
                      commit=False, **pinned)
    wall = time.perf_counter() - started
    info = result.info
    scalars.update(wall_s=wall, steps=info["steps"], path=info["path"],
                   rhs_evals=info.get("rhs_evaluations", 4 * info["steps"]), peak_rss_mb=_rss_mb(),
                   compile_in_wall=bool(info["path"] == "compiled" and not compiled_warmup),
                   workers=info.get("workers", 1), library_threads=info.get("threads"),
                   record_bytes=sum(v[0].numel() * v.element_size() for v in result.series.values()),
                   n_rec=int(result.t.numel()))
    keep = run["keep"]
    arrays = {f"m_{k}": result.metrics[k][:keep].double().numpy() for k in METRICS}
    arrays["bounded"] = result.bounded[:keep].numpy().astype(bool)
    arrays["y"] = result.series["y"][:, :keep].double().numpy()
    arrays["t"] = result.t.double().numpy()
    return scalars, arrays


def _scipy_run(job: dict, run: dict, pop: dict) -> tuple[dict, dict]:
    solve = _load_function(job["solver"])
    keep, t_end = run["keep"], run["t_end"]
    t_rec = np.arange(round(t_end / run["record_every"]) + 1) * run["record_every"]

    def plant(i: int) -> dict:
        return {name: float(values[i]) for name, values in pop.items()}

    solve(job["example"], params=plant(0), method=run["method"], rtol=run["rtol"],
          t_end=min(t_end, 2 * run["record_every"]))  # warm-up: imports, caches
    walls, nfev, steps, status, ys = [], [], [], [], []
    metrics = {k: [] for k in METRICS}
    bounded = []
    for i in range(keep):
        started = time.perf_counter()
        out = solve(job["example"], params=plant(i), method=run["method"], rtol=run["rtol"], t_end=t_end,
                    transient=run["transient"])
        walls.append(time.perf_counter() - started)
        nfev.append(float(out.get("nfev", math.nan)))
        steps.append(float(out.get("steps", math.nan)))
        status.append(str(out.get("status", "")))
        for k in METRICS:
            metrics[k].append(float(out["metrics"].get(k, math.nan)))
        bounded.append(bool(out["metrics"].get("bounded", True)))
        t, y = np.asarray(out["t"], np.float64), np.asarray(out["y"], np.float64)
        if y.ndim == 2:  # the whole state on the grid, (N, n_t): y = x_1 is its first row
            y = y[0]
        ys.append(np.interp(t_rec, t, y, right=np.nan) if t.size else np.full(t_rec.shape, np.nan))
    scalars = dict(wall_s=float(np.sum(walls)), s_per_plant=float(np.mean(walls)), steps=float(np.mean(steps)),
                   rhs_evals=float(np.mean(nfev)), path="solve_ivp", compile_s=math.nan, peak_rss_mb=_rss_mb(),
                   status=sorted(set(status)))
    arrays = {f"m_{k}": np.array(v) for k, v in metrics.items()}
    arrays.update(bounded=np.array(bounded), y=np.stack(ys, axis=1), t=t_rec, walls=np.array(walls))
    return scalars, arrays


def _numpy_run(job: dict, run: dict, pop: dict) -> tuple[dict, dict]:
    simulate_batch = _load_function(job["solver"])
    batch, dt, t_end, keep = run["batch"], run["dt"], run["t_end"], run["keep"]
    params = {name: values[:batch] for name, values in pop.items()}
    simulate_batch(job["example"], "proposed", T=2 * dt, dt=dt, params=params, batch=batch)  # warm-up
    stride = round(run["record_every"] / dt)
    started = time.perf_counter()
    out = simulate_batch(job["example"], "proposed", T=t_end, dt=dt, params=params, batch=batch,
                         record_every=stride, transient=run["transient"])
    wall = time.perf_counter() - started
    steps = round(t_end / dt)
    scalars = dict(wall_s=wall, steps=steps, rhs_evals=4 * steps, path="numpy", compile_s=math.nan,
                   peak_rss_mb=_rss_mb())
    metrics = out["metrics"]
    arrays = {f"m_{k}": np.asarray(metrics[k], np.float64)[:keep] for k in METRICS}
    arrays["bounded"] = np.isnan(np.asarray(out["diverged_at"], np.float64))[:keep]
    arrays["y"] = np.asarray(out["y"], np.float64)[:, :keep]
    arrays["t"] = np.asarray(out["t"], np.float64)
    return scalars, arrays


_RUNNERS = {"library": _library_run, "scipy": _scipy_run, "numpy": _numpy_run}


def _worker(job_path: str) -> None:
    """Run the calls of one job file and write ``<out>_<i>.json`` / ``.npz`` for each."""
    job = json.loads(Path(job_path).read_text())
    threads = int(job.get("threads", 1))
    import torch

    torch.set_num_threads(threads)
    pop = population_overrides(job["example"], job["n_plants"], job["seed"], job["population_dt"])
    for i, run in enumerate(job["runs"]):
        scalars, arrays = _RUNNERS[job["kind"]](job, run, pop)
        scalars["threads"] = scalars.pop("library_threads", None) or torch.get_num_threads()
        np.savez(f"{job['out']}_{i}.npz", **arrays)
        Path(f"{job['out']}_{i}.json").write_text(json.dumps(scalars))


def thread_env(threads: int) -> dict:
    """The environment of a child process limited to ``threads`` intra-op threads."""
    n = str(threads)
    return dict(os.environ, OMP_NUM_THREADS=n, MKL_NUM_THREADS=n, OPENBLAS_NUM_THREADS=n)


@dataclass
class RunOutput:
    """What one timed call returned: scalars (wall_s, steps, ...) and arrays (m_<metric>, bounded, y, t)."""

    scalars: dict
    arrays: dict
    process_s: float = math.nan  # wall time of the whole process that made it (spawn to exit)


def run_job(kind: str, example: str, runs: list[dict], workdir: Path, *, n_plants: int, seed: int,
            population_dt: float, threads: int = 1, solver: str | None = None, name: str = "job",
            env: dict | None = None) -> list[RunOutput]:
    """Run ``runs`` in one fresh process (the worker of this module); return their outputs in order.

    ``process_s`` of each output is the wall time of that whole process (start, imports, population,
    build, warm-up and every run). ``env`` adds variables to the child's environment.

    Raises:
        RuntimeError: with the tail of the child's stderr, if it failed.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    stem = workdir / f"{name}_{time.time_ns()}"
    job = dict(kind=kind, example=example, runs=runs, n_plants=n_plants, seed=seed, population_dt=population_dt,
               threads=threads, solver=solver, out=str(stem))
    job_path = stem.with_suffix(".job.json")
    job_path.write_text(json.dumps(job))
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "torch_adaptive.benchmarks._workprecision", str(job_path)],
                          capture_output=True, text=True, env=dict(thread_env(threads), **(env or {})), check=False)
    process_s = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} run of {example} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    outputs = []
    for i in range(len(runs)):
        with np.load(f"{stem}_{i}.npz") as data:
            arrays = {k: data[k] for k in data.files}
        scalars_path = Path(f"{stem}_{i}.json")
        scalars = json.loads(scalars_path.read_text())
        scalars_path.write_text(json.dumps(dict(scalars, process_s=process_s)))  # the scratch record is complete
        outputs.append(RunOutput(scalars, arrays, process_s))
    return outputs


# ------------------------------------------------------------------------------------------------ the study
@dataclass
class WorkPrecision:
    """One example's study: a row per point (``frame``), the reference, what was skipped and why."""

    setup: SweepSetup
    frame: object  # pandas DataFrame, one row a point (see :func:`measure_example`)
    reference: dict
    skipped: list[str] = field(default_factory=list)

    def curves(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Curve label -> (errors, seconds per plant)."""
        out = {}
        for label, group in self.frame.groupby("curve", sort=False):
            out[label] = (group["err"].to_numpy(float), group["s_per_plant"].to_numpy(float))
        return out


def _ref_errors(run: RunOutput, ref: RunOutput, plants: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(per-plant errors of ``run`` against ``ref``, (P,) mask of plants whose bounded flag differs)."""
    t_ref, t = ref.arrays["t"], run.arrays["t"]
    y = run.arrays["y"][:, :plants]
    if t.shape != t_ref.shape or not np.allclose(t, t_ref, atol=1e-9):
        y = np.stack([np.interp(t_ref, t, y[:, j]) for j in range(y.shape[1])], axis=1)
    ref_m = {k: ref.arrays[f"m_{k}"][:plants] for k in METRICS}
    run_m = {k: run.arrays[f"m_{k}"][:plants] for k in METRICS}
    bounded, ref_bounded = run.arrays["bounded"][:plants], ref.arrays["bounded"][:plants]
    errors = relative_errors(run_m, ref_m, y, ref.arrays["y"][:, :plants], bounded=bounded, ref_bounded=ref_bounded)
    return errors, np.asarray(bounded, bool) != np.asarray(ref_bounded, bool)


def _row(curve: str, method: str, setup: SweepSetup, run: RunOutput, measured: tuple, *, batch: int,
         dt=math.nan, rtol=math.nan) -> dict:
    """One point: the plants whose bounded flag differs from the reference's are counted and left out."""
    errors, mismatch = measured
    errors = {k: np.where(mismatch, np.nan, v) for k, v in errors.items()}
    s = run.scalars
    per_plant = s.get("s_per_plant", s["wall_s"] / batch)
    row = dict(section="work-precision", example=setup.example, curve=curve, method=method, batch=batch,
               T=setup.t_end, dt=dt, rtol=rtol, steps=s.get("steps"), rhs_evals=s.get("rhs_evals"),
               threads=s.get("threads", 1), dtype=s.get("dtype", "float64"), path=s.get("path"),
               wall_s=s["wall_s"], compile_s=s.get("compile_s", math.nan), s_per_plant=per_plant,
               process_s=run.process_s, peak_rss_mb=s.get("peak_rss_mb", math.nan),
               err=error_measure(errors))
    for key in ERROR_KEYS:
        values = errors.get(key, np.array([math.nan]))
        finite = values[~np.isnan(values)]
        row[f"err_{key}"] = float(finite.max()) if finite.size else math.nan
    row["n_err_plants"] = int(np.sum(~np.isnan(errors[METRICS[0]])))
    row["n_status_mismatch"] = int(np.sum(mismatch))
    for key in METRICS:  # the nominal plant's metrics, for the spread over a sweep
        row[f"plant0_{key}"] = float(run.arrays[f"m_{key}"][0])
    row["plant0_comparable"] = bool(not mismatch[0]) if len(mismatch) else False
    row["n_inf_plants"] = int(np.isinf(np.stack(list(errors.values()))).any(axis=0).sum())
    return row


def measure_example(setup: SweepSetup, workdir: Path | str, *, progress: bool = True,
                    curves: tuple[str, ...] = ("library", "library_1", "scipy", "numpy"),
                    reference: RunOutput | None = None) -> WorkPrecision:
    """Run one example's work-precision study (reference first, then every curve); see the module docstring.

    Args:
        setup: the sweep.
        workdir: a scratch folder for the job files.
        progress: a progress bar.
        curves: which curves: ``library`` (B = batch), ``library_1`` (B = 1), ``scipy``, ``numpy``.
        reference: the reference run (:func:`compute_references`); None computes it first.

    Returns:
        The :class:`WorkPrecision`; its frame has one row a point: curve, method, batch, dt or rtol, steps,
        rhs_evals (per plant), threads, path, wall_s (the call), compile_s, s_per_plant, process_s, err and
        err_<key> per :data:`ERROR_KEYS`, n_err_plants, n_inf_plants.
    """
    import pandas as pd
    from tqdm.auto import tqdm

    setup.check()
    workdir = Path(workdir)
    dts = sorted(setup.dts, reverse=True)  # coarse to fine: the budget projects from the coarser point
    pop_kw = dict(n_plants=setup.batch, seed=setup.seed, population_dt=setup.population_dt)
    base = dict(t_end=setup.t_end, transient=setup.transient, record_every=setup.record_every)
    skipped: list[str] = []
    missing = {}
    if "scipy" in curves:
        missing["scipy"] = solver_available(setup.scipy_solver)
    if "numpy" in curves:
        missing["numpy"] = solver_available(setup.numpy_solver)
    for kind, why in missing.items():
        if why:
            skipped.append(f"{kind} curve skipped: {setup.scipy_solver if kind == 'scipy' else setup.numpy_solver} "
                           f"is not available ({why})")
    n_jobs = 1 + sum(len(dts) for c in ("library", "library_1") if c in curves)
    n_jobs += len(setup.rtols) * len(setup.scipy_methods) * ("scipy" in curves and not missing.get("scipy"))
    n_jobs += len(dts) * ("numpy" in curves and not missing.get("numpy"))
    bar = tqdm(total=n_jobs, desc=f"work-precision {setup.example}", disable=not progress)

    def _sweep(kind, label, runs, solver=None, budget=False):
        """Run ``runs`` (per process or all in one), skipping those projected over the budget."""
        if setup.per_curve_process:
            outs = run_job(kind, setup.example, runs, workdir, solver=solver, name=label.replace(" ", "_"), **pop_kw)
            bar.update(len(runs))
            return list(zip(runs, outs))
        done, last = [], None
        for run in runs:
            if budget and last is not None:
                projected = last[1].scalars["wall_s"] * _cost_ratio(kind, last[0], run, done)
                if projected > setup.budget_s:
                    skipped.append(f"{label}, {_setting(run)}: projected {projected:.0f} s > budget "
                                   f"{setup.budget_s:.0f} s (and every finer setting)")
                    bar.update(len(runs) - len(done))
                    break
            out = run_job(kind, setup.example, [run], workdir, solver=solver, name=label.replace(" ", "_"),
                          **pop_kw)[0]
            done.append((run, out))
            last = (run, out)
            bar.update()
        return done

    if reference is None:
        reference = compute_references({setup.example: setup}, workdir, processes=1)[setup.example]
    ref = reference
    bar.update()
    rows = []
    big = {}
    if "library" in curves:
        label = f"library B={setup.batch}"
        runs = [dict(base, batch=setup.batch, dt=dt, keep=setup.n_ref) for dt in dts]
        for run, out in _sweep("library", label, runs):
            big[run["dt"]] = out
            rows.append(_row(label, "library RK4", setup, out, _ref_errors(out, ref, setup.n_ref), batch=setup.batch,
                             dt=run["dt"]))
    if "library_1" in curves:
        label = "library B=1"
        runs = [dict(base, batch=1, dt=dt, keep=1) for dt in dts]
        for run, out in _sweep("library", label, runs, budget=True):
            twin = big.get(run["dt"])
            # the same per-plant arithmetic as the batched run: its error over the reference plants is the
            # batched run's; plant 0 of both runs is compared (batch_consistency)
            measured = _ref_errors(twin, ref, setup.n_ref) if twin is not None else _ref_errors(out, ref, 1)
            row = _row(label, "library RK4", setup, out, measured, batch=1, dt=run["dt"])
            if twin is not None:
                agree = relative_errors({k: out.arrays[f"m_{k}"][:1] for k in METRICS},
                                        {k: twin.arrays[f"m_{k}"][:1] for k in METRICS},
                                        out.arrays["y"][:, :1], twin.arrays["y"][:, :1])
                row["batch_consistency"] = error_measure(agree)
            rows.append(row)
    if "scipy" in curves and not missing.get("scipy"):
        for method in setup.scipy_methods:
            label = f"scipy {method}"
            runs = [dict(base, method=method, rtol=rtol, keep=setup.n_ref)
                    for rtol in sorted(setup.rtols, reverse=True)]
            for run, out in _sweep("scipy", label, runs, solver=setup.scipy_solver, budget=True):
                row = _row(label, f"solve_ivp {method}", setup, out, _ref_errors(out, ref, setup.n_ref), batch=1,
                           rtol=run["rtol"])
                row["status"] = ",".join(out.scalars.get("status", []))
                rows.append(row)
    if "numpy" in curves and not missing.get("numpy"):
        label = f"numpy B={setup.batch}"
        runs = [dict(base, batch=setup.batch, dt=dt, keep=setup.n_ref) for dt in dts]
        try:
            for run, out in _sweep("numpy", label, runs, solver=setup.numpy_solver, budget=True):
                rows.append(_row(label, "numpy RK4", setup, out, _ref_errors(out, ref, setup.n_ref),
                                 batch=setup.batch, dt=run["dt"]))
        except RuntimeError as err:  # a reference implementation still being written: say so, keep the rest
            skipped.append(f"numpy curve failed: {' '.join(str(err).split())[-400:]}")
    bar.close()
    reference = dict(dt=setup.dt_ref, plants=setup.n_ref, seed=setup.seed, population_dt=setup.population_dt,
                     wall_s=ref.scalars["wall_s"], steps=ref.scalars["steps"], path=ref.scalars["path"],
                     parts=ref.scalars.get("parts", 1),
                     diverged=int(np.sum(~ref.arrays["bounded"])),
                     metrics={k: ref.arrays[f"m_{k}"].tolist() for k in METRICS})
    return WorkPrecision(setup, pd.DataFrame(rows), reference, skipped)


def compute_references(setups: dict[str, SweepSetup], workdir: Path | str, *, processes: int = 1,
                       parts: int | None = None) -> dict[str, RunOutput]:
    """The reference run of each setup (library RK4 at ``dt_ref`` on its ``n_ref`` plants).

    Untimed, so its plants may be split into ``parts`` processes (default: ``processes``) run
    ``processes`` at a time; the parts are joined along the plant axis.
    """
    from concurrent.futures import ThreadPoolExecutor

    parts = parts or processes
    jobs = []
    for example, setup in setups.items():
        setup.check()
        bounds = np.linspace(0, setup.n_ref, min(parts, setup.n_ref) + 1).round().astype(int)
        for a, b in zip(bounds[:-1], bounds[1:]):
            run = dict(t_end=setup.t_end, transient=setup.transient, record_every=setup.record_every,
                       batch=int(b - a), first=int(a), dt=setup.dt_ref, keep=int(b - a))
            jobs.append((example, setup, run))

    def one(job):
        example, setup, run = job
        return run_job("library", example, [run], workdir, name=f"reference_{example}", n_plants=setup.n_ref,
                       seed=setup.seed, population_dt=setup.population_dt)[0]

    with ThreadPoolExecutor(max_workers=max(1, processes)) as pool:
        outputs = list(pool.map(one, jobs))
    out = {}
    for example in setups:
        pieces = [o for (ex, _, _), o in zip(jobs, outputs) if ex == example]
        arrays = {"t": pieces[0].arrays["t"]}
        for key in pieces[0].arrays:
            if key != "t":
                arrays[key] = np.concatenate([p.arrays[key] for p in pieces], axis=-1)
        scalars = dict(pieces[0].scalars, wall_s=float(sum(p.scalars["wall_s"] for p in pieces)),
                       parts=len(pieces))
        out[example] = RunOutput(scalars, arrays, float(sum(p.process_s for p in pieces)))
    return out


def _setting(run: dict) -> str:
    return f"rtol {run['rtol']:g}" if "rtol" in run else f"dt {run['dt']:g}"


def _cost_ratio(kind: str, prev: dict, run: dict, done: list) -> float:
    """Projected cost of ``run`` over that of ``prev`` (the point before it on its curve)."""
    if "dt" in run:
        return prev["dt"] / run["dt"]  # fixed step: cost ~ steps
    if len(done) >= 2:  # tolerances: the growth of the last two points, at least 1
        (_, a), (_, b) = done[-2], done[-1]
        return max(1.0, b.scalars["wall_s"] / max(a.scalars["wall_s"], 1e-9))
    return 3.0


# ------------------------------------------------------------------------------------------------ report
def claims_at_error(study: WorkPrecision, error: float, fast: str) -> list[dict]:
    """The speed of curve ``fast`` against every other curve at equal measured error ``error``."""
    curves = study.curves()
    if fast not in curves:
        return []
    mine = time_at_error(*curves[fast], error)
    out = []
    for label, data in curves.items():
        if label == fast:
            continue
        other = time_at_error(*data, error)
        ratio, kind = speedup_at_error(mine, other)
        out.append(dict(error=error, fast=fast, slow=label, fast_s=mine[0], fast_q=mine[1], slow_s=other[0],
                        slow_q=other[1], ratio=ratio, ratio_q=kind))
    return out


def converges(study: WorkPrecision) -> bool:
    """Whether the library's batched curve converges: observed order >= 0.5 and finest error <= 0.1."""
    lib = study.frame[study.frame.curve == f"library B={study.setup.batch}"]
    lib = lib[np.isfinite(lib["err"])].sort_values("dt")
    if len(lib) < 2:
        return False
    order = observed_order(lib["dt"], lib["err"])
    return bool(np.isfinite(order) and order >= 0.5 and lib["err"].iloc[0] <= 0.1)


def convergence_text(study: WorkPrecision) -> str:
    """What the library's batched curve does as dt shrinks, computed from the points (observed order)."""
    frame = study.frame
    every = frame[frame.curve == f"library B={study.setup.batch}"].sort_values("dt")
    lib = every[np.isfinite(every["err"])]
    lost = every[~np.isfinite(every["err"])]
    if len(lib) < 2:
        return "Too few library points with a finite error to say how the error behaves with dt."
    order = observed_order(lib["dt"], lib["err"])
    fine, coarse = lib.iloc[0], lib.iloc[-1]
    per_metric = {key: observed_order(lib["dt"], lib[f"err_{key}"]) for key in ERROR_KEYS}
    orders = ", ".join(f"{k} {v:.2f}" for k, v in per_metric.items() if np.isfinite(v))
    text = (f"Library, B = {study.setup.batch}: the error goes from {coarse['err']:.2e} at dt = {coarse['dt']:g} to "
            f"{fine['err']:.2e} at dt = {fine['dt']:g}; least-squares order in dt {order:.2f} (RK4 alone: 4"
            + (f"; per metric: {orders}" if orders else "") + "). ")
    if len(lost):
        text += (f"At dt = {', '.join(f'{d:g}' for d in lost.dt)} no plant is comparable (every plant bounded in the "
                 "reference diverged, or the reverse). ")
    mismatches = every["n_status_mismatch"].to_numpy()
    if mismatches.any():
        text += (f"Per point {int(mismatches.min())}..{int(mismatches.max())} of the {study.setup.n_ref} plants "
                 "diverge where the reference does not, or the reverse (left out of the error). ")
    errors = lib["err"].to_numpy()
    monotone = bool(np.all(np.diff(errors) >= 0))  # sorted by dt: the error should grow with dt
    if not converges(study):
        text += ("The errors against the reference do **not** fall with dt, the behaviour of a closed loop that "
                 "amplifies perturbations at the level of the step's truncation error (chaotic after the transient): "
                 "the reported metrics are not converged by shrinking dt. Across the sweep the nominal plant's "
                 f"metrics spread over {_metric_spread(study)}. Speed claims on this example compare times at "
                 "errors that are not small.")
    elif not monotone:
        text += "The error does not fall monotonically with dt (see the table)."
    else:
        text += "The error falls monotonically as dt shrinks."
    return text


def _metric_spread(study: WorkPrecision) -> str:
    """The nominal plant's metrics over the library's dt sweep against the reference's, as text."""
    frame = study.frame
    lib = frame[frame.curve == f"library B={study.setup.batch}"]
    lib = lib[lib["plant0_comparable"].astype(bool)]  # its bounded flag agrees with the reference's
    parts = []
    for key in METRICS:
        values = lib[f"plant0_{key}"].to_numpy(float)
        values = values[np.isfinite(values)]
        ref = study.reference["metrics"][key][0]
        if values.size:
            parts.append(f"{key} {values.min():.4g}..{values.max():.4g} (reference {ref:.4g})")
    return "; ".join(parts) if parts else "no finite values"


def path_note(study: WorkPrecision) -> str:
    """Where ``path="auto"`` ran a curve eagerly at a coarser dt that cost more than a compiled finer dt."""
    notes = []
    for label, group in study.frame[study.frame.curve.str.startswith("library")].groupby("curve", sort=False):
        eager, compiled = group[group.path != "compiled"], group[group.path == "compiled"]
        if not len(eager) or not len(compiled):
            continue
        cheapest = compiled.loc[compiled["s_per_plant"].idxmin()]
        slower = eager[(eager["s_per_plant"] > cheapest["s_per_plant"]) & (eager["dt"] > cheapest["dt"])]
        if len(slower):
            notes.append(f"{label}: `path=\"auto\"` ran dt = {', '.join(f'{d:g}' for d in sorted(slower.dt))} "
                         f"eagerly ({slower['s_per_plant'].min():.3g}..{slower['s_per_plant'].max():.3g} s a plant), "
                         f"slower than its compiled run at the finer dt = {cheapest['dt']:g} "
                         f"({cheapest['s_per_plant']:.3g} s, compilation apart), so those points are off its envelope")
    return "; ".join(notes) + "." if notes else ""


def plot_work_precision(study: WorkPrecision, path: Path | str, marks: tuple[float, ...] = ()) -> Path:
    """The work-precision figure (log-log: x = error, y = seconds per plant), one line a curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    styles = {"library": ("o-", "C0"), "scipy RK45": ("s--", "C1"), "scipy DOP853": ("^--", "C2"),
              "numpy": ("D-.", "C3")}
    plotted = 0
    for label, group in study.frame.groupby("curve", sort=False):
        group = group[np.isfinite(group["err"]) & (group["err"] > 0)]
        if not len(group):
            continue
        key = "library" if label.startswith("library") else "numpy" if label.startswith("numpy") else label
        marker, color = styles.get(key, ("x-", None))
        if label == "library B=1":
            marker, color = "o:", "C4"
        ax.loglog(group["err"], group["s_per_plant"], marker, color=color, label=label)
        plotted += 1
        for _, r in group.iterrows():
            text = f"{r['rtol']:.0e}" if np.isfinite(r["rtol"]) else f"{r['dt']:g}"
            ax.annotate(text, (r["err"], r["s_per_plant"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    for e in marks:
        if np.isfinite(e) and e > 0:
            ax.axvline(e, color="0.6", ls=":", lw=1)
    s = study.setup
    ax.set_xlabel(f"error: max relative error over {s.n_ref} plants of {', '.join(METRICS)}, max|y - y*|/max|y*|")
    ax.set_ylabel(f"wall seconds per plant (T = {s.t_end:g}, one thread)")
    ax.set_title(f"{s.example}: work-precision (reference: library RK4, dt = {s.dt_ref:g})")
    if plotted:
        ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def setup_dict(setup: SweepSetup) -> dict:
    """The setup as plain data (manifests)."""
    return asdict(setup)


def with_overrides(setup: SweepSetup, **changes) -> SweepSetup:
    """A copy of ``setup`` with fields changed (tests, sizes)."""
    return replace(setup, **changes)



# ------------------------------------------------------------------------------------------ the order-4 scheme
# the integration schemes compared (spec §7): simulate()'s options, and the numpy reference's for the same scheme
SCHEMES = {
    "linear_u": dict(history="linear_u"),
    "cubic_v": dict(history="cubic_v", events=True),  # the library's defaults: sharp crossings, load-step break
    "cubic_v_no_events": dict(history="cubic_v", events=False),
    "cubic_v_literal": dict(history="cubic_v", events=True, sharp_crossings=False, break_at_load_step=False),
}
_REFERENCE_SCHEMES = {
    "linear_u": dict(history="linear_u"),
    "cubic_v": dict(history="cubic_v", events=True, sharp_crossings=True, break_at_load_step=True),
    "cubic_v_no_events": dict(history="cubic_v", events=False, break_at_load_step=True),
    "cubic_v_literal": dict(history="cubic_v", events=True, sharp_crossings=False, break_at_load_step=False),
    "cubic_v_classical": dict(history="cubic_v", events=True, sharp_crossings=True, break_at_load_step=True,
                              tableau="rk4"),  # classical RK4 (the reference only)
}
RATIO_WINDOW = (1.25, 1.6)  # tau/dt where spec §7 expects the 3/8 rule's largest errors (reported apart)


@dataclass(frozen=True)
class SchemeStudy:
    """A dt sweep of the integration schemes on the population's first ``n_plants`` plants, against one run of
    the order-4 scheme (events on) at ``dt_ref``. The error is :func:`error_measure` (W2: rms_z1, rms_z1_late,
    tv_u, int_u2, y), per plant; plants with tau/dt in :data:`RATIO_WINDOW` are reported apart."""

    example: str
    t_end: float
    transient: float
    dts: tuple[float, ...]
    dt_ref: float
    record_every: float
    n_plants: int = 32
    seed: int = SEED
    population_dt: float = 2e-3  # the full protocol's (its finest dt): the same plants


def scheme_studies() -> dict[str, SchemeStudy]:
    """Example 2 on the 32-plant protocol (T = 40, T_tr = 10) and Example 1's finite-horizon section (t <= 2 s)."""
    return {"example2": SchemeStudy("example2", 40.0, 10.0, (0.08, 0.04, 0.02), 0.005, 0.08),
            "example1": SchemeStudy("example1", 2.0, 0.0, (0.05, 0.025, 0.0125), 0.003125, 0.05)}


def scheme_run(engine: str, study: SchemeStudy, scheme: str, dt: float, pop: dict) -> dict:
    """One batched run of ``scheme`` at ``dt``: ``engine`` "library" (simulate, fused path) or "numpy" (the
    independent reference, tests/reference/spec_reference.py, equal to the library plant by plant to ~1e-14:
    tests/test_order4.py). Returns metrics (P,) arrays, y (n_rec, P), bounded (P,), rhs (batched evaluations),
    wall_s."""
    started = time.perf_counter()
    if engine == "library":
        import torch

        from ..design._examples import build_example
        from ..sim._simulate import simulate

        overrides = {name: torch.as_tensor(values, dtype=torch.float64) for name, values in pop.items()}
        loop = build_example(study.example, "proposed", batch=len(pop["tau"]), overrides=overrides)
        r = simulate(loop, study.t_end, dt, transient=study.transient, record_every=study.record_every,
                     path="fused", commit=False, record=("y",), **SCHEMES[scheme])
        out = dict(metrics={k: r.metrics[k].numpy() for k in METRICS}, y=r.series["y"].numpy(),
                   bounded=r.bounded.numpy(), rhs=r.info["rhs_evaluations"])
    else:
        simulate_batch = _load_function(NUMPY_SOLVER)
        r = simulate_batch(study.example, "proposed", T=study.t_end, dt=dt, params=pop, batch=len(pop["tau"]),
                           record_every=round(study.record_every / dt), transient=study.transient,
                           **_REFERENCE_SCHEMES[scheme])
        out = dict(metrics={k: np.asarray(r["metrics"][k], np.float64) for k in METRICS}, y=np.asarray(r["y"]),
                   bounded=np.isnan(np.asarray(r["diverged_at"], np.float64)),
                   rhs=r.get("rhs_evals", 4 * round(study.t_end / dt)))
    out["wall_s"] = time.perf_counter() - started
    return out


def scheme_table(study: SchemeStudy, schemes=("linear_u", "cubic_v_literal", "cubic_v_no_events", "cubic_v"),
                 engine: str = "numpy", reference: dict | None = None, progress: bool = False):
    """The schemes' W2 error per dt (worst over plants; outside and inside :data:`RATIO_WINDOW` apart), their
    fitted orders and work (batched rhs evaluations), as a DataFrame; also the per-plant errors.

    Returns:
        (table, per_plant, reference run): table rows (scheme, dt, w2_all, w2_outside, w2_inside, n_inside,
        rhs_evals, wall_s) plus one row per scheme with dt = NaN holding the LS orders of w2_all / w2_outside.
    """
    import pandas as pd

    pop = population_overrides(study.example, study.n_plants, study.seed, study.population_dt)
    ref = reference if reference is not None else scheme_run("numpy", study, "cubic_v", study.dt_ref, pop)
    rows, per_plant = [], []
    for scheme in schemes:
        values = {"all": [], "outside": []}
        for dt in study.dts:
            run = scheme_run(engine, study, scheme, dt, pop)
            errors = relative_errors(run["metrics"], ref["metrics"], run["y"], ref["y"], bounded=run["bounded"],
                                     ref_bounded=ref["bounded"])
            worst = np.nanmax(np.stack([errors[k] for k in ERROR_KEYS]), axis=0)  # (P,) W2 per plant
            ratio = pop["tau"] / dt
            inside = (ratio >= RATIO_WINDOW[0]) & (ratio <= RATIO_WINDOW[1])
            row = dict(scheme=scheme, dt=dt, w2_all=float(np.nanmax(worst)),
                       w2_outside=float(np.nanmax(worst[~inside])) if (~inside).any() else math.nan,
                       w2_inside=float(np.nanmax(worst[inside])) if inside.any() else math.nan,
                       n_inside=int(inside.sum()), rhs_evals=run["rhs"], wall_s=run["wall_s"])
            rows.append(row)
            values["all"].append(row["w2_all"])
            values["outside"].append(row["w2_outside"])
            per_plant.append(pd.DataFrame(dict(scheme=scheme, dt=dt, plant=np.arange(len(worst)), tau=pop["tau"],
                                               w2=worst, inside=inside)))
            if progress:
                print(f"{study.example} {scheme} dt={dt:g}: W2 {row['w2_all']:.3g} (outside {row['w2_outside']:.3g},"
                      f" inside {row['w2_inside']:.3g}, {row['n_inside']} plants) rhs {row['rhs_evals']} "
                      f"wall {row['wall_s']:.1f} s", flush=True)
        rows.append(dict(scheme=scheme, dt=math.nan, w2_all=observed_order(study.dts, values["all"]),
                         w2_outside=observed_order(study.dts, values["outside"]), w2_inside=math.nan,
                         n_inside=0, rhs_evals=math.nan, wall_s=math.nan))
    return pd.DataFrame(rows), pd.concat(per_plant, ignore_index=True), ref


def step_for_error(table, scheme: str, target: float = 1e-3, column: str = "w2_outside") -> tuple[float, str]:
    """The largest dt whose W2 error reaches ``target``, log-log interpolated between the sweep's points:
    (dt, "=") interpolated, (dt, ">=") the coarsest point already reaches it, (nan, "none") never reached."""
    rows = table[(table.scheme == scheme) & table.dt.notna()].sort_values("dt")
    dts, errors = rows.dt.to_numpy(), rows[column].to_numpy()
    if not np.isfinite(errors).any() or np.nanmin(errors) > target:
        return math.nan, "none"
    if errors[-1] <= target:
        return float(dts[-1]), ">="
    i = int(np.nonzero(errors <= target)[0][-1])  # errors[i] <= target < errors[i + 1]
    le, ld = np.log(errors[i:i + 2]), np.log(dts[i:i + 2])
    return float(math.exp(ld[0] + (math.log(target) - le[0]) / (le[1] - le[0]) * (ld[1] - ld[0]))), "="


def plot_schemes(tables: dict, path: Path | str) -> Path:
    """W2 error (plants outside the tau/dt window) against batched rhs evaluations, one panel an example,
    one curve a scheme."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tables), figsize=(5.5 * len(tables), 4.2), squeeze=False)
    for ax, (example, table) in zip(axes[0], tables.items()):
        for scheme, rows in table[table.dt.notna()].groupby("scheme", sort=False):
            ax.loglog(rows.rhs_evals, rows.w2_outside, "o-", label=scheme)
        ax.set_xlabel("right-hand-side evaluations (batched)")
        ax.set_ylabel("W2 error (worst plant outside tau/dt in [1.25, 1.6])")
        ax.set_title(example)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    _worker(sys.argv[1])
