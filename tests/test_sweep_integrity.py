"""Caches that check themselves, forward-mode AD on thread pools, Ctrl-C (torch_adaptive.studies._sweep; issue 9,
items 1-3 and 10). Most tests use a fake ``compute`` (a frame per chunk in microseconds); the end-to-end ones run
Example 2 for T = 0.5 min at dt = 1e-2 (50 steps)."""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

import torch_adaptive.studies._sweep as sweep
from torch_adaptive.studies._ablation import collect_ablation, nominal_trajectories, plan_ablation
from torch_adaptive.studies._sweep import (
    ChunkIntegrityWarning,
    ChunkTask,
    code_identity,
    default_run,
    load_chunk,
    open_executor,
    read_trajectory,
    run_sweep,
    source_digest,
    split_rows,
    variant_thread_safe,
)

RUN = default_run("example2", t_end=0.5)  # 50 steps of 1e-2 min


def fake_compute(task: ChunkTask):
    """A chunk's (metrics, trajectory) without simulating: row start+1 is diverged (NaN metrics)."""
    rows = list(range(task.start, task.stop))
    bounded = [row != task.start + 1 for row in rows]
    metrics = pd.DataFrame({"variant": task.variant, task.index_name: rows,
                            **{name: [float(v) for v in values] for name, values in task.sampled.items()},
                            "bounded": bounded,
                            "t_div": [math.nan if ok else 0.25 for ok in bounded],
                            "rms_z1": [1 / 3 + row if ok else math.nan for row, ok in zip(rows, bounded)],
                            "peak_zeta": [2 / 3 + row for row in rows]})
    trajectory = pd.DataFrame({"t": [0.0, 0.05, 0.1], "y": [1.0, 1 / 3, 2 / 3]}) if task.has_trajectory else None
    return metrics, trajectory


class Counting:
    """``fake_compute``, recording which chunks it computed."""

    def __init__(self):
        self.computed: list[int] = []

    def __call__(self, task):
        self.computed.append(task.start)
        return fake_compute(task)


def _tasks(folder: Path, n_rows: int = 6, chunk: int = 2, **fields) -> list[ChunkTask]:
    return [ChunkTask(study="integrity", example="example2", variant="proposed", index_name="plant", start=start,
                      stop=stop, run=RUN, sampled={"x0_2": tuple(5.0 + 0.1 * i for i in range(start, stop))},
                      chunk_dir=str(folder), keep_trajectory=True, **fields)
            for start, stop in split_rows(n_rows, chunk)]


# ------------------------------------------------------------------------------------ 1. the key's code identity
def test_source_digest_follows_the_source(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "a.py").write_text("def nussbaum(z):\n    return z**2 * cos(z)\n")
    (package / "sub" / "b.py").write_text("X = 1\n")
    first = source_digest(package)
    (package / "sub" / "__pycache__").mkdir()
    (package / "sub" / "__pycache__" / "b.cpython-311.pyc").write_bytes(b"\0compiled")
    (package / "notes.txt").write_text("not source")
    assert source_digest(package) == first  # bytecode and other files are not the code
    (package / "a.py").write_text("def nussbaum(z):\n    return z**2 * sin(z)\n")  # N(zeta) changed
    edited = source_digest(package)
    assert edited != first
    (package / "sub" / "b.py").rename(package / "sub" / "c.py")  # same contents, another module
    assert source_digest(package) not in (first, edited)


def test_code_identity_is_computed_once_and_names_the_code():
    identity = code_identity()
    hits = code_identity.cache_info().hits
    assert code_identity() is identity and code_identity.cache_info().hits == hits + 1  # cached, not recomputed
    words = identity.split()
    assert words[:2] == ["torch_adaptive", __import__("torch_adaptive").__version__] and words[2] == "source"
    assert len(words[3]) == 64 and "torch" in words and "torchdiffeq" in words
    assert _tasks(Path("."))[0].code == identity  # a new task carries this process's code identity


