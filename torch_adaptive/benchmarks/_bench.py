"""Benchmarks of the Speed issue, measured side by side in one run: ``torch-adaptive bench``.

Writes into the output folder:

* ``benchmarks.md``: the targets (measured value, target, met/missed and by how much), one
  work-precision study per example (:mod:`torch_adaptive.benchmarks._workprecision`: error of the reported metrics
  against a tight reference vs wall seconds per plant, for the library at B = 1024 and B = 1, scipy's
  ``solve_ivp``-style loop and the numpy implementation; every speed claim is a ratio at equal measured
  error), W2 throughput (B = 1, 64, 1024, 8192), float32, two processes, memory, what bounds the step and
  the explosion of complexity;
* ``benchmarks.csv`` (every measured row, a ``section`` column), ``benchmarks_complexity.csv``;
* ``benchmarks_wp_example1.png``, ``benchmarks_wp_example2.png`` (work-precision, log-log) and
  ``benchmarks.png`` (cost per plant-step against B; complexity).

Workload W2: Example 2, ``proposed``, RK4, dt = 2e-3 min, T = 40, float64 unless stated; the plants are
the work-precision population (plant 0 nominal). Every timed call runs in a fresh process with one
intra-op thread unless a row says otherwise; whole-process rows time the process from start to exit.
"""

from __future__ import annotations

import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..base._grid import is_multiple
from ..design._files import write_text_atomic
from . import _workprecision as wp

W2_DT = 2e-3
W2_T = 40.0
W2_TRANSIENT = 10.0
ACCURACY = 1e-3  # the issue's accuracy: every reported metric of every plant
RECORD_EVERY = 0.05  # the memory row records every 0.05 (the command line's default)
GB = 1024.0  # MB


@dataclass(frozen=True)
class BenchSettings:
    """Sizes of one mode of the benchmark.

    Attributes:
        sweeps: example -> work-precision setup.
        w2_rows: extra W2 rows: (B, T, path); B = 1 and B = 1024 at T = 40 come from the work-precision sweep.
        big_batch, big_t: the B = 8192 row (per-plant cost, peak memory recording every 0.05).
        whole_batch, whole_t: the whole-process W2 targets (every core the library uses).
        parallel_batch, parallel_t: two one-thread processes of B/2 plants each.
        compile_probe: time a cold and a warm compile (empty / reused inductor cache; ~2-3 min, off by default:
            the work-precision rows report every compile, cold on a machine's first run).
        calibrate: the streaming-pass calibration of "What bounds the step".
        complexity_orders, complexity_steps: the explosion-of-complexity study.
        cli_args: extra arguments of the ``torch-adaptive simulate example2`` target (none: the defaults).
        readme: time the README snippet in a fresh process.
        reference_processes: processes the (untimed) reference solutions may use at once.
    """

    sweeps: dict
    w2_rows: tuple = ()
    big_batch: int = 8192
    big_t: float = 1.0
    whole_batch: int = 1024
    whole_t: float = W2_T
    parallel_batch: int = 1024
    parallel_t: float = 4.0
    compile_probe: bool = False
    calibrate: bool = True
    complexity_orders: tuple = (2, 3, 4, 5)
    complexity_steps: int = 10
    cli_args: tuple = ()
    readme: bool = True
    reference_processes: int = 2
    quick: bool = False
    notes: list = field(default_factory=list)


def full_settings() -> BenchSettings:
    """The full benchmark (~30-40 min on 2 cores; the report lists every size)."""
    return BenchSettings(sweeps=wp.full_setups())  # B = 1 and 1024 come from the sweep (a B = 64 row bought nothing)


def quick_settings() -> BenchSettings:
    """CI: the same code path on tiny sizes (short horizons, B = 8, 4 reference plants, 3 dts)."""
    return BenchSettings(sweeps=wp.quick_setups(), w2_rows=(), big_batch=64, big_t=0.1,
                         whole_batch=8, whole_t=0.2, parallel_batch=16, parallel_t=0.1, compile_probe=False,
                         calibrate=False, complexity_orders=(2, 3), complexity_steps=2,
                         cli_args=("--T", "0.2", "--no-figures", "--no-progress"), readme=False,
                         reference_processes=1, quick=True)


