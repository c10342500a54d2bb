"""Benchmarks of the Speed issue, measured side by side in one run: ``torch-adaptive bench``.

Workload W2: Example 2, ``proposed``, RK4, dt = 2e-3 min, float64 unless stated. Every timed run
executes in a fresh subprocess with one intra-op thread (``torch.set_num_threads(1)``), so runs do
not share caches, allocator state or threads; the compile cache is the on-disk inductor cache.
Writes ``benchmarks.md``, ``benchmarks.csv`` and ``benchmarks.png`` into the output folder.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

W2_DT = 2e-3
W2_T = 40.0

_RUN = r"""
import json, resource, sys, time, torch
torch.set_num_threads(1)
from torch_adaptive.examples import build_example
from torch_adaptive.simulate import simulate
cfg = json.loads(sys.argv[1])
dtype = getattr(torch, cfg.get("dtype", "float64"))
system = build_example(cfg.get("example", "example2"), cfg.get("variant", "proposed"), cfg["batch"], dtype=dtype)
out = {}
if cfg["path"] == "compiled":  # compile (cold or warm, depending on the cache) on a two-step run
    started = time.perf_counter()
    simulate(system, 2 * cfg["dt"], cfg["dt"], path="compiled", record_every=cfg["dt"], commit=False)
    out["compile_s"] = time.perf_counter() - started
started = time.perf_counter()
result = simulate(system, cfg["T"], cfg["dt"], path=cfg["path"], record_every=cfg.get("record_every", 0.05),
                  commit=False)
out["wall_s"] = time.perf_counter() - started
out["steps"] = result.info["steps"]
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
if cfg.get("save_y"):
    out["y"] = result.series["y"][:, 0].double().tolist()
