"""The chunked sweep (torch_adaptive.studies._sweep): chunking and executor invariance, kill and resume,
failing chunks, diverging plants. Studies are tiny: Example 2, T = 1 min at dt = 1e-2 (100 steps),
Example 1, T = 0.5 s (500 steps)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from torch_adaptive.studies._ablation import collect_ablation, plan_ablation
from torch_adaptive.studies._pipeline import finish_ablation
from torch_adaptive.studies._sweep import (
    ChunkTask,
    SerialExecutor,
    default_run,
    open_executor,
    run_sweep,
    simulate_chunk,
    split_rows,
)

REPO = Path(__file__).resolve().parents[1]
RUN2 = default_run("example2", t_end=1.0)  # 100 steps of 1e-2 min
RUN1 = default_run("example1", t_end=0.5)  # 500 steps of 1e-3 s


def _ablation(out, chunk_size, *, example="example2", variants=("proposed", "multi_nussbaum"), plants=5, seed=7):
    run = RUN2 if example == "example2" else RUN1
    return plan_ablation(example, out, variants=list(variants), n_plants=plants, seed=seed, run=run,
                         chunk_size=chunk_size)


def _frame(plan, executor=None):
    outcome = run_sweep(plan.all_tasks, executor, progress=False)
    assert outcome.ok, outcome.failures
    return collect_ablation(plan, outcome)


def test_split_rows():
    assert split_rows(5, 2) == [(0, 2), (2, 4), (4, 5)]
    assert split_rows(3, 10) == [(0, 3)]
    with pytest.raises(ValueError):
        split_rows(0, 2)


def test_chunk_size_and_executor_invariance(tmp_path):
    """Identical per-plant metrics, bit for bit, whatever the chunk size or executor (Dask included)."""
    pytest.importorskip("dask.distributed")
    reference = _frame(_ablation(tmp_path / "c5", 5))
    assert len(reference) == 10 and reference["plant"].tolist() == [0, 1, 2, 3, 4] * 2
    pd.testing.assert_frame_equal(_frame(_ablation(tmp_path / "c2", 2)), reference, check_exact=True)
    with open_executor("process", 2) as pool:
        pd.testing.assert_frame_equal(_frame(_ablation(tmp_path / "p3", 3), pool), reference, check_exact=True)
    with open_executor("dask", 2) as dask_pool:  # LocalCluster: 2 worker processes, 1 thread each
        assert type(dask_pool).__module__.startswith("distributed")
        pd.testing.assert_frame_equal(_frame(_ablation(tmp_path / "d2", 2), dask_pool), reference,
                                      check_exact=True)


def test_chunking_invariance_example1(tmp_path):
    """Example 1 is chaotic and its population flips control directions: still bit-identical."""
    one = _frame(_ablation(tmp_path / "a", 3, example="example1", variants=("proposed",), plants=3))
    per_plant = _frame(_ablation(tmp_path / "b", 1, example="example1", variants=("proposed",), plants=3))
    pd.testing.assert_frame_equal(per_plant, one, check_exact=True)


KILL_SCRIPT = textwrap.dedent("""
    import sys, time
    import torch
    torch.set_num_threads(1)
    from torch_adaptive.studies._ablation import plan_ablation
    from torch_adaptive.studies._sweep import default_run, run_sweep, simulate_chunk

    out, log = sys.argv[1], sys.argv[2]

    def slow_counting(task):
        time.sleep(0.4)  # leave time to kill the sweep between chunks
        result = simulate_chunk(task)
        with open(log, "a") as stream:
            stream.write(task.chunk_id + "\\n")
        return result

    plan = plan_ablation("example2", out, variants=["proposed"], n_plants=8, seed=11,
                         run=default_run("example2", t_end=1.0), chunk_size=1)
    run_sweep(plan.all_tasks, None, progress=False, compute=slow_counting)