def check_out_dir(out_dir: Path | str) -> Path:
    """The output folder, created if needed; a ValueError naming ``--out`` if it is a file or not writable."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".bench_write_check_"):
            pass
    except OSError as err:
        raise ValueError(f"--out {out}: not a writable folder ({err.strerror or err})") from None
    return out


# ------------------------------------------------------------------------------------------------ runs
def _w2_run(batch: int, t_end: float, **extra) -> dict:
    transient = W2_TRANSIENT if t_end > W2_TRANSIENT else 0.0
    run = dict(batch=batch, dt=W2_DT, t_end=t_end, transient=transient, record_every=extra.pop("record_every", 0.2
               if _divides(0.2, t_end) else W2_DT), keep=1)
    run.update(extra)
    return run


def _divides(step: float, value: float) -> bool:
    return is_multiple(value, step)


def _library(runs: list[dict], work: Path, *, threads: int = 1, n_plants: int | None = None, name: str = "w2",
             env: dict | None = None) -> list[wp.RunOutput]:
    n_plants = n_plants or max(r.get("first", 0) + r["batch"] for r in runs)
    return wp.run_job("library", "example2", runs, work, n_plants=n_plants, seed=wp.SEED, population_dt=W2_DT,
                      threads=threads, name=name, env=env)


def _w2_row(kind: str, out: wp.RunOutput, run: dict, **extra) -> dict:
    s = out.scalars
    row = dict(section=kind, example="example2", curve="", method="library RK4", batch=run["batch"], T=run["t_end"],
               dt=run["dt"], steps=s["steps"], rhs_evals=s["rhs_evals"], threads=s.get("threads", 1),
               workers=s.get("workers", 1),
               dtype=s.get("dtype", "float64"), path=s["path"], wall_s=s["wall_s"], compile_s=s.get("compile_s"),
               process_s=out.process_s, peak_rss_mb=s.get("peak_rss_mb"),
               us_per_plant_step=1e6 * s["wall_s"] / (run["batch"] * s["steps"]))
    row["T40_projected_s"] = s["wall_s"] * round(W2_T / W2_DT) / s["steps"]
    row.update(extra)
    return row


def _parallel(batch: int, t_end: float, work: Path, processes: int = 2) -> tuple[float, float]:
    """(slowest integration wall time, whole wall time) of ``processes`` one-thread processes of B/p plants."""
    from concurrent.futures import ThreadPoolExecutor

    share = batch // processes
    runs = [_w2_run(share, t_end, first=i * share) for i in range(processes)]
    started = time.perf_counter()
    with ThreadPoolExecutor(max_workers=processes) as pool:
        outs = list(pool.map(lambda r: _library([r], work, n_plants=batch, name="parallel")[0], runs))
    return max(o.scalars["wall_s"] for o in outs), time.perf_counter() - started


def _timed_process(cmd: list[str], threads: int, cwd: Path | None = None,
                   env: dict | None = None) -> tuple[float, int, str]:
    """(wall seconds, exit status, tail of the output) of one fresh process (``env``: variables added)."""
    started = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**wp.thread_env(threads), **(env or {})},
                          cwd=cwd, check=False)
    return time.perf_counter() - started, proc.returncode, (proc.stdout + proc.stderr)[-1500:]


# whole-process commands as a user types them (label, full arguments, quick arguments); ``{out}`` is a fresh folder
CLI_COMMANDS = (
    ("simulate example2, one plant", ("simulate", "example2", "--no-progress", "--out", "{out}"),
     ("simulate", "example2", "--T", "0.2", "--no-figures", "--no-progress", "--out", "{out}")),
    ("simulate example2 --accuracy 1e-3, one plant",
     ("simulate", "example2", "--accuracy", "1e-3", "--no-figures", "--no-progress", "--out", "{out}"),
     ("simulate", "example2", "--T", "0.4", "--accuracy", "0.5", "--no-figures", "--no-progress", "--out", "{out}")),
    ("simulate example2 --plants 1024 --accuracy 1e-3",
     ("simulate", "example2", "--plants", "1024", "--accuracy", "1e-3", "--no-figures", "--no-progress", "--out",
      "{out}"),
     ("simulate", "example2", "--plants", "8", "--T", "0.4", "--accuracy", "0.5", "--no-figures", "--no-progress",
      "--out", "{out}")),
    ("ablate example2, 2 variants, 32 plants",
     ("ablate", "example2", "--variants", "proposed", "no_dsc", "--plants", "32", "--out", "{out}"),
     ("ablate", "example2", "--variants", "proposed", "no_dsc", "--plants", "4", "--T", "0.2", "--executor",
      "serial", "--accuracy", "0.5", "--out", "{out}")),
)


def cli_rows(work: Path, quick: bool, threads: int) -> tuple[list[dict], list[str]]:
    """Whole-process timings of :data:`CLI_COMMANDS` (subprocesses of ``python -m torch_adaptive``), each run
    with one fresh accuracy-probe cache: ``first`` (an empty probe cache, the compile caches as they are) and,
    for the commands that probe, ``again`` (the probe runs read from the cache).

    Returns:
        (rows of section ``"whole process CLI"``, the tail of each run's output, in the same order).
    """
    rows, tails = [], []
    with tempfile.TemporaryDirectory(prefix="torch_adaptive_cli_cache_") as cache:
        for i, (label, full, short) in enumerate(CLI_COMMANDS):
            for run in ("first", "again") if "--accuracy" in full or full[0] != "simulate" else ("first",):
                out = work / f"cli_{i}_{run}"
                args = [a.format(out=out) for a in (short if quick else full)]
                wall, code, tail = _timed_process([sys.executable, "-m", "torch_adaptive", *args], threads,
                                                  env={"TORCH_ADAPTIVE_CACHE": cache})
                rows.append(dict(section="whole process CLI", example="example2", command=label, run=run,
                                 args=" ".join(args[:-2]), threads=threads, process_s=wall, path=f"exit {code}",
                                 error=tail[-300:] if code else ""))
                tails.append(tail)
    return rows, tails


def readme_snippet(readme: Path) -> str | None:
    """The first ```python block of the README (None if there is none)."""
    if not readme.exists():
        return None
    match = re.search(r"```python\n(.*?)```", readme.read_text(), flags=re.S)
    return match.group(1) if match else None


def reproduce_timing(out_dir: Path) -> dict | None:
    """The wall time of the last ``torch-adaptive reproduce`` into ``out_dir``, from a file it wrote.

    Looks for ``reproduce_timing.json`` (keys ``wall_s``, ``quick``), else the line "Generated by
    `torch-adaptive reproduce` (full|quick; ...) in N min" of the index ``README.md``.
    """
    import json

    timing = out_dir / "reproduce_timing.json"
    if timing.exists():
        try:
            data = json.loads(timing.read_text())
            return dict(wall_s=float(data["wall_s"]), quick=bool(data.get("quick", False)), source=timing.name)
        except (ValueError, KeyError, TypeError):
            pass
    index = out_dir / "README.md"
    if index.exists():
        match = re.search(r"Generated by `torch-adaptive reproduce` \((full|quick)[^)]*\) in ([\d.]+) min",
                          index.read_text())
        if match:
            return dict(wall_s=60 * float(match.group(2)), quick=match.group(1) == "quick", source=index.name)
    return None


_CALIBRATE = r"""
import json, time, torch
torch.set_num_threads(1)
n, b = 316, 1024
x, y = torch.rand(n, b, dtype=torch.float64), torch.rand(n, b, dtype=torch.float64)
axpy = torch.compile(lambda a, c: a * 1.0001 + c * 0.5)
expo = torch.compile(lambda a: torch.exp(-a * a))
out = {}
for name, fn, args in (("axpy", axpy, (x, y)), ("exp", expo, (x,))):
    fn(*args); fn(*args)
    started = time.perf_counter()
    for _ in range(200):
        fn(*args)
    out[name + "_s"] = (time.perf_counter() - started) / 200
print("RESULT " + json.dumps(out))
"""


def _calibrate() -> dict:
    """Time of one compiled pass over a (316, 1024) float64 array: axpy (3 arrays moved) and exp."""
    import json

    proc = subprocess.run([sys.executable, "-c", _CALIBRATE], capture_output=True, text=True, check=False,
                          env=wp.thread_env(1))
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"calibration failed:\n{proc.stderr[-2000:]}")


def _work_model() -> dict:
    """Per plant-step work of W2, counted from the state layout (an estimate, documented in the report).

    Per evaluation and per adaptive weight: ~2 flops for the basis (separable product), 2 for W^T S and
    4 for the law gamma z S - sigma (W - W0); 4 evaluations a step; the RK4 (3/8) combinations cost
    ~15 flops per state entry a step. Exponentials: 4 per axis and network input, per evaluation.
    """
    from ..design._examples import build_example

    loop = build_example("example2", "proposed", 1)
    layout = dict(loop.state_layout())
    weights = sum(size for name, size in layout.items() if name.startswith("w_"))
    states = loop.state_size
    flops = 4 * 8 * weights + 15 * states
    exps = 4 * 4 * (4 + 2 + 1)  # W_S (4 axes), the shared S (2 axes), S_s1 (1 axis); 4 evaluations
    return {"states": states, "weights": weights, "flops": flops, "exps": exps, "bytes_state": 8 * states}


def _complexity(orders, variants, batch: int, steps: int) -> list[dict]:
    """Eager cost per step of ``variants`` on the order-n benchmark family (the explosion of complexity)."""
    import torch

    from ..design._examples import build_example, get_example
    from ..sim._simulate import simulate

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        for n in orders:
            spec = get_example(f"chain{n}")
            for variant in variants:
                system = build_example(spec, variant, batch)
                simulate(system, spec.dt, spec.dt, path="fused", record_every=None, commit=False)  # warm-up
                started = time.perf_counter()
                simulate(system, steps * spec.dt, spec.dt, path="fused", record_every=None, commit=False)
                wall = time.perf_counter() - started
                rows.append({"order": n, "variant": variant, "ms_per_step": 1e3 * wall / steps, "batch": batch,
                             "states_per_plant": system.state_size})
    finally:
        torch.set_num_threads(threads)
    return rows


# ------------------------------------------------------------------------------------------------ the run
def run_benchmarks(out_dir: Path | str, *, quick: bool = False, progress: bool = True,
                   reproduce_started: float | None = None) -> Path:
    """Run every benchmark and write ``benchmarks.md``, ``benchmarks.csv`` and the figures.

    Full mode: both examples' work-precision studies (sizes in
    :func:`torch_adaptive.benchmarks._workprecision.full_setups`),
    W2 at B = 1, 64, 1024 over T = 40 and B = 8192 over T = 1, the whole-process targets, about 30-40
    minutes on 2 cores. ``quick`` (CI, under 2 minutes): the same code path on tiny sizes.
    ``reproduce_started``: the ``time.perf_counter()`` at which a ``torch-adaptive reproduce`` calling this
    began; its row then reports that run (everything up to this report, the benchmarks included).

    Raises:
        ValueError: ``--out`` is a file or not writable (before any work).
    """
    import pandas as pd
    from tqdm.auto import tqdm

    out_dir = check_out_dir(out_dir)
    settings = quick_settings() if quick else full_settings()
    for setup in settings.sweeps.values():
        setup.check()
    cores = os.cpu_count() or 1
    started_all = time.perf_counter()
    rows: list[dict] = []
    info: dict = dict(quick=quick, cores=cores, load_start=os.getloadavg()[0])
    studies: dict[str, wp.WorkPrecision] = {}
    with tempfile.TemporaryDirectory(prefix="torch_adaptive_bench_") as tmp:
        work = Path(tmp)
        # 1. the references (untimed: their plants split over the cores), then every timed curve, one at a time
        refs = wp.compute_references(settings.sweeps, work / "ref", processes=settings.reference_processes)
        for example, setup in settings.sweeps.items():
            studies[example] = wp.measure_example(setup, work / example, progress=progress,
                                                  reference=refs[example])
        bar = tqdm(total=8, desc="bench: throughput and targets", disable=not progress)
        # 2. W2 throughput rows (B = 1 and B = 1024 at T = 40 are the work-precision points at dt = 2e-3)
        ex2 = studies.get("example2")
        if ex2 is not None:
            for _, r in ex2.frame[(ex2.frame.dt.round(12) == W2_DT) & ex2.frame.curve.str.startswith("library")
                                  ].iterrows():
                rows.append(dict(r.to_dict(), section="W2", workers=1, us_per_plant_step=1e6 * r["wall_s"] / (
                    r["batch"] * r["steps"]), T40_projected_s=r["wall_s"] * round(W2_T / W2_DT) / r["steps"]))
        for batch, t_end, path in settings.w2_rows:
            run = _w2_run(batch, t_end, path=path)
            rows.append(_w2_row("W2", _library([run], work)[0], run))
        bar.update()
        # 3. per-plant cost and peak memory at B = big, recording every 0.05
        run = _w2_run(settings.big_batch, settings.big_t, record_every=RECORD_EVERY)
        big = _library([run], work)[0]
        n_rec_full = round(W2_T / RECORD_EVERY) + 1
        projected = big.scalars["peak_rss_mb"] + (n_rec_full - big.scalars["n_rec"]) * big.scalars["record_bytes"] \
            / 2**20
        rows.append(_w2_row("W2", big, run, memory_T40_projected_mb=projected))
        info["memory"] = dict(batch=settings.big_batch, T=settings.big_t, peak_rss_mb=big.scalars["peak_rss_mb"],
                              record_mb_per_sample=big.scalars["record_bytes"] / 2**20, projected_mb=projected,
                              n_rec=big.scalars["n_rec"], n_rec_full=n_rec_full)
        bar.update()
        # 4. whole-process W2 with the library's defaults (its own threads and process split, every core),
        #    float64 and float32; warm compile cache: the same process once before, untimed
        whole = {}
        for dtype in ("float64", "float32"):
            run = _w2_run(settings.whole_batch, settings.whole_t, dtype=dtype, warmup="none", library_defaults=True)
            if not settings.quick:  # quick mode runs eager: nothing to warm
                # the compiled step does not depend on T (dt, t_0 and the windows are run-time tensors), so
                # 20 steps warm the on-disk compile cache as well as the whole run would
                _library([dict(run, t_end=20 * W2_DT, transient=0.0, record_every=W2_DT)], work, threads=cores,
                         name="warm")
            out = _library([run], work, threads=cores, name="whole")[0]
            whole[dtype] = out
            rows.append(_w2_row("whole process", out, run))
            bar.update()
        y64, y32 = whole["float64"].arrays["y"][:, 0], whole["float32"].arrays["y"][:, 0]
        info["f32_max_dev_y"] = float(abs(y64 - y32).max())
        # 5. two one-thread processes of B/2 plants each
        slowest, par_wall = _parallel(settings.parallel_batch, settings.parallel_t, work)
        steps = round(settings.parallel_t / W2_DT)
        rows.append(dict(section="2 processes", example="example2", method="library RK4",
                         batch=settings.parallel_batch, T=settings.parallel_t, dt=W2_DT, steps=steps, threads=1,
                         dtype="float64", wall_s=slowest, process_s=par_wall,
                         us_per_plant_step=1e6 * slowest / (settings.parallel_batch * steps)))
        bar.update()
        # 6. compile, cold and warm (an empty inductor cache, then the same cache in a new process)
        if settings.compile_probe:
            with tempfile.TemporaryDirectory() as cache:
                env = {"TORCHINDUCTOR_CACHE_DIR": cache}
                for label in ("cold", "warm"):
                    out = _library([_w2_run(8, 2 * W2_DT, warmup="compiled")], work, name="compile", env=env)[0]
                    info[f"{label}_compile_s"] = out.scalars["compile_s"]
                    rows.append(dict(section="compile", example="example2", batch=8, dt=W2_DT, threads=1,
                                     path=label, compile_s=out.scalars["compile_s"], process_s=out.process_s))
        bar.update()
        # 7. the command line and the README snippet, whole processes as a user runs them
        # one-plant simulate (the target row), the 1024-plant accuracy run and a 2-variant ablate, each twice
        cli_table, tails = cli_rows(work, settings.quick, cores)
        rows += cli_table
        first = cli_table[0]  # simulate example2, one plant, an empty probe cache (it has no probe)
        match = re.search(r"steps\) in ([\d.]+) s", tails[0])  # the command prints its integration time
        info["cli"] = dict(wall_s=first["process_s"], code=int(first["path"].split()[-1]), tail=tails[0],
                           args=" ".join(settings.cli_args), integration_s=float(match.group(1)) if match else math.nan)
        snippet = readme_snippet(wp.REPO_ROOT / "README.md") if settings.readme else None
        if snippet is not None:
            wall, code, tail = _timed_process([sys.executable, "-c", snippet], cores, cwd=work)
            info["readme"] = dict(wall_s=wall, code=code, tail=tail)
            rows.append(dict(section="README snippet", example="example2", threads=cores, process_s=wall,
                             path=f"exit {code}"))
        bar.update()
        # 8. complexity and calibration
        complexity = _complexity(settings.complexity_orders, ("proposed", "no_dsc"), 64, settings.complexity_steps)
        info["calibration"] = _calibrate() if settings.calibrate else None
        info["work"] = _work_model()
        bar.update()
        bar.close()
    info["bench_wall_s"] = time.perf_counter() - started_all
    info["load_end"] = os.getloadavg()[0]
    if reproduce_started is not None:
        info["reproduce"] = dict(wall_s=time.perf_counter() - reproduce_started, quick=quick, source="this run",
                                 bench_s=info["bench_wall_s"])
    else:
        info["reproduce"] = reproduce_timing(out_dir)
    throughput = pd.DataFrame(rows)
    targets = _targets(studies, throughput, info, settings)
    frames = [s.frame for s in studies.values()] + [throughput, pd.DataFrame(
        [dict(section="target", **{k: v for k, v in t.items() if k != "note"}) for t in targets])]
    write_text_atomic(out_dir / "benchmarks.csv", pd.concat(frames, ignore_index=True).to_csv(index=False))
    cx = pd.DataFrame(complexity)
    write_text_atomic(out_dir / "benchmarks_complexity.csv", cx.to_csv(index=False))
    figures = {}
    for example, study in studies.items():
        marks = (ACCURACY, wp.common_error(study.curves()))
        figures[example] = wp.plot_work_precision(study, out_dir / f"benchmarks_wp_{example}.png", marks).name
    _plot(throughput, cx, out_dir / "benchmarks.png")
    text = _markdown(studies, throughput, cx, targets, info, settings, figures)
    write_text_atomic(out_dir / "benchmarks.md", text)
    return out_dir / "benchmarks.md"


# ------------------------------------------------------------------------------------------------ targets
def _judge(value: float, qualifier: str, goal: float, sense: str) -> str:
    """Met/missed and by how much; ``sense`` "max" (value <= goal) or "min" (value >= goal).

    ``qualifier`` says what ``value`` is: "=", "<=" (an upper bound), ">=" / ">" (a lower bound).
    """
    if value is None or not math.isfinite(value) or qualifier in ("n/a", "none"):
        return "not measured"
    low = qualifier in (">=", ">")  # the true value is at least `value`
    high = qualifier == "<="  # the true value is at most `value`
    if sense == "max":
        if value <= goal and not low:
            return f"met ({goal / value:.2g}x below the target)" if value > 0 else "met"
        if value > goal and not high:
            return f"missed by {value / goal:.2g}x"
    else:
        if value >= goal and not high:
            return f"met ({value / goal:.2g}x the target)"
        if value < goal and not low:
            return f"missed by {goal / value:.2g}x" if value > 0 else "missed"
    return "undetermined (only a bound was measured)"


def _ratio_text(ratio: float, kind: str, suffix: str = "") -> str:
    if kind == "n/a" or not math.isfinite(ratio):
        return "no claim (the faster curve does not reach this error, or both only bound it)"
    return f"{_q(kind)}{ratio:.3g}x{suffix}"


def _q(qualifier: str) -> str:
    return {"=": "", "<=": "<= ", ">=": ">= ", ">": "> "}.get(qualifier, "")


REPRODUCE_MIN = 12.0  # issue 16: the full reproduce, benchmarks included
STUDIES_MIN = 4.0  # issue 16: its studies (here: everything but the benchmarks)


def _targets(studies: dict, throughput, info: dict, settings: BenchSettings) -> list[dict]:
    """One row per target of the Speed issue: measured, target, verdict."""
    out = []

    def add(name, measured, goal_text, verdict, value=math.nan, note=""):
        out.append(dict(target=name, measured=measured, goal=goal_text, verdict=verdict, value=value, note=note))

    def sel(section, **match):
        frame = throughput[throughput.section == section] if len(throughput) else throughput
        for key, value in match.items():
            frame = frame[frame[key] == value]
        return frame.iloc[0] if len(frame) else None

    quick = settings.quick
    for dtype, goal in (("float64", 30.0), ("float32", 15.0)):
        r = sel("whole process", dtype=dtype)
        if r is not None:
            add(f"W2 ({int(r['batch'])} plants, T = {r['T']:g}, dt = 2e-3) {dtype}, whole process, library "
                f"defaults ({int(r['workers'])} process(es) x {int(r['threads'])} thread(s) on {info['cores']} "
                "cores), warm compile cache", f"{r['process_s']:.1f} s "
                f"(integration {r['wall_s']:.1f} s, path {r['path']})", f"<= {goal:g} s",
                _judge(r["process_s"], "=", goal, "max"), r["process_s"])
    ex2 = studies.get("example2")
    if ex2 is not None:
        curves = ex2.curves()
        big = f"library B={ex2.setup.batch}"
        scipy = [c for c in curves if c.startswith("scipy")]
        numpy_curve = next((c for c in curves if c.startswith("numpy")), None)
        if big in curves:
            t, q = wp.time_at_error(*curves[big], ACCURACY)
            total = t * ex2.setup.batch
            add(f"W2 at accuracy {ACCURACY:g} on every metric of every plant, {ex2.setup.batch} plants "
                "(one thread, compilation apart)", f"{_q(q)}{total:.2f} s" if q not in (">", "none") else
                f"not reached (smallest error {min(curves[big][0]):.1e})", "<= 5 s",
                _judge(total, q, 5.0, "max") if q != ">" else "missed (accuracy not reached)", total)
            lib = (t, q)
            best = None
            for c in scipy:
                ratio, kind = wp.speedup_at_error(lib, wp.time_at_error(*curves[c], ACCURACY))
                if best is None or (math.isfinite(ratio) and (not math.isfinite(best[0]) or ratio < best[0])):
                    best = (ratio, kind, c)
            if best is not None:
                ratio, kind, c = best
                add(f"W2: library B = {ex2.setup.batch} vs the solve_ivp loop (faster of {', '.join(scipy)}: {c}) "
                    f"at equal measured error {ACCURACY:g}", _ratio_text(ratio, kind), ">= 30x",
                    _judge(ratio, kind, 30.0, "min"), ratio)
            else:
                add("W2: library vs the solve_ivp loop at equal measured error", "scipy curve not run", ">= 30x",
                    "not measured")
            if numpy_curve:
                ratio, kind = wp.speedup_at_error(lib, wp.time_at_error(*curves[numpy_curve], ACCURACY))
                add(f"W2: library B = {ex2.setup.batch} vs the numpy implementation ({numpy_curve}) at equal "
                    f"measured error {ACCURACY:g}", _ratio_text(ratio, kind), ">= 10x",
                    _judge(ratio, kind, 10.0, "min"), ratio)
            else:
                add("W2: library vs the numpy implementation at equal measured error", "numpy curve not run",
                    ">= 10x", "not measured")
    cli = info.get("cli")
    if cli:  # issue 16: the spec's step (the example's dt = 2e-3, 20,000 steps) <= 8 s
        add("`torch-adaptive simulate example2`, one plant, "
            + (f"quick arguments `{cli['args']}`" if cli["args"] else "defaults (the example's dt = 2e-3, 20,000 "
               "steps)") + ", whole process",
            f"{cli['wall_s']:.1f} s (exit {cli['code']}; integration {_fmt(cli['integration_s'], '.1f')} s, the "
            "rest start-up, compile and files)", "<= 8 s",
            _judge(cli["wall_s"], "=", 8.0, "max") if cli["code"] == 0 else "failed", cli["wall_s"])
    out += _cli_targets(throughput)
    if ex2 is not None:
        curves = ex2.curves()
        scipy = [c for c in curves if c.startswith("scipy")]
        if "library B=1" in curves and scipy:
            one = wp.time_at_error(*curves["library B=1"], ACCURACY)
            best = None
            for c in scipy:
                ratio, kind = wp.speedup_at_error(one, wp.time_at_error(*curves[c], ACCURACY))
                if best is None or (math.isfinite(ratio) and (not math.isfinite(best[0]) or ratio < best[0])):
                    best = (ratio, kind, c)
            ratio, kind, c = best
            lib1 = ex2.frame[ex2.frame.curve == "library B=1"]
            reach = lib1[lib1["err"] <= ACCURACY]
            where = ""
            if len(reach):
                p = reach.loc[reach["s_per_plant"].idxmin()]
                where = f"; the cheapest B = 1 point within {ACCURACY:g}: dt {p['dt']:g}, {p['path']}, " \
                        f"{p['s_per_plant']:.3g} s"
            add(f"one plant (library B = 1) at accuracy {ACCURACY:g}: no slower than one solve_ivp call ({c}) at "
                "equal measured error", _ratio_text(ratio, kind, f" the speed of {c}") + where, ">= 1x",
                _judge(ratio, kind, 1.0, "min"), ratio)
    readme = info.get("readme")
    if readme:
        add("README snippet, fresh process", f"{readme['wall_s']:.1f} s (exit {readme['code']})", "<= 60 s",
            _judge(readme["wall_s"], "=", 60.0, "max") if readme["code"] == 0 else "failed", readme["wall_s"])
    else:
        add("README snippet, fresh process", "not measured in this run" + (" (quick mode)" if quick else ""),
            "<= 60 s", "not measured")
    w2 = throughput[(throughput.section == "W2")] if len(throughput) else throughput
    base = w2[(w2["batch"] == 1024) & (w2["T"] == W2_T)]
    big = w2[w2.batch == settings.big_batch]
    if len(base) and len(big) and settings.big_batch != 1024:
        r = big.iloc[0]["us_per_plant_step"] / base.iloc[0]["us_per_plant_step"]
        add(f"per-plant cost B = {settings.big_batch} / B = 1024 (one thread)", f"{r:.2f}", "<= 1.3",
            _judge(r, "=", 1.3, "max"), r)
    else:
        add("per-plant cost B = 8192 / B = 1024", "not measured in this run" + (" (quick mode)" if quick else ""),
            "<= 1.3", "not measured")
    mem = info.get("memory")
    if mem:
        add(f"peak RSS at B = {mem['batch']} with recording every {RECORD_EVERY:g} (T = {W2_T:g}, projected from "
            f"T = {mem['T']:g})", f"{mem['projected_mb'] / GB:.2f} GB (measured {mem['peak_rss_mb'] / GB:.2f} GB at "
            f"T = {mem['T']:g})", "<= 2 GB", _judge(mem["projected_mb"] / GB, "=", 2.0, "max"),
            mem["projected_mb"] / GB)
    rep = info.get("reproduce")
    if rep and not rep["quick"]:  # issue 16: <= 12 min with the benchmarks, the rest (probes, studies) <= 4 min
        minutes = rep["wall_s"] / 60
        origin = (f"this run, the benchmarks' {rep['bench_s'] / 60:.1f} min included" if rep["source"] == "this run"
                  else f"previous run, from {rep['source']}")
        add("full `torch-adaptive reproduce`", f"{minutes:.1f} min ({origin})",
            f"<= {REPRODUCE_MIN:g} min", _judge(minutes, "=", REPRODUCE_MIN, "max"), minutes)
        if rep["source"] == "this run":
            rest = (rep["wall_s"] - rep["bench_s"]) / 60
            add("full `torch-adaptive reproduce` without its benchmarks (step choice, examples, studies)",
                f"{rest:.1f} min (this run)", f"<= {STUDIES_MIN:g} min", _judge(rest, "=", STUDIES_MIN, "max"), rest)
    else:
        add("full `torch-adaptive reproduce`", "not measured in this run" + (
            f" (the last timing, from {rep['source']}, is a quick run)" if rep else ""), f"<= {REPRODUCE_MIN:g} min",
            "not measured")
    return out


def _cli_targets(throughput) -> list[dict]:
    """The whole-process targets of issue 16 read from the ``whole process CLI`` rows (:func:`cli_rows`).

    * one plant at accuracy 1e-3 (``again``: the probe read from its cache): <= 3 s, the answer the issue allows
      as the default;
    * 1024 plants at accuracy 1e-3 (``again``): <= 5 s, probe included;
    * the accuracy probe's share of a study's wall time (the two-variant ``ablate``): 1 - again / first, the
      share of the ``first`` run that its cached repetition saves, <= 10 %.
    """
    out = []
    rows = throughput[throughput.section == "whole process CLI"] if len(throughput) else throughput

    def run(label: str, which: str):
        match = rows[(rows.command == label) & (rows.run == which)] if len(rows) else rows
        return match.iloc[0] if len(match) else None

    one_plant, many_plants, study = (command[0] for command in CLI_COMMANDS[1:4])  # their labels
    for label, goal, what in ((one_plant, 3.0, "one plant"), (many_plants, 5.0, "1024 plants")):
        again, first = run(label, "again"), run(label, "first")
        if again is None:
            continue
        ok = again["path"] == "exit 0"
        out.append(dict(target=f"`torch-adaptive {again['args']}` ({what}), whole process, probe cached",
                        measured=f"{again['process_s']:.1f} s ({again['path']}; first run, probe simulated: "
                                 f"{first['process_s']:.1f} s)", goal=f"<= {goal:g} s",
                        verdict=_judge(again["process_s"], "=", goal, "max") if ok else "failed",
                        value=again["process_s"], note=""))
    again, first = run(study, "again"), run(study, "first")
    if again is not None and first is not None and first["process_s"] > 0:
        share = max(0.0, 1.0 - again["process_s"] / first["process_s"])
        out.append(dict(target="accuracy probe's share of a study's wall time (`ablate example2`, 2 variants, 32 "
                               "plants): 1 - (probe cached) / (probe simulated)",
                        measured=f"{100 * share:.0f} % ({first['process_s']:.1f} s simulated, {again['process_s']:.1f}"
                                 f" s cached)", goal="<= 10 %", verdict=_judge(share, "=", 0.10, "max"),
                        value=share, note=""))
    return out


# ------------------------------------------------------------------------------------------------ report
def _plot(frame, cx, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    w2 = frame[(frame.section == "W2")] if len(frame) else frame
    for path_name, group in w2.groupby("path"):
        group = group.sort_values("batch")
        ax1.loglog(group["batch"], group["us_per_plant_step"], "o-", label=path_name)
    ax1.axhline(1.5, color="k", ls=":", label="30 s target (1.5 us)")
    ax1.set_xlabel("plants B")
    ax1.set_ylabel("us per plant-step (one thread)")
    ax1.set_title("W2: cost per plant-step")
    ax1.legend()
    for variant, group in cx.groupby("variant"):
        ax2.semilogy(group["order"], group["ms_per_step"], "o-", label=variant)
    ax2.set_xlabel("order n")
    ax2.set_ylabel("ms per step (B = 64, eager)")
    ax2.set_title("explosion of complexity")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fmt(value, spec: str = ".3g") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


def _wp_table(study: wp.WorkPrecision) -> list[str]:
    lines = ["| curve | dt / rtol | B | steps | RHS evals / plant | threads | path | s / plant | compile s | "
             "error | worst | " + " | ".join(f"err {k}" for k in wp.ERROR_KEYS) + " | status mismatches |",
             "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---|" + "---:|" * len(wp.ERROR_KEYS) + "---:|"]
    for _, r in study.frame.iterrows():
        setting = f"rtol {r['rtol']:.0e}" if math.isfinite(r["rtol"]) else f"dt {r['dt']:g}"
        errs = {k: r[f"err_{k}"] for k in wp.ERROR_KEYS}
        finite = {k: v for k, v in errs.items() if math.isfinite(v)}
        worst = max(finite, key=finite.get) if finite else "-"
        lines.append(f"| {r['curve']} | {setting} | {int(r['batch'])} | {_fmt(r['steps'], '.0f')} | "
                     f"{_fmt(r['rhs_evals'], '.0f')} | {int(r['threads'])} | {r['path']} | {_fmt(r['s_per_plant'])} | "
                     f"{_fmt(r['compile_s'], '.1f')} | {_fmt(r['err'], '.2e')} | {worst} | "
                     + " | ".join(_fmt(v, ".1e") for v in errs.values()) + f" | {int(r['n_status_mismatch'])} |")
    return lines


def _claim_line(c: dict) -> str:
    """One speed claim: "N x at equal measured error E"."""
    if c["ratio_q"] == "n/a":
        why = ("the faster curve does not reach it" if c["fast_q"] in (">", "none") else
               "both curves' cheapest points already reach it")
        return f"- {c['fast']} vs {c['slow']}: no claim at error {c['error']:.1e} ({why})."
    return (f"- {c['fast']}: **{_q(c['ratio_q'])}{c['ratio']:.3g}x** {c['slow']} at equal measured error "
            f"{c['error']:.1e} ({_q(c['fast_q'])}{c['fast_s']:.3g} s vs {_q(c['slow_q'])}{c['slow_s']:.3g} s per "
            "plant).")


def _wp_section(study: wp.WorkPrecision, figure: str) -> list[str]:
    s, ref = study.setup, study.reference
    curves = study.curves()
    e_common = wp.common_error(curves)
    lines = [f"## Work-precision: {s.example}", "",
             f"Horizon T = {s.t_end:g}, T_tr = {s.transient:g}, recording every {s.record_every:g} (the y error's "
             f"grid).{' ' + s.note if s.note else ''} Reference: the library's RK4 (3/8 rule) at "
             f"dt_ref = {s.dt_ref:g} = (finest dt)/10, on "
             f"{s.n_ref} plants: plant 0 nominal, plants 1..{s.n_ref - 1} from "
             f"`sample_population('{s.example}', N, seed={s.seed}, dt={s.population_dt:g})` (per-plant draws, so "
             f"they are the first {s.n_ref} plants of every batch below); {ref['steps']} steps, "
             f"{ref['wall_s']:.0f} s of integration over {ref.get('parts', 1)} process(es), {ref['diverged']} of "
             "its plants diverged (left out of the error).",
             "",
             f"Error = the largest relative error over those plants of {', '.join(wp.METRICS)} and of "
             f"max_t |y - y*| / max_t |y*|; a relative error is |m - m*| / max(|m*|, {wp.ERROR_FLOOR:g}); plants "
             "whose run diverged where the reference did not, or the reverse, are left out and counted (`status "
             "mismatches`). Seconds per plant: the whole "
             "horizon, one timed call in a fresh process with one intra-op thread, compilation excluded (the "
             "`compile s` column: a 2-step warm-up on the compiled path when `path=\"auto\"` compiles); batched "
             "curves divide the call by B, scipy is the mean over the plants.",
             "",
             f"Curves: the library (`simulate(..., path=\"auto\")`) at B = {s.batch} and B = 1 over dt = "
             f"{', '.join(f'{d:g}' for d in sorted(s.dts))}; `baseline_scipy.solve_plant` (RK45, DOP853; atol = "
             f"rtol/100) one plant at a time over rtol = {', '.join(f'{r:.0e}' for r in sorted(s.rtols))} on the "
             f"{s.n_ref} plants; the numpy implementation (`tests/reference/spec_reference.py`, "
             f"`simulate_reference_batch`) at B = {s.batch} over the same dts. The B = 1 points carry the error "
             f"of the B = {s.batch} run at the same dt (the arithmetic per plant is the same: "
             "`batch_consistency` in the CSV is plant 0's difference between the two runs). "
             f"Points of the B = 1, scipy and numpy curves projected to take over {s.budget_s:.0f} s a call are "
             "skipped (listed below)"
             + ("; quick mode runs each curve in one process." if s.per_curve_process else "."),
             "", f"![work-precision {s.example}]({figure})", ""]
    lines += _wp_table(study) + [""]
    lines += ["Speed at equal measured error (each curve's lower envelope interpolated in log-log; \"<=\" / \">=\": "
              "the cheapest point of a curve already reaches the error, or the most expensive one does not):", ""]
    fast_curves = [c for c in curves if c.startswith("library")]
    for error in (ACCURACY, e_common):
        if not math.isfinite(error):
            continue
        for fast in fast_curves:
            lines += [_claim_line(c) for c in wp.claims_at_error(study, error, fast)
                      if not c["slow"].startswith("library")]
    lines += ["", f"E = {ACCURACY:g} is the issue's accuracy; E = {_fmt(e_common, '.1e')} is the smallest error "
              "every curve reaches.", ""]
    lines += [wp.convergence_text(study), ""]
    note = wp.path_note(study)
    if note:
        lines += [note, ""]
    plateaus = _scipy_plateaus(study) if wp.converges(study) else []  # chaotic: no floor to speak of
    if plateaus:
        lines += ["The scipy curves solve the continuous delay problem (spec §1), not the library's fixed-step "
                  "scheme (spec §7): " + "; ".join(plateaus) + ". Below that level the error measures the distance "
                  "between the two problems' solutions (and the reference's own error), not scipy's.", ""]
    if study.skipped:
        lines += ["Skipped:", ""] + [f"- {m}" for m in study.skipped] + [""]
    return lines