print("RESULT " + json.dumps(out))
"""


def _run(cfg: dict, env_extra: dict | None = None) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env.update(env_extra or {})
    proc = subprocess.run([sys.executable, "-c", _RUN, json.dumps(cfg)], capture_output=True, text=True, env=env,
                          check=False)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"benchmark run {cfg} failed:\n{proc.stderr[-3000:]}")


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
    proc = subprocess.run([sys.executable, "-c", _CALIBRATE], capture_output=True, text=True, check=False,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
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
    from .examples import build_example

    loop = build_example("example2", "proposed", 1)
    layout = dict(loop.state_layout())
    weights = sum(size for name, size in layout.items() if name.startswith("w_"))
    states = loop.state_size
    flops = 4 * 8 * weights + 15 * states
    exps = 4 * 4 * (4 + 2 + 1)  # W_S (4 axes), the shared S (2 axes), S_s1 (1 axis); 4 evaluations
    return {"states": states, "weights": weights, "flops": flops, "exps": exps, "bytes_state": 8 * states}


def _parallel(cfg: dict, processes: int) -> float:
    """(slowest integration wall time, whole wall time) of ``processes`` simultaneous runs of ``cfg``.

    Each process integrates B / processes plants; starting and compiling are outside the first figure.
    """
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    sub = dict(cfg, batch=cfg["batch"] // processes)
    started = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", _RUN, json.dumps(sub)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(processes)]
    outs = [p.communicate() for p in procs]
    wall = time.perf_counter() - started
    results = [json.loads(line[7:]) for o, _ in outs for line in o.splitlines() if line.startswith("RESULT ")]
    if len(results) != processes:
        raise RuntimeError(f"parallel benchmark failed: {[e[-2000:] for _, e in outs]}")
    return max(r["wall_s"] for r in results), wall


def _complexity(orders, variants, batch: int, steps: int) -> list[dict]:
    """Eager cost per step of ``variants`` on the order-n benchmark family (the explosion of complexity)."""
    import torch

    from .examples import build_example, get_example
    from .simulate import simulate

    torch.set_num_threads(1)
    rows = []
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
    return rows


def run_benchmarks(out_dir: Path | str, *, quick: bool = False, progress: bool = True) -> Path:
    """Run every benchmark and write ``benchmarks.md``, ``benchmarks.csv``, ``benchmarks.png``.

    Full mode: W2 at B = 1, 64, 1024 over the full horizon T = 40 and B = 8192 over T = 2 (stated),
    about 10-15 minutes on 2 cores. ``quick``: short horizons and small B (CI).
    """
    import pandas as pd
    import torch
    from tqdm.auto import tqdm

    from .baseline_scipy import solve_ivp_example2

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if quick:  # CI: eager runs only, plus one cold and one warm compile
        scaling = [(64, 0.2)]
        big_b, big_t, eager_t, par_b, par_t, scipy_t, scipy_n, f32_t = 64, 0.1, 0.1, 64, 0.2, 4.0, 1, 0.2
        orders, cx_steps = (2, 3), 2
    else:
        scaling = [(1, W2_T), (64, W2_T), (1024, W2_T), (8192, 2.0)]
        big_b, big_t, eager_t, par_b, par_t, scipy_t, scipy_n, f32_t = 8192, 2.0, 0.4, 1024, 10.0, W2_T, 4, W2_T
        orders, cx_steps = (2, 3, 4, 5), 10
    rows: list[dict] = []
    tasks = len(scaling) + 8
    bar = tqdm(total=tasks, desc="bench", disable=not progress)

    def w2(batch, t_end, path="compiled", dtype="float64", **extra):
        if quick and path == "compiled":  # CI: only the compile measurement below compiles
            path = "fused"
        cfg = dict(batch=batch, T=t_end, dt=W2_DT, path=path, dtype=dtype, **extra)
        return _run(cfg)

    # cold and warm compile, apart: a fresh inductor cache, then the same cache in a new process
    with tempfile.TemporaryDirectory() as cache:
        env = {"TORCHINDUCTOR_CACHE_DIR": cache}
        compile_b = 8 if quick else 64
        cold = _run(dict(batch=compile_b, T=2 * W2_DT, dt=W2_DT, path="compiled"), env)
        warm = _run(dict(batch=compile_b, T=2 * W2_DT, dt=W2_DT, path="compiled"), env)
    bar.update()
    for batch, t_end in scaling:
        r = w2(batch, t_end)
        rows.append(dict(kind="W2", path="compiled", dtype="float64", batch=batch, T=t_end, steps=r["steps"],
                         wall_s=r["wall_s"], compile_s=r.get("compile_s"), peak_rss_mb=r["peak_rss_mb"]))
        bar.update()
    for path in ("fused", "torchdiffeq"):  # the eager paths, same workload, shorter horizon
        for batch in ((1, 1024) if not quick else (64,)):
            r = w2(batch, eager_t, path=path)
            rows.append(dict(kind="W2", path=path, dtype="float64", batch=batch, T=eager_t, steps=r["steps"],
                             wall_s=r["wall_s"], peak_rss_mb=r["peak_rss_mb"]))
    bar.update()
    # float32 against float64: speed at B = par_b, and the largest deviation of y (B = 1, full horizon)
    for dtype in ("float32", "float64"):
        r = w2(par_b, par_t, dtype=dtype)
        rows.append(dict(kind="dtype", path="compiled", dtype=dtype, batch=par_b, T=par_t, steps=r["steps"],
                         wall_s=r["wall_s"], compile_s=r.get("compile_s")))
    y32 = torch.tensor(w2(64, f32_t, dtype="float32", save_y=True)["y"])  # plant 0 of 64 nominal plants
    y64 = torch.tensor(w2(64, f32_t, dtype="float64", save_y=True)["y"])
    f32_dev = float((y32 - y64).abs().max())
    bar.update()
    # two processes of one thread each, B / 2 plants each
    slowest, par_wall = _parallel(dict(batch=par_b, T=par_t, dt=W2_DT, path="compiled"), 2)
    rows.append(dict(kind="2 processes", path="compiled", dtype="float64", batch=par_b, T=par_t,
                     steps=round(par_t / W2_DT), wall_s=slowest))  # integration only, slowest of the two
    bar.update()
    # peak resident memory at a large batch, recording every 0.05
    r = w2(big_b, big_t, record_every=0.05)
    rows.append(dict(kind="memory", path="compiled", dtype="float64", batch=big_b, T=big_t, steps=r["steps"],
                     wall_s=r["wall_s"], peak_rss_mb=r["peak_rss_mb"]))
    bar.update()
    # the hand-written baseline: scipy solve_ivp (RK45, rtol 1e-6), one plant at a time
    scipy_runs = [solve_ivp_example2(scipy_t, rtol=1e-6) for _ in range(scipy_n)]
    scipy_per_plant = sum(r["wall_s"] for r in scipy_runs) / scipy_n * (W2_T / scipy_t)
    bar.update()
    complexity = _complexity(orders, ("proposed", "no_dsc"), 64, cx_steps)
    calibration = _calibrate()
    bar.update()
    bar.close()
    frame = pd.DataFrame(rows)
    frame["plant_steps_per_s"] = frame["batch"] * frame["steps"] / frame["wall_s"]
    frame["us_per_plant_step"] = 1e6 / frame["plant_steps_per_s"]
    frame["T40_projected_s"] = frame["wall_s"] * (round(W2_T / W2_DT) / frame["steps"])
    frame.to_csv(out_dir / "benchmarks.csv", index=False)
    cx = pd.DataFrame(complexity)
    cx.to_csv(out_dir / "benchmarks_complexity.csv", index=False)
    info = dict(cold_compile_s=cold["compile_s"], warm_compile_s=warm["compile_s"], scipy_per_plant_s=scipy_per_plant,
                scipy_steps=scipy_runs[0]["steps"], scipy_T=scipy_t, f32_max_dev_y=f32_dev, f32_T=f32_t,
                quick=quick, calibration=calibration, work=_work_model())
    _plot(frame, cx, out_dir / "benchmarks.png")
    (out_dir / "benchmarks.md").write_text(_markdown(frame, cx, info))
    return out_dir / "benchmarks.md"


def _plot(frame, cx, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    w2 = frame[(frame.kind == "W2")]
    for path_name, group in w2.groupby("path"):
        ax1.loglog(group["batch"], group["us_per_plant_step"], "o-", label=path_name)
    ax1.axhline(1.5, color="k", ls=":", label="target 1.5 us")
    ax1.set_xlabel("plants B")
    ax1.set_ylabel("us per plant-step")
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


def _bounds_section(frame, info: dict) -> list[str]:
    """What bounds the step: passes over the state, bytes moved, flops per second (measured + modelled)."""
    sel = frame[(frame.kind == "W2") & (frame.path == "compiled")].sort_values("batch")
    if not len(sel):
        return []
    best = sel.iloc[-1] if len(sel) else None
    cal, work = info["calibration"], info["work"]
    pass_s = cal["axpy_s"] / (316 * 1024)  # seconds per state entry for one streaming pass (3 arrays)
    step_per_plant = best["us_per_plant_step"] * 1e-6
    passes = step_per_plant / (pass_s * work["states"])
    gflops = work["flops"] / step_per_plant / 1e9
    lines = ["## What bounds the step", "",
             f"Per plant, W2 has {work['states']} states ({work['bytes_state']} bytes in float64), "
             f"{work['weights']} of them adaptive weights. Counted work per plant-step (model in "
             f"`bench._work_model`): ~{work['flops']:,} flops and ~{work['exps']} exponentials.", "",
             f"Calibration in this run: one compiled streaming pass a*x + b*y over a (316, 1024) float64 array "
             f"takes {cal['axpy_s'] * 1e3:.3f} ms ({3 * 8 * 316 * 1024 / cal['axpy_s'] / 1e9:.1f} GB/s), an "
             f"elementwise exp pass {cal['exp_s'] * 1e3:.3f} ms.", "",
             f"At B = {int(best['batch'])} a W2 plant-step costs {best['us_per_plant_step']:.2f} us = the time of "
             f"~{passes:.0f} such passes over the plant's state, i.e. ~{gflops:.2f} GFLOP/s of useful work: the "
             "step is bound by memory traffic and per-kernel loop overhead (the compiled step is ~90 loop nests, "
             "each streaming (r, B) or (N, B) arrays), not by arithmetic. A stage fused into one loop over the "
             "plants, with each plant's 316 states kept in registers/L1, would need ~2 passes a step (read the "
             "state, write the next): at the calibrated bandwidth that is "
             f"~{2 * pass_s * work['states'] * 1e6:.2f} us per plant-step of memory traffic, plus "
             f"~{work['flops'] / 8e9 * 1e6:.2f} us of arithmetic at 8 GFLOP/s (AVX2 FMA peak on one core is "
             "several times that). The 30 s target (1.5 us) is within reach of such a fused stage; the aim of "
             "10 s (0.49 us per plant-step at B = 1024) needs the arithmetic vectorised near peak as well.", ""]
    return lines


def _markdown(frame, cx, info: dict) -> str:
    import torch
    import torchdiffeq

    def row(kind, path=None, batch=None, dtype=None):
        sel = frame[frame.kind == kind]
        if path is not None:
            sel = sel[sel.path == path]
        if batch is not None:
            sel = sel[sel.batch == batch]
        if dtype is not None:
            sel = sel[sel.dtype == dtype]
        return sel.iloc[0] if len(sel) else None

    lines = ["# Benchmarks", ""]
    lines += [f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
              f"Python {platform.python_version()}, torch {torch.__version__}, torchdiffeq {torchdiffeq.__version__}. "
              "Every timed run is a fresh process with one intra-op thread (torch.set_num_threads(1)); "
              f"{'QUICK MODE (short horizons, small B): not the figures of record.' if info['quick'] else ''}", ""]
    lines += ["Workload W2: Example 2, `proposed`, RK4 (3/8 rule), dt = 2e-3 min, float64 unless stated. "
              "`T40_projected_s` scales a shorter run to the full horizon T = 40 (20,000 steps).", ""]
    cols = ["kind", "path", "dtype", "batch", "T", "steps", "wall_s", "compile_s", "us_per_plant_step",
            "plant_steps_per_s", "T40_projected_s", "peak_rss_mb"]
    lines += [frame[cols].to_markdown(index=False, floatfmt=".4g"), ""]
    lines += [f"Compile: cold {info['cold_compile_s']:.1f} s (empty inductor cache), warm "
              f"{info['warm_compile_s']:.1f} s (same cache, new process); "
              f"{'B = 8; quick mode times the eager fused path elsewhere' if info['quick'] else 'both at B = 64'}.", ""]
    b1024 = row("W2", "compiled", 1024)
    target_lines = []
    if b1024 is not None:
        per_plant = b1024["T40_projected_s"] / 1024
        ratio = info["scipy_per_plant_s"] / per_plant
        t40 = b1024["T40_projected_s"]
        verdict = "met" if t40 <= 30 else f"missed by {t40 / 30:.1f}x"
        target_lines.append(f"- W2 at B = 1024, full horizon, float64: {t40:.1f} s "
                            f"({b1024['us_per_plant_step']:.2f} us per plant-step; target 30 s / 1.5 us: {verdict}).")
        target_lines.append(f"- scipy `solve_ivp` (RK45, rtol 1e-6), one plant at a time: "
                            f"{info['scipy_per_plant_s']:.3f} s per plant for T = 40 ({info['scipy_steps']} adaptive "
                            f"steps over T = {info['scipy_T']:g}); "
                            f"the batched library at B = 1024: {per_plant:.3f} s per plant, ratio {ratio:.2f}x "
                            f"(target >= 15x: {'met' if ratio >= 15 else 'missed'}).")
    b8192 = row("W2", "compiled", 8192)
    if b1024 is not None and b8192 is not None:
        r = b8192["us_per_plant_step"] / b1024["us_per_plant_step"]
        verdict = "met" if r <= 1.3 else "missed"
        target_lines.append(f"- per-plant cost at B = 8192 / B = 1024: {r:.2f} (target <= 1.3: {verdict}).")
    mem = row("memory")
    if mem is not None:
        target_lines.append(f"- peak resident memory at B = {int(mem['batch'])}, T = {mem['T']:g}, recording every "
                            f"0.05: {mem['peak_rss_mb']:.0f} MB (target <= 2 GB at B = 8192).")
    f32, f64 = row("dtype", dtype="float32"), row("dtype", dtype="float64")
    if f32 is not None:
        target_lines.append(f"- float32 vs float64 at B = {int(f32['batch'])}: {f32['us_per_plant_step']:.2f} vs "
                            f"{f64['us_per_plant_step']:.2f} us per plant-step (x{f64['wall_s'] / f32['wall_s']:.2f}); "
                            f"largest |y_32 - y_64| on W2 (T = {info['f32_T']:g}): {info['f32_max_dev_y']:.2e}.")
    par = row("2 processes")
    if par is not None and f64 is not None:
        target_lines.append(f"- two processes of one thread, B/2 plants each: {par['wall_s']:.1f} s against "
                            f"{f64['wall_s']:.1f} s in one process ({f64['wall_s'] / par['wall_s']:.2f}x).")
    lines += ["## Targets", ""] + target_lines + [""]
    lines += _bounds_section(frame, info)
    lines += ["## Explosion of complexity", "",
              "Eager cost per step on the order-n benchmark family (B = 64): `no_dsc` forms each virtual "
              "control's total derivative by nested forward-mode AD (one nesting per step of the recursion), "
              "`proposed` uses the first-order DSC filters.", "",
              cx.pivot(index="order", columns="variant", values="ms_per_step").to_markdown(floatfmt=".3g"), "",
              "![benchmarks](benchmarks.png)", ""]
    return "\n".join(lines)
