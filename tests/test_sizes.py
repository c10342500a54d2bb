"""Sizes before work (issue 17, item 4): counts and memory estimated from the arguments and refused, with the
estimate in a one-line error naming the parameter, before any allocation; ``allow_large`` / ``--allow-large``
let a run through; the estimate against hand-counted bytes and against what a run really records."""

from __future__ import annotations

import os
import time
from collections import namedtuple

import pytest
import torch

import torch_adaptive.design._examples as examples
import torch_adaptive.sim._budget as budget
import torch_adaptive.sim._simulate as simulate_module
import torch_adaptive.studies._accuracy as accuracy
import torch_adaptive.studies._sizes as sizes
import torch_adaptive.studies._sweep as sweep
from torch_adaptive.base._checks import per_plant
from torch_adaptive.cli import main
from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._simulate import simulate

F64 = torch.float64
ONE_SECOND = 1.0  # the brief's bound for a refusal (measured 0.02-0.4 s on the shared 2-core machine)
STUDY_SECONDS = 10.0  # a study is refused after planning its chunks and building each variant once at B = 1
# (measured 1.5-3 s for ablate's 13 variants on the shared machine): still no simulation, no probe


class WorkStarted(AssertionError):
    """Raised by the patched allocations and work entry points: the check came too late."""


@pytest.fixture
def no_work(monkeypatch):
    """Make every allocation of a batch, the grid, the queue, the accuracy probe and the sweep fail loudly."""
    original = examples.build_example

    def build_small(example, variant="proposed", batch=1, *args, **kwargs):
        if batch > 8:
            raise WorkStarted(f"a batch of {batch} plants was built")
        return original(example, variant, batch, *args, **kwargs)

    def refuse(what):
        def raise_(*args, **kwargs):
            raise WorkStarted(what)
        return raise_

    monkeypatch.setattr(examples, "build_example", build_small)
    monkeypatch.setattr(simulate_module, "DelayLine", refuse("the delay queue was allocated"))
    monkeypatch.setattr(simulate_module, "_grid_times", refuse("the time grid was allocated"),
                        raising=False)  # raising=False: the code before the check made the grid inside _grid
    monkeypatch.setattr(accuracy, "choose_step", refuse("the accuracy probe started"))
    monkeypatch.setattr(sweep, "run_sweep", refuse("the sweep started"))


@pytest.fixture(scope="module", autouse=True)
def warm():
    """Import and build once, so that the timed refusals measure the checks, not the first imports."""
    import torch_adaptive.commands.ablate  # noqa: F401
    import torch_adaptive.commands.margins  # noqa: F401
    import torch_adaptive.commands.simulate  # noqa: F401
    import torch_adaptive.commands.tune  # noqa: F401
    import torch_adaptive.design._population  # noqa: F401

    build_example("example2", "proposed", batch=1)


def small_machine(monkeypatch, available=64 * 1024 ** 2, total=128 * 1024 ** 2):
    monkeypatch.setattr(budget, "memory_available", lambda: (available, total))
    monkeypatch.setattr(sizes, "memory_available", lambda: (available, total))


def cli(args, tmp_path, capsys):
    """(exit status, stderr lines, seconds) of ``torch-adaptive ARGS --out tmp``."""
    started = time.perf_counter()
    rc = main([*args, "--out", str(tmp_path / "out")])
    seconds = time.perf_counter() - started
    err = capsys.readouterr().err
    return rc, [line for line in err.splitlines() if line.strip()], seconds