def _scipy_plateaus(study: wp.WorkPrecision) -> list[str]:
    """Scipy curves whose error stops falling: the two tightest tolerances (>= 10x apart) within 3x in error."""
    out = []
    for label, group in study.frame[study.frame.curve.str.startswith("scipy")].groupby("curve"):
        group = group[group["err"].map(math.isfinite)].sort_values("rtol")
        if len(group) < 2:
            continue
        tight, next_ = group.iloc[0], group.iloc[1]
        if next_["rtol"] >= 10 * tight["rtol"] and next_["err"] < 3 * tight["err"]:
            out.append(f"{label}'s error stops falling near {tight['err']:.1e} (rtol {next_['rtol']:.0e} -> "
                       f"{tight['rtol']:.0e}: {next_['err']:.1e} -> {tight['err']:.1e})")
    return out


def _bounds_section(frame, info: dict) -> list[str]:
    """What bounds the step: passes over the state, bytes moved, flops per second (measured + modelled)."""
    sel = frame[(frame.section == "W2") & (frame.path == "compiled")].sort_values("batch")
    cal = info.get("calibration")
    if not len(sel) or not cal:
        return []
    best = sel.iloc[-1]
    work = info["work"]
    pass_s = cal["axpy_s"] / (316 * 1024)  # seconds per state entry for one streaming pass (3 arrays)
    step_per_plant = best["us_per_plant_step"] * 1e-6
    passes = step_per_plant / (pass_s * work["states"])
    gflops = work["flops"] / step_per_plant / 1e9
    return ["## What bounds the step", "",
            f"Per plant, W2 has {work['states']} states ({work['bytes_state']} bytes in float64), "
            f"{work['weights']} of them adaptive weights. Counted work per plant-step (model in "
            f"`bench._work_model`): ~{work['flops']:,} flops and ~{work['exps']} exponentials.", "",
            f"Calibration in this run: one compiled streaming pass a*x + b*y over a (316, 1024) float64 array "
            f"takes {cal['axpy_s'] * 1e3:.3f} ms ({3 * 8 * 316 * 1024 / cal['axpy_s'] / 1e9:.1f} GB/s), an "
            f"elementwise exp pass {cal['exp_s'] * 1e3:.3f} ms.", "",
            f"At B = {int(best['batch'])} a W2 plant-step costs {best['us_per_plant_step']:.2f} us = the time of "
            f"~{passes:.0f} such passes over the plant's state, i.e. ~{gflops:.2f} GFLOP/s of useful work: the "
            "step is bound by memory traffic and per-kernel loop overhead, not by arithmetic. A stage fused into "
            "one loop over the plants, with each plant's states kept in registers/L1, would need ~2 passes a step: "
            f"~{2 * pass_s * work['states'] * 1e6:.2f} us per plant-step of memory traffic at the calibrated "
            f"bandwidth, plus ~{work['flops'] / 8e9 * 1e6:.2f} us of arithmetic at 8 GFLOP/s.", ""]