def test_a_code_change_recomputes_a_finished_chunk(tmp_path, monkeypatch):
    """Issue 9 item 2: after a change of the package's source, the same study reused the old chunks."""
    counting = Counting()
    assert run_sweep(_tasks(tmp_path, 2), progress=False, compute=counting).computed == 1
    assert run_sweep(_tasks(tmp_path, 2), progress=False, compute=counting).skipped == 1
    monkeypatch.setattr(sweep, "code_identity", lambda: "torch_adaptive 0.1.0 source edited")  # another source
    changed = _tasks(tmp_path, 2)
    assert changed[0].code.endswith("edited")
    outcome = run_sweep(changed, progress=False, compute=counting)
    assert (outcome.computed, outcome.skipped) == (1, 0) and counting.computed == [0, 0]


def test_the_key_holds_dtype_step_and_every_override(tmp_path):
    task = _tasks(tmp_path, 2)[0]
    others = [replace(task, run=replace(RUN, dtype="float32")), replace(task, run=replace(RUN, dt=5e-3)),
              replace(task, run=replace(RUN, transient=0.2)), replace(task, base={"K": 5.0}),
              replace(task, sampled={"x0_2": (5.0, 5.3)}), replace(task, code="other code")]
    keys = {task.key, *(other.key for other in others)}
    assert len(keys) == len(others) + 1


# ------------------------------------------------------------------------------------ 2. chunks checked on read
def _last_row_cut(text: str) -> str:
    return text[: text.rstrip("\n").rfind(",") - 3]  # cut inside the last row's next-to-last field


def _digit_changed(text: str) -> str:
    at = text.index("0.33333")  # rms_z1 of row 0: same length, another value; only the SHA-256 sees it
    return text[:at] + "0.43333" + text[at + 7:]