# ------------------------------------------------------------------------- the cases, the CLI
@pytest.mark.parametrize("args,names", [
    (["--set", "tau=1e7"], ["tau", "--allow-large"]),  # was: an allocator traceback (a 64 GB queue)
    (["--T", "1e9"], ["T", "--allow-large"]),  # was: an allocator traceback (the time grid)
    (["--set", "tau=1e308"], ["tau"]),  # was: OverflowError
    (["--T", "1e308"], ["T="]),  # was: OverflowError
    (["--dt", "5e-324"], ["dt="]),  # was: OverflowError
    (["--plants", "10000000"], ["plant", "--allow-large"]),  # was: 34-118 s and 7.5 GB before failing
    (["--set", "nodes=1e308"], ["nodes"]),  # was: "Overflow when unpacking long long"
])
def test_simulate_command_refuses_before_work(args, names, tmp_path, capsys, no_work):
    rc, lines, seconds = cli(["simulate", "example2", *args], tmp_path, capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith("torch-adaptive: error: ")
    for name in names:
        assert name in lines[0], lines[0]
    assert seconds < ONE_SECOND, seconds
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command,args,names", [
    (["ablate", "example2"], ["--set", "tau=1e7"], ["tau", "--allow-large"]),
    (["ablate", "example2"], ["--T", "1e308"], ["T="]),
    (["ablate", "example2"], ["--dt", "5e-324"], ["dt="]),
    (["ablate", "example2"], ["--plants", "10000000"], ["--plants", "--allow-large"]),
    (["tune", "example2", "--samples", "4"], ["--T", "1e9"], ["T / dt", "--allow-large"]),
    (["tune", "example2"], ["--samples", "100000000"], ["--samples", "--allow-large"]),
    (["margins", "example2"], ["--set", "tau=1e7"], ["tau", "--allow-large"]),
    (["margins", "example2"], ["--T", "1e308"], ["T="]),
])
def test_study_commands_refuse_before_work(command, args, names, tmp_path, capsys, no_work, monkeypatch):
    original = sweep.ChunkTask.__init__
    planned = []

    def count(self, *a, **k):  # a study of 10^7 plants must be refused before 10^5 chunks are planned
        planned.append(1)
        if len(planned) > 10_000:
            raise WorkStarted("more than 10,000 chunks were planned")
        original(self, *a, **k)

    monkeypatch.setattr(sweep.ChunkTask, "__init__", count)
    rc, lines, seconds = cli([*command, *args], tmp_path, capsys)
    assert rc == 2 and len(lines) == 1, lines
    for name in names:
        assert name in lines[0], lines[0]
    assert seconds < STUDY_SECONDS, seconds


# ------------------------------------------------------------------------- the cases, the API
@pytest.mark.parametrize("t_end,dt,overrides,record_every,name", [
    (1.0, 0.01, {"tau": 1e308}, "auto", "tau"),
    (1e308, 0.01, {}, "auto", "t_end"),
    (1.0, 5e-324, {}, "auto", "dt="),
    (1.0, 0.01, {}, 1e308, "record_every"),
])
def test_simulate_overflow_names_the_parameter(t_end, dt, overrides, record_every, name, no_work):
    loop = build_example("example2", "proposed", batch=1, overrides=overrides)
    with pytest.raises(ValueError, match=name) as caught:
        simulate(loop, t_end, dt, record_every=record_every, progress=False)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("t_end,overrides,part", [(1e9, {}, "T / "), (1.0, {"tau": 1e7}, "tau")])
def test_simulate_refuses_a_run_beyond_memory_before_allocating(t_end, overrides, part, no_work):
    loop = build_example("example2", "proposed", batch=1, overrides=overrides)
    started = time.perf_counter()
    with pytest.raises(ValueError, match="allow_large=True") as caught:
        simulate(loop, t_end, 0.01, progress=False)
    assert time.perf_counter() - started < ONE_SECOND
    message = str(caught.value)
    assert "too large" in message and part in message and "available" in message and "\n" not in message


def test_nodes_overflow_is_refused_where_parameters_are_checked():
    with pytest.raises(ValueError, match="nodes") as caught:  # was: "Overflow when unpacking long long"
        build_example("example2", "proposed", batch=1, overrides={"nodes": 1e308})
    assert "2**31" in str(caught.value)
    with pytest.raises(ValueError, match="nodes_S"):
        build_example("example2", "proposed", batch=1, overrides={"nodes_S": 2.0 ** 31})
    with pytest.raises(TypeError, match="history"):  # an int beyond a float: was a bare OverflowError
        per_plant(10 ** 400, 2, F64, "history")