def _markdown(studies, frame, cx, targets, info, settings: BenchSettings, figures: dict) -> str:
    import torch
    import torchdiffeq

    lines = ["# Benchmarks", ""]
    if settings.quick:
        lines += ["**QUICK MODE** (CI: short horizons, B = 8, 4 reference plants, 3 dts): the same code path as the "
                  "full benchmark, not the figures of record.", ""]
    load = (f"1-min load average {info['load_start']:.1f} when the benchmarks started, {info['load_end']:.1f} when "
            f"they ended, their own processes included" if "load_start" in info else "load not recorded")
    lines += [f"Machine: {platform.processor() or platform.machine()}, {info['cores']} cores ({load}), Python "
              f"{platform.python_version()}, torch {torch.__version__}, torchdiffeq "
              f"{torchdiffeq.__version__}, numpy {__import__('numpy').__version__}. dtype float64 unless stated. "
              "Every timed call is a fresh process with one intra-op thread (`torch.set_num_threads(1)`, "
              "`OMP_NUM_THREADS=1`) unless its row says otherwise. This run took "
              f"{info['bench_wall_s'] / 60:.1f} min.", ""]
    lines += ["## Targets", "", "| target | measured | target | verdict |", "|---|---|---|---|"]
    lines += [f"| {t['target']} | {t['measured']} | {t['goal']} | {t['verdict']} |" for t in targets]
    lines += ["", "Speed claims are ratios of two work-precision curves at equal measured error (Example 2, below). "
              "\"undetermined\": only a bound was measured (e.g. the coarsest dt of the sweep already beats the "
              "accuracy).", ""]
    for example, study in studies.items():
        lines += _wp_section(study, figures[example])
    lines += ["## W2 throughput", "",
              "Workload W2: Example 2, `proposed`, RK4 (3/8 rule), dt = 2e-3 min. `T40_projected_s` scales a shorter "
              "run to T = 40 (20,000 steps). `wall_s` is the timed call (compilation apart, `compile_s`), "
              "`process_s` the whole process.", ""]
    cols = ["section", "path", "dtype", "batch", "T", "steps", "threads", "workers", "wall_s", "compile_s", "process_s",
            "us_per_plant_step", "T40_projected_s", "peak_rss_mb"]
    table = frame[frame.section.isin(["W2", "whole process", "2 processes"])]
    if len(table):
        lines += [table.reindex(columns=cols).to_markdown(index=False, floatfmt=".4g"), ""]
    whole = frame[frame.section == "whole process"]
    if len(whole) == 2:
        w64, w32 = (whole[whole.dtype == d].iloc[0] for d in ("float64", "float32"))
        lines += [f"float32 against float64 (B = {int(w64['batch'])}, T = {w64['T']:g}, {int(w64['workers'])} "
                  f"process(es) x {int(w64['threads'])} thread(s), whole process): {w32['process_s']:.1f} s vs "
                  f"{w64['process_s']:.1f} s (integration "
                  f"{w32['wall_s']:.1f} s vs {w64['wall_s']:.1f} s); largest |y_32 - y_64| of plant 0: "
                  f"{info['f32_max_dev_y']:.2e} (float32 is a different error, not a speed claim at equal error).",
                  ""]
    par = frame[frame.section == "2 processes"]
    if len(par):
        p = par.iloc[0]
        lines += [f"Two one-thread processes of {int(p['batch']) // 2} plants each (same arithmetic, so equal error): "
                  f"slowest integration {p['wall_s']:.1f} s for {int(p['batch'])} plants over T = {p['T']:g} "
                  f"({p['us_per_plant_step']:.2f} us per plant-step of the pair).", ""]
    mem = info.get("memory")
    if mem:
        lines += [f"Memory: peak resident set of the B = {mem['batch']} process (recording every {RECORD_EVERY:g}, "
                  f"T = {mem['T']:g}, compile included): {mem['peak_rss_mb']:.0f} MB; the recorded series take "
                  f"{mem['record_mb_per_sample']:.2f} MB a sample, so T = {W2_T:g} ({mem['n_rec_full']} samples) "
                  f"projects to {mem['projected_mb']:.0f} MB.", ""]
    cli_table = frame[frame.section == "whole process CLI"]
    if len(cli_table):
        lines += ["## Whole processes of the command line", "",
                  "`python -m torch_adaptive ...` as a user runs it (fresh processes, every core, the compile caches "
                  "as they are), each twice with one fresh accuracy-probe cache: `first` (the probe simulated), "
                  "`again` (its runs read from the cache).", "",
                  cli_table.reindex(columns=["command", "run", "args", "process_s", "path"]).to_markdown(
                      index=False, floatfmt=".3g"), ""]
    if "cold_compile_s" in info:
        lines += [f"Compile (B = 8, W2 step): cold {info['cold_compile_s']:.1f} s (empty inductor cache), warm "
                  f"{info['warm_compile_s']:.1f} s (same cache, new process).", ""]
    cli = info.get("cli")
    if cli:
        lines += [f"`torch-adaptive simulate example2 {cli['args']}`".replace(" `", "`") +
                  f": {cli['wall_s']:.1f} s whole process, of which {_fmt(cli['integration_s'], '.1f')} s "
                  f"integration (as the command reports it), exit {cli['code']}.", ""]
    lines += _bounds_section(frame, info)
    lines += ["## Explosion of complexity", "",
              "Eager cost per step on the order-n benchmark family (B = 64): `no_dsc` forms each virtual "
              "control's total derivative by nested forward-mode AD (one nesting per step of the recursion), "
              "`proposed` uses the first-order DSC filters.", "",
              cx.pivot(index="order", columns="variant", values="ms_per_step").to_markdown(floatfmt=".3g"), "",
              "![benchmarks](benchmarks.png)", ""]
    return "\n".join(lines)