DAMAGE = {
    "empty file": lambda text: "",
    "truncated mid-row": _last_row_cut,
    "last row dropped": lambda text: "".join(text.splitlines(keepends=True)[:-1]),
    "header only": lambda text: text.splitlines(keepends=True)[0],
    "value edited": _digit_changed,
    "bounded row made NaN": lambda text: text.replace("0.33333333333333331", "nan", 1),
    "row ids shifted": lambda text: text.replace("\nproposed,0,", "\nproposed,7,", 1),
    "not CSV": lambda text: '"unterminated\n' + text,
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_chunk_is_recomputed_with_a_warning(tmp_path, damage):
    """Issue 9 item 1: a truncated chunk was reused (wrong summary); a 0-byte one crashed the command."""
    tasks = _tasks(tmp_path)
    first = run_sweep(tasks, progress=False, compute=fake_compute)
    victim = tasks[0]
    victim.path.write_text(DAMAGE[damage](victim.path.read_text()))
    counting = Counting()
    with pytest.warns(ChunkIntegrityWarning, match=victim.path.name) as caught:
        outcome = run_sweep(tasks, progress=False, compute=counting)
    assert "recomputing" in str(caught[0].message)
    assert outcome.ok and counting.computed == [victim.start]  # the damaged chunk only, once
    assert (outcome.computed, outcome.skipped, outcome.recomputed) == (1, 2, 1)
    pd.testing.assert_frame_equal(outcome.frame_of(tasks), first.frame_of(tasks), check_exact=True)
    again = run_sweep(tasks, progress=False, compute=counting)  # repaired: reused, no warning
    assert again.computed == 0 and again.skipped == 3


@pytest.mark.parametrize("record", ["missing", "of another chunk", "garbled"])
def test_a_chunk_without_its_own_check_record_is_recomputed(tmp_path, record):
    tasks = _tasks(tmp_path)
    run_sweep(tasks, progress=False, compute=fake_compute)
    victim = tasks[1]
    if record == "missing":
        victim.record_path.unlink()
    elif record == "of another chunk":
        victim.record_path.write_text(tasks[2].record_path.read_text())
    else:
        victim.record_path.write_text('{"key": ')
    counting = Counting()
    with pytest.warns(ChunkIntegrityWarning, match=victim.path.name):
        outcome = run_sweep(tasks, progress=False, compute=counting)
    assert outcome.ok and counting.computed == [victim.start]


def test_a_damaged_trajectory_is_recomputed_and_never_drawn(tmp_path):
    """Issue 9 item 1: a truncated trajectory file drew a fake divergence."""
    tasks = _tasks(tmp_path)
    run_sweep(tasks, progress=False, compute=fake_compute)
    path = tasks[0].trajectory_path
    full = path.read_text()
    path.write_text(full[: len(full) - 12])  # truncated: the recorded series would end early
    with pytest.warns(ChunkIntegrityWarning, match=path.name):
        assert read_trajectory(tasks[0]) is None  # not used as a (shorter) series
    counting = Counting()
    with pytest.warns(ChunkIntegrityWarning, match=path.name):
        outcome = run_sweep(tasks, progress=False, compute=counting)
    assert outcome.ok and counting.computed == [0]
    assert path.read_text() == full and len(read_trajectory(tasks[0])) == 3
    path.unlink()  # a chunk that keeps a trajectory is incomplete without it
    with pytest.warns(ChunkIntegrityWarning, match="trajectory"):
        assert run_sweep(tasks, progress=False, compute=counting).computed == 1


def test_a_fresh_chunk_that_fails_its_check_is_a_failure_not_a_crash(tmp_path):
    tasks = _tasks(tmp_path)

    def wrong_rows(task):
        metrics, trajectory = fake_compute(task)
        return (metrics.iloc[:1] if task.start == 2 else metrics), trajectory

    outcome = run_sweep(tasks, progress=False, compute=wrong_rows)
    assert [t.start for t, _, _ in outcome.failures] == [2]
    assert "InvalidChunk" in outcome.failures[0][1] and "1 rows, expected 2" in outcome.failures[0][1]
    assert outcome.frame_of(tasks)["plant"].tolist() == [0, 1, 4, 5]


def test_truncated_simulated_chunk_end_to_end(tmp_path):
    """An ablation's chunk cut mid-row (the issue's "14/14 bounded") is recomputed: the table is the true one."""
    plan = plan_ablation("example2", tmp_path, variants=["proposed"], n_plants=4, seed=3, run=RUN, chunk_size=2)
    reference = collect_ablation(plan, run_sweep(plan.all_tasks, progress=False))
    victim = plan.all_tasks[1]
    victim.path.write_text(_last_row_cut(victim.path.read_text()))
    with pytest.raises(sweep.InvalidChunk, match="rows|finite|unparseable"):
        load_chunk(victim)
    with pytest.warns(ChunkIntegrityWarning, match=victim.path.name):
        outcome = run_sweep(plan.all_tasks, progress=False)
    assert outcome.computed == 1 and outcome.skipped == 1
    pd.testing.assert_frame_equal(collect_ablation(plan, outcome), reference, check_exact=True)
    record = json.loads(victim.record_path.read_text())
    assert record["metrics"]["rows"] == 2 and "rms_z1" in record["metrics"]["finite_when_bounded"]
    assert "t_div" not in record["metrics"]["finite_when_bounded"]  # NaN for a bounded plant, by definition


# ------------------------------------------------------------------------------------ 3. thread pools and no_dsc
def test_thread_safety_is_asked_of_the_parts():
    assert variant_thread_safe("example2", "proposed") and variant_thread_safe("example2", "multi_nussbaum")
    assert not variant_thread_safe("example2", "no_dsc")  # ExactDerivative: nested forward-mode AD


def test_no_dsc_on_a_thread_executor_finishes(tmp_path, capsys):
    """Issue 9 item 3: every concurrent no_dsc chunk failed ("no forward AD level exists") on --executor thread."""
    kwargs = dict(variants=["no_dsc", "proposed"], n_plants=3, seed=5, run=default_run("example2", t_end=0.1),
                  chunk_size=1)
    threaded = plan_ablation("example2", tmp_path / "thread", **kwargs)
    with open_executor("thread", 2) as pool:
        outcome = run_sweep(threaded.all_tasks, pool, progress=False)
    assert outcome.ok, [message for _, message, _ in outcome.failures]
    note = capsys.readouterr().err
    assert "3 chunk(s) of no_dsc use forward-mode AD" in note and len(note.strip().splitlines()) == 1
    serial = plan_ablation("example2", tmp_path / "serial", **kwargs)
    reference = collect_ablation(serial, run_sweep(serial.all_tasks, progress=False))
    pd.testing.assert_frame_equal(collect_ablation(threaded, outcome), reference, check_exact=True)
    assert set(nominal_trajectories(threaded)) == {"no_dsc", "proposed"}


# ------------------------------------------------------------------------------------ 4. Ctrl-C
def test_ctrl_c_on_the_serial_path_stops_at_once_and_keeps_finished_chunks(tmp_path):
    """Issue 9 item 10: the serial executor swallowed KeyboardInterrupt and computed every remaining chunk."""
    tasks = _tasks(tmp_path, n_rows=10)
    started: list[int] = []

    def interrupted_in_chunk_3(task):
        started.append(task.start)
        if len(started) == 3:
            raise KeyboardInterrupt  # what Ctrl-C raises inside a running chunk
        return fake_compute(task)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(tasks, None, progress=False, compute=interrupted_in_chunk_3)
    assert started == [0, 2, 4]  # nothing after the interrupted chunk
    counting = Counting()
    resumed = run_sweep(tasks, None, progress=False, compute=counting)
    assert resumed.skipped == 2 and counting.computed == [4, 6, 8]  # the two finished chunks were kept


def fast_then_stuck(task: ChunkTask):
    """Chunk 0 at once; chunk 1 writes its worker's pid, then never finishes (until killed)."""
    if task.start == 0:
        return fake_compute(task)
    (Path(task.chunk_dir) / "stuck.pid").write_text(str(os.getpid()))
    time.sleep(120)
    return fake_compute(task)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_on_a_process_pool_terminates_the_running_chunks(tmp_path):
    """Issue 9 item 10: Ctrl-C printed "interrupted" but the worker processes computed on."""
    tasks = _tasks(tmp_path, n_rows=4)
    marker = tmp_path / "stuck.pid"
    interrupted_at: list[float] = []
    done = threading.Event()

    def press_ctrl_c():
        deadline = time.monotonic() + 90
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        if marker.exists():
            time.sleep(0.2)
            interrupted_at.append(time.monotonic())
            for _ in range(5):  # a second press if the first lands where the interpreter cannot act on it yet
                signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
                if done.wait(1.0):
                    break

    # Ctrl-C's own handler, whatever an earlier test or plugin of this process left installed
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    presser = threading.Thread(target=press_ctrl_c, daemon=True)
    pid = None
    try:
        with pytest.raises(KeyboardInterrupt):
            with open_executor("process", 1) as pool:
                presser.start()
                try:
                    run_sweep(tasks, pool, progress=False, compute=fast_then_stuck)
                finally:
                    done.set()  # no second press once the sweep has left (the pool's shutdown follows)
        stopped = time.monotonic()
        done.set()
        pid = int(marker.read_text())
        assert interrupted_at and stopped - interrupted_at[0] < 5.0
        assert not _alive(pid), "the worker still runs its chunk after Ctrl-C"
    finally:
        done.set()
        signal.signal(signal.SIGINT, previous)
        presser.join(timeout=5)
        if pid is not None and _alive(pid):
            os.kill(pid, signal.SIGKILL)
    counting = Counting()
    resumed = run_sweep(tasks, None, progress=False, compute=counting)
    assert resumed.skipped == 1 and counting.computed == [2]  # chunk 0 finished before Ctrl-C: kept