# ------------------------------------------------------------------------- the override
def test_allow_large_lets_a_run_through_unchanged(monkeypatch):
    loop = build_example("example2", "proposed", batch=2)
    reference = simulate(loop, 0.2, 0.01, progress=False, commit=False, path="fused")
    small_machine(monkeypatch, available=1024 ** 2)  # 1 MB: less than the run's ~5 MB estimate
    with pytest.raises(ValueError, match="allow_large=True"):
        simulate(loop, 0.2, 0.01, progress=False, commit=False, path="fused")
    result = simulate(loop, 0.2, 0.01, progress=False, commit=False, path="fused", allow_large=True)
    assert torch.equal(result.final_state, reference.final_state)  # the flag changes no number
    with pytest.raises(TypeError, match="allow_large"):
        simulate(loop, 0.2, 0.01, progress=False, allow_large="yes")


def test_allow_large_flag_of_the_simulate_command(tmp_path, capsys, monkeypatch):
    small_machine(monkeypatch, available=1024 ** 2)
    args = ["simulate", "example2", "--T", "0.2", "--no-figures", "--no-progress"]
    rc, lines, _ = cli(args, tmp_path, capsys)
    assert rc == 2 and len(lines) == 1 and "--allow-large" in lines[0] and "too large" in lines[0]
    rc, _, _ = cli([*args, "--allow-large"], tmp_path, capsys)
    assert rc == 0 and (tmp_path / "out" / "example2_metrics.csv").exists()


def test_allow_large_marks_the_chunks_without_changing_their_keys(tmp_path):
    from torch_adaptive.commands import ready_study
    from torch_adaptive.studies._tuning import plan_tuning

    plan = plan_tuning("example2", "proposed", 4, tmp_path, run=sweep.default_run("example2", t_end=0.2),
                       chunk_size=2, workers=1)
    keys = [task.key for task in plan.tasks]
    args = namedtuple("Args", "executor workers out allow_large chunk_size")("serial", 1, str(tmp_path), True, 2)
    (marked,) = ready_study([plan], args)
    assert all(task.allow_large for task in marked.tasks) and [task.key for task in marked.tasks] == keys


def test_a_study_beyond_memory_or_disk_is_refused(tmp_path, monkeypatch):
    from torch_adaptive.studies._tuning import plan_tuning

    plan = plan_tuning("example2", "proposed", 8, tmp_path, run=sweep.default_run("example2", t_end=0.2),
                       chunk_size=4, workers=2)
    checked = sizes.check_study(plan.tasks, workers=2, out_dir=tmp_path)
    assert checked["chunk"].batch == 4 and checked["disk_bytes"] == 8 * sizes.METRIC_COLUMNS * sizes.CSV_NUMBER_BYTES
    small_machine(monkeypatch, available=512 * 1024 ** 2)  # less than two worker processes
    with pytest.raises(ValueError, match="2 at once.*--allow-large"):
        sizes.check_study(plan.tasks, workers=2, out_dir=tmp_path)
    assert sizes.check_study(plan.tasks, workers=2, allow_large=True)["memory_bytes"] > 512 * 1024 ** 2
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(sizes.shutil, "disk_usage", lambda path: Usage(10 ** 6, 10 ** 6, 100))
    with pytest.raises(ValueError, match="--out .*free"):
        sizes.check_study_rows(8, variants=1, chunk_size=4, workers=1, rows_flag="--samples", out_dir=tmp_path,
                               allow_large=True)