""")


def test_kill_and_resume(tmp_path):
    """SIGKILL after some chunks; the rerun computes each missing chunk once and nothing twice."""
    out, log = tmp_path / "study", tmp_path / "first.log"
    script = tmp_path / "sweep_script.py"
    script.write_text(KILL_SCRIPT)
    plan = plan_ablation("example2", out, variants=["proposed"], n_plants=8, seed=11, run=RUN2, chunk_size=1)
    files = [t.path for t in plan.all_tasks]
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(log)], cwd=REPO)
    try:
        deadline = time.monotonic() + 90
        while sum(p.exists() for p in files) < 2:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no chunk written within 90 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in files if p.exists()}
    assert 2 <= len(done) < len(files), f"{len(done)} chunks were on disk at the kill"
    computed = []

    def counting(task):
        computed.append(task.chunk_id)
        return simulate_chunk(task)

    outcome = run_sweep(plan.all_tasks, None, progress=False, compute=counting)
    assert outcome.ok and outcome.skipped == len(done) and outcome.computed == len(files) - len(done)
    missing = sorted(t.chunk_id for t in plan.all_tasks if t.path not in done)
    assert sorted(computed) == missing  # each missing chunk computed exactly once, no finished one again
    for path, stamp in done.items():  # the finished chunks were not rewritten
        assert (path.stat().st_ino, path.stat().st_mtime_ns) == stamp
    resumed = collect_ablation(plan, outcome)
    fresh_plan = plan_ablation("example2", tmp_path / "fresh", variants=["proposed"], n_plants=8, seed=11,
                               run=RUN2, chunk_size=1)
    pd.testing.assert_frame_equal(resumed, _frame(fresh_plan), check_exact=True)
    again = run_sweep(plan.all_tasks, None, progress=False, compute=counting)
    assert again.computed == 0 and again.skipped == len(files) and len(computed) == len(missing)


def test_the_key_separates_studies(tmp_path):
    first = _ablation(tmp_path, 5, variants=("proposed",), plants=2, seed=1)
    second = _ablation(tmp_path, 5, variants=("proposed",), plants=2, seed=2)
    assert first.all_tasks[0].path != second.all_tasks[0].path
    assert run_sweep(first.all_tasks, progress=False).computed == 1
    assert run_sweep(second.all_tasks, progress=False).computed == 1  # another seed: not reused
    assert run_sweep(first.all_tasks, progress=False).computed == 0
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]  # atomic writes leave nothing


def test_failing_chunk_is_reported_and_the_rest_finishes(tmp_path):
    plan = _ablation(tmp_path, 1, variants=("proposed",), plants=4)

    def fails_on_plant_2(task):
        if task.start == 2:
            raise RuntimeError("boom in chunk 2")
        return simulate_chunk(task)

    outcome = run_sweep(plan.all_tasks, SerialExecutor(), progress=False, compute=fails_on_plant_2)
    assert not outcome.ok and len(outcome.failures) == 1
    task, message, trace = outcome.failures[0]
    assert task.start == 2 and "boom in chunk 2" in message and "RuntimeError" in trace
    assert collect_ablation(plan, outcome)["plant"].tolist() == [0, 1, 3]
    code, written = finish_ablation(plan, outcome, time.perf_counter(), quiet=True)  # what `ablate` does next
    assert code == 1  # the command exits non-zero, after writing what it has
    assert "boom in chunk 2" in (tmp_path / "failures.txt").read_text()
    assert len(pd.read_csv(tmp_path / "per_plant.csv")) == 3 and written
    rerun = run_sweep(plan.all_tasks, progress=False)  # the failed chunk is computed on the next run
    assert rerun.ok and rerun.computed == 1 and collect_ablation(plan, rerun)["plant"].tolist() == [0, 1, 2, 3]


def test_diverging_plant_is_a_row_not_an_error(tmp_path):
    task = ChunkTask(study="test", example="example2", variant="proposed", index_name="plant", start=0, stop=3,
                     run=RUN2, sampled={"x0_2": (5.05, 2e6, 5.05)}, chunk_dir=str(tmp_path))
    outcome = run_sweep([task], progress=False)
    assert outcome.ok
    frame = outcome.frame_of([task])
    assert frame["bounded"].tolist() == [True, False, True]
    assert frame["t_div"].iloc[1] == 0.0 and pd.isna(frame["rms_z1"].iloc[1])
    assert frame["rms_z1"].iloc[0] == frame["rms_z1"].iloc[2]  # neighbours unaffected


def test_open_executor_validates():
    with pytest.raises(ValueError, match="executor"):
        with open_executor("cluster"):
            pass
    with pytest.raises(ValueError, match="workers"):
        with open_executor("thread", 0):
            pass
    with open_executor("thread", 2) as pool:
        assert pool.submit(sum, [1, 2]).result() == 3
