"""Fault injection (issue 17 items 2, 3 and 6): SIGTERM, kill -9 with a worker check, a full disk, an unwritable
subfolder, a late failure into an old folder, chunks of other code.

The command-line runs are subprocesses of ``python -m torch_adaptive`` on Example 2 (dt = 1e-2 min, a chunk of
T = 4 min is 400 steps); worker processes are found through /proc (their parent pid), so these tests need Linux.
The full-disk tests mount a small tmpfs, which needs root: elsewhere they are skipped with that reason.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

import torch_adaptive.studies._sweep as sweep
from torch_adaptive.base._provenance import package_source_digest
from torch_adaptive.cli import main
from torch_adaptive.design._files import DiskFullError, claim_folder, write_text_atomic
from torch_adaptive.studies._sweep import ChunkTask, default_run, run_sweep, split_rows

REPO = Path(__file__).resolve().parents[1]
RUN = default_run("example2", t_end=0.5)  # 50 steps of 1e-2 min
DEATH_WAIT_S = 5.0  # the bound: no worker alive 5 s after its parent died

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds processes through /proc")


# ----------------------------------------------------------------------------------- helpers
class Counting:
    """A chunk's metrics without simulating (every row bounded), recording which chunks were computed."""

    def __init__(self):
        self.computed: list[int] = []

    def __call__(self, task: ChunkTask):
        self.computed.append(task.start)
        rows = list(range(task.start, task.stop))
        return pd.DataFrame({"variant": task.variant, task.index_name: rows, "bounded": True,
                             "t_div": math.nan, "rms_z1": [1 / 3 + row for row in rows]}), None


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    env.update(extra)
    return env