# ------------------------------------------------------------------------- the estimate, by hand
def test_estimate_matches_hand_counted_bytes():
    # B = 3 plants of N = 5 states, T = 1, dt = 0.1 (K = 10 steps), tau = 0.25 (ceil(2.5) + 3 = 6 slots),
    # recorded every 2 steps (k = 0, 2, .., 10: 6 points) with W = 4 rows, float64
    size = budget.estimate_run(batch=3, state_size=5, t_end=1.0, dt=0.1, max_delay=0.25, record_stride=2,
                               record_width=4)
    assert (size.steps, size.queue_slots, size.record_points) == (10, 6, 6)
    assert size.state_bytes == 16 * 3 * 5 * 8  # STATE_COPIES x B N x 8
    assert size.queue_bytes == 3 * 3 * 6 * 8  # QUEUE_COPIES x B L x 8
    assert size.grid_bytes == 11 * 8  # t_0 .. t_K
    assert size.record_bytes == 6 * (3 * 4 * 3 * 8 + 1024)  # P (RECORD_COPIES W B x 8 + a point's objects)
    assert size.quadrature_bytes == 64 * 3 * 8 and size.tape_bytes == 0
    assert size.total_bytes == 1920 + 432 + 88 + 7872 + 1536 + 4 * 1024 ** 2
    # a stride that does not divide K: the last point is recorded too; None: start and end only
    assert budget.record_points(10, 3) == 5 and budget.record_points(10, 10) == 2
    # float32 halves every array; a tape of 100 bytes a step, 2 sub-steps a step
    half = budget.estimate_run(batch=3, state_size=5, t_end=1.0, dt=0.1, max_delay=0.25, record_stride=2,
                               record_width=4, itemsize=4, tape_bytes_per_step=100, substeps=2)
    assert half.state_bytes == size.state_bytes // 2 and half.tape_bytes == 100 * 10 * 2


def test_estimate_bounds_what_a_run_records():
    """The estimate's counts against the simulator's own output (a second method): the recorded points exactly,
    the recorded rows from above within a factor 2, the states exactly (the layout summed by hand)."""
    loop = build_example("example2", "proposed", batch=3)
    state_size = 2 + 1 + 2 + 16 + 16 + 16 + 1 + 1 + 256 + 1 + 4  # x, zeta, x_hat, 3 x 4^2, ..., W_S 4^4, W_S1 4
    assert loop.pack().shape == (3, state_size)
    result = simulate(loop, 0.4, 0.01, record_every=0.05, progress=False, commit=False, path="fused")
    width_bound = budget.record_width_bound(loop, None, simulate_module.DEFAULT_RECORD)
    rows = sum(1 if v.ndim == 2 else v.shape[2] for v in result.series.values())  # (P, B) or (P, B, n)
    assert width_bound == 10 * 2 + 2 + 2 + 1  # 10 signals outside the layout counted n = 2 wide; x, x_hat, zeta
    assert rows <= width_bound <= 2 * rows
    size = budget.estimate_run(batch=3, state_size=state_size, t_end=0.4, dt=0.01, max_delay=0.18,
                               record_stride=5, record_width=width_bound)
    assert size.record_points == result.t.shape[0] == 9  # t = 0, 0.05, .., 0.4
    recorded = sum(v.numel() * v.element_size() for v in result.series.values())
    assert recorded <= size.record_bytes


def test_memory_available_reads_the_machine():
    available, total = budget.memory_available()
    assert 0 < available <= total
    physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")  # the kernel's count, another way
    assert abs(total - physical) <= 0.01 * physical


def test_counts_name_the_parameter():
    with pytest.raises(ValueError, match=r"^T=1e\+308, dt=0.01: T/dt = inf"):
        budget.step_count(1e308, 0.01)
    with pytest.raises(ValueError, match="tau"):
        budget.delay_slots(1e300, 1e-300)
    with pytest.raises(ValueError, match="dt"):
        budget.step_count(1.0, 0.0)
    assert budget.step_count(40.0, 0.04) == 1000 and budget.delay_slots(0.18, 0.04) == 8