def _cli(*args, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "torch_adaptive", *map(str, args)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process from /proc, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def _alive(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")  # a zombie has ended (nobody reaped it yet)


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None and stat[1] == pid and stat[0] not in ("Z", "X"):
                found.append(int(entry.name))
    return found


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _chunks(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*.csv") if p.name[0].isdigit() and ".trajectory" not in p.name)


def _wait_for(condition, timeout_s: float, what: str, proc: subprocess.Popen | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the run ended (rc {proc.returncode}) before {what}: {proc.stderr.read()[-2000:]}")
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def _kill_all(pids) -> None:
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _ablate(out: Path, *extra) -> list[str]:
    return ["ablate", "example2", "--variants", "proposed", "--plants", "16", "--chunk-size", "1", "--T", "1",
            "--dt", "0.01", "--out", out, *extra]


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


# ----------------------------------------------------------------------------------- 2. signals
def test_sigterm_stops_the_sweep_keeps_finished_chunks_and_exits_143(tmp_path):
    """Before: SIGTERM was not handled (rc -15, no message)."""
    out = tmp_path / "run"
    proc = _cli(*_ablate(out, "--executor", "serial"), env=_env())
    try:
        _wait_for(lambda: len(_chunks(out)) >= 1, 120, "a first chunk on disk", proc)
        os.kill(proc.pid, signal.SIGTERM)
        kept = len(_chunks(out))
        _, err = proc.communicate(timeout=60)
    finally:
        _kill_all([proc.pid])
    assert proc.returncode == 143, err[-2000:]
    assert "terminated (SIGTERM)" in err and "chunks are on disk" in err, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    assert kept <= len(_chunks(out)) < 16  # the finished chunks stay, the rest was not computed
    assert _manifest(out)["complete"] is False  # the folder says that the run did not finish


def test_kill_9_leaves_no_pool_worker_nor_resource_tracker(tmp_path):
    """Before: kill -9 of the main process left the pool's workers and its resource tracker running idle."""
    out = tmp_path / "run"
    proc = _cli(*_ablate(out, "--executor", "process", "--workers", "2"), env=_env(), start_new_session=True)
    children: list[int] = []
    try:
        _wait_for(lambda: len(_chunks(out)) >= 2, 180, "two chunks on disk (the workers started)", proc)
        children = _children(proc.pid)
        workers = [pid for pid in children if "spawn_main" in _cmdline(pid)]
        assert len(workers) >= 2, [(pid, _cmdline(pid)) for pid in children]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + DEATH_WAIT_S
        while time.monotonic() < deadline and any(_alive(pid) for pid in children):
            time.sleep(0.1)
        orphans = [(pid, _cmdline(pid)[:120]) for pid in children if _alive(pid)]
        assert not orphans, f"alive {DEATH_WAIT_S:g} s after kill -9 of their parent: {orphans}"
    finally:
        _kill_all([proc.pid, *children])
        proc.communicate(timeout=30)


WATCHED_CHILD = textwrap.dedent("""
    import multiprocessing, os, sys, time
    from torch_adaptive.base import _children

    def child(parent_pid, fallback):
        if fallback:  # as on a system without prctl: the thread that watches os.getppid()
            _children._set_parent_death_signal = lambda: False
        how = _children.die_with_parent(parent_pid, interval_s=0.1)
        print(os.getpid(), how, flush=True)
        time.sleep(120)

    if __name__ == "__main__":
        process = multiprocessing.get_context("fork").Process(target=child, args=(os.getpid(), sys.argv[1] == "1"))
        process.start()
        time.sleep(120)
""")


@pytest.mark.parametrize(("fallback", "how"), [(False, "prctl"), (True, "watch")])
def test_a_watched_child_ends_with_its_parent(tmp_path, fallback, how):
    """sim/_parallel's forked workers and the pools' workers call die_with_parent; both mechanisms end the child."""
    script = tmp_path / "parent.py"
    script.write_text(WATCHED_CHILD)
    proc = subprocess.Popen([sys.executable, str(script), "1" if fallback else "0"], stdout=subprocess.PIPE,
                            text=True, env=_env(), start_new_session=True)
    child = None
    try:
        child_pid, mechanism = proc.stdout.readline().split()
        child = int(child_pid)
        assert mechanism == how and _alive(child)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        _wait_for(lambda: not _alive(child), DEATH_WAIT_S, f"the child {child} to end with its parent")
    finally:
        _kill_all([proc.pid] + ([child] if child else []))


# ----------------------------------------------------------------------------------- 3. one folder, one run
def _tasks(folder: Path, n_rows: int = 4, chunk: int = 2, code: str | None = None) -> list[ChunkTask]:
    extra = {} if code is None else {"code": code}
    return [ChunkTask(study="faults", example="example2", variant="proposed", index_name="plant", start=start,
                      stop=stop, run=RUN, chunk_dir=str(folder), **extra)
            for start, stop in split_rows(n_rows, chunk)]


def test_a_chunk_folder_that_cannot_be_written_is_refused_before_any_chunk(tmp_path):
    """Before: an unwritable chunks/ was found only after every chunk had been computed. Root ignores
    permissions, so the chunk folder is made impossible by a regular file where a folder must be."""
    (tmp_path / "chunks").write_text("a file, not a folder")
    counting = Counting()
    with pytest.raises(ValueError, match=r"chunk folder .*chunks.*is a file"):
        run_sweep(_tasks(tmp_path / "chunks" / "proposed"), progress=False, compute=counting)
    assert counting.computed == []


def test_ablate_with_an_unwritable_chunks_folder_exits_2_before_any_work(tmp_path, capsys, monkeypatch):
    import torch_adaptive.studies._accuracy as accuracy

    def no_work(*args, **kwargs):
        raise AssertionError("the work started before chunks/ was checked")

    monkeypatch.setattr(accuracy, "choose_step", no_work)
    out = tmp_path / "run"
    out.mkdir()
    (out / "chunks").write_text("a file, not a folder")
    assert main(["ablate", "example2", "--variants", "proposed", "--plants", "2", "--T", "1", "--executor",
                 "serial", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "chunks" in err and "not a folder" in err and len(err.strip().splitlines()) == 1, err


@pytest.fixture
def small_disk(tmp_path):
    """A 1.25 MiB tmpfs (mounting needs root: skipped with the reason where it fails)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1280k", "tmpfs", str(mount)], capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(disk: Path, leave_bytes: int) -> None:
    """Fill the tmpfs ``disk`` up to ``leave_bytes`` free."""
    import shutil

    free = shutil.disk_usage(disk).free
    (disk / "filler").write_bytes(b"x" * max(0, free - leave_bytes))


def test_a_full_disk_is_refused_before_the_work(small_disk, capsys, monkeypatch):
    import torch_adaptive.studies._accuracy as accuracy

    monkeypatch.setattr(accuracy, "choose_step", lambda *a, **k: pytest.fail("the work started"))
    _fill(small_disk, 64 << 10)
    out = small_disk / "run"
    assert main([*SIMULATE, "--no-figures", "--accuracy", "1e-3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(out) in err and "MB free on its device" in err, err
    assert not out.exists()


def test_a_full_disk_while_writing_is_one_line_naming_the_folder_and_leaves_no_tmp(small_disk, capsys,
                                                                                   monkeypatch):
    """Before: a full disk was a traceback, left a 0-byte CSV and empty .tmp files. The free-space check is
    passed (as when another process fills the disk during the run) and 8 KiB are left: the CSV does not fit."""
    import torch_adaptive.design._files as files

    monkeypatch.setattr(files, "check_free_space", lambda *args: None)
    _fill(small_disk, 8 << 10)
    out = small_disk / "run"
    assert main([*SIMULATE, "--record-every", "0.01", "--no-figures", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no space left on device" in err and str(out) in err, err
    files_left = [p for p in out.rglob("*") if p.is_file()]
    assert not [p for p in files_left if ".tmp" in p.name], files_left
    assert not [p for p in files_left if p.stat().st_size == 0], files_left
    assert _manifest(out)["complete"] is False  # marked before the work, never completed


def test_chunks_beyond_the_free_space_are_refused_before_any_chunk(small_disk):
    tasks = _tasks(small_disk / "chunks", n_rows=4000, chunk=1000)  # ~1.15 MB a chunk by the estimate
    counting = Counting()
    with pytest.raises(ValueError, match=r"chunk folder .*chunks: .* MB free on its device, the run needs about"):
        run_sweep(tasks, progress=False, compute=counting)
    assert counting.computed == []


def test_a_disk_full_write_removes_its_temporary_file(tmp_path, monkeypatch):
    target = tmp_path / "table.md"

    def no_space(self, data):
        Path.write_text(self, "half")  # what was written before the device filled up
        raise OSError(28, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_bytes", no_space)
    expected = f"no space left on device: cannot write table.md into {tmp_path}"
    with pytest.raises(DiskFullError, match=re.escape(expected)):
        write_text_atomic(target, "text")
    assert list(tmp_path.iterdir()) == []


SIMULATE = ["simulate", "example2", "--T", "1", "--dt", "0.01", "--no-progress"]  # 100 steps of 1e-2 min


def test_a_folder_holds_one_run(tmp_path, capsys):
    """Before: a second run into a folder mixed its files with the first run's."""
    out = tmp_path / "run"
    assert main([*SIMULATE, "--no-figures", "--out", str(out)]) == 0
    first = _manifest(out)
    assert first["complete"] is True and first["settings"]["T"] == 1.0
    assert main([*SIMULATE, "--no-figures", "--out", str(out)]) == 0  # the same run: resumed, as before
    capsys.readouterr()
    resumed = _manifest(out)
    assert resumed["complete"] is True and resumed["settings"] == first["settings"]
    assert main([*SIMULATE[:3], "2", *SIMULATE[4:], "--no-figures", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds the results of another run (T: 1.0 there, 2.0 here)" in err and "--overwrite" in err, err
    assert _manifest(out) == resumed  # a refused run changes nothing
    (out / "extra.txt").write_text("a file of the old run")
    assert main([*SIMULATE[:3], "2", *SIMULATE[4:], "--no-figures", "--overwrite", "--out", str(out)]) == 0
    assert _manifest(out)["settings"]["T"] == 2.0 and not (out / "extra.txt").exists()  # replaced whole


def test_a_late_failure_into_an_old_folder(tmp_path, capsys, monkeypatch):
    """Before: a rerun into an old folder that failed late (a broken matplotlib backend, found after the work)
    left new tables beside the old manifest; stale .tmp files and failures.txt stayed."""
    out = tmp_path / "run"
    assert main([*SIMULATE, "--out", str(out)]) == 0
    stale = [out / ".example2.csv.999999.tmp", out / "figures" / ".y.png.999999.tmp.png", out / "failures.txt"]
    for path in stale:
        path.parent.mkdir(exist_ok=True)
        path.write_text("left by an earlier, killed or failed run")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    with monkeypatch.context() as broken:  # a broken backend: matplotlib imported afresh fails on MPLBACKEND
        broken.setenv("MPLBACKEND", "no_such_backend")
        for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
            broken.delitem(sys.modules, name)
        assert main([*SIMULATE, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "matplotlib cannot draw them" in err and "MPLBACKEND" in err and len(err.strip().splitlines()) == 1, err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # the old complete state
    assert main([*SIMULATE, "--out", str(out)]) == 0  # a successful rerun clears what earlier runs left
    assert not any(p.exists() for p in stale)
    assert _manifest(out)["complete"] is True


def test_a_failure_after_the_work_leaves_the_manifest_incomplete(tmp_path, monkeypatch):
    import torch_adaptive.studies._report as report

    out = tmp_path / "run"
    assert main([*SIMULATE, "--no-figures", "--out", str(out)]) == 0

    def broken(*args, **kwargs):
        raise RuntimeError("a figure fails after the tables were written")

    monkeypatch.setattr(report, "write_example_figures", broken)
    with pytest.raises(RuntimeError, match="a figure fails"):
        main([*SIMULATE, "--out", str(out)])
    assert _manifest(out)["complete"] is False  # never the new tables beside a complete manifest


def test_claim_checks_come_before_any_change(tmp_path):
    folder = tmp_path / "run"
    claim_folder(folder, {"T": 1.0}, figures=False)
    (folder / "result.csv").write_text("old")
    with pytest.raises(ValueError, match=r"holds the results of another run \(T: 1.0 there, 2.0 here\)"):
        claim_folder(folder, {"T": 2.0}, figures=False)
    (folder / "figures").write_text("a file where the figures' folder goes")
    with pytest.raises(ValueError, match="figures: exists and is not a folder"):
        claim_folder(folder, {"T": 2.0}, overwrite=True, figures=False, subfolders=("figures",))
    assert (folder / "result.csv").read_text() == "old"  # a refused claim changed nothing


# ----------------------------------------------------------------------------------- 6. provenance
def test_the_manifest_names_the_code_of_its_chunks(tmp_path):
    out = tmp_path / "run"
    assert main([*SIMULATE, "--no-figures", "--out", str(out)]) == 0
    manifest = _manifest(out)
    assert manifest["source_digest"] == package_source_digest()
    assert f"source {manifest['source_digest']} " in sweep.code_identity()  # the digest the chunk keys use
    assert manifest["git_modified"] in (True, False, None)
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                            capture_output=True, text=True, check=False)
    if status.returncode == 0:
        assert manifest["git_modified"] is bool(status.stdout.strip())


def test_chunks_of_other_code_are_removed_with_a_note_never_read(tmp_path, capsys, monkeypatch):
    """Before: chunks of older code piled up in the folder."""
    old = _tasks(tmp_path, code="torch_adaptive 0.0 source older")
    assert run_sweep(old, progress=False, compute=Counting()).computed == 2
    assert len(list(tmp_path.glob("*.csv"))) == 2
    reads = []
    original = sweep.load_chunk
    monkeypatch.setattr(sweep, "load_chunk", lambda task: reads.append(task.code) or original(task))
    outcome = run_sweep(_tasks(tmp_path), progress=False, compute=Counting())
    assert outcome.computed == 2 and outcome.skipped == 0
    assert "older" not in "".join(reads)  # the old chunks were never read
    err = capsys.readouterr().err
    assert err.count("removed 2 chunk(s) of other code") == 1 and len(err.strip().splitlines()) == 1, err
    codes = {json.loads(p.read_text())["code"] for p in tmp_path.glob("*.check.json")}
    assert codes == {sweep.code_identity()} and len(list(tmp_path.glob("*.csv"))) == 2


def test_a_summary_missing_rows_says_so_in_its_caption(tmp_path):
    """Before: "14/14 bounded" under a "16 plants" caption, with no word of the two plants whose chunk failed."""
    from torch_adaptive.studies._ablation import missing_rows_note, plan_ablation

    plan = plan_ablation("example2", tmp_path, variants=["proposed", "no_sigma"], n_plants=16, run=RUN,
                         chunk_size=8)
    full = pd.DataFrame({"variant": ["proposed"] * 16 + ["no_sigma"] * 16, "plant": list(range(16)) * 2})
    assert missing_rows_note(plan, full) == ""
    short = full.drop(index=[30, 31])  # no_sigma's plants 14 and 15: their chunk failed
    note = missing_rows_note(plan, short)
    assert "results missing" in note and "no_sigma: 2 of 16" in note and "proposed" not in note, note
