"""The whole-process rows of the benchmark report (benchmarks/_bench.py: cli_rows)."""

from __future__ import annotations

import sys

import pytest

from torch_adaptive.benchmarks import _bench as bench


@pytest.mark.parametrize("quick", [True, False])
def test_every_command_runs_twice_on_one_fresh_probe_cache(tmp_path, monkeypatch, quick):
    calls = []

    def timed(cmd, threads, cwd=None, env=None):
        calls.append((cmd, env))
        return 1.5 * len(calls), 0, "example2 / proposed: 1 plant(s), T = 0.2, dt = 0.002 (100 steps) in 0.3 s"

    monkeypatch.setattr(bench, "_timed_process", timed)
    rows, tails = bench.cli_rows(tmp_path, quick, threads=2)
    expected = [(c[0], "first") for c in bench.CLI_COMMANDS[:1]]  # one plant: no probe, one run
    expected += [(c[0], run) for c in bench.CLI_COMMANDS[1:] for run in ("first", "again")]
    assert [(r["command"], r["run"]) for r in rows] == expected
    caches = {env["TORCH_ADAPTIVE_CACHE"] for _, env in calls}
    assert len(caches) == 1 and not str(next(iter(caches))).startswith(str(tmp_path))  # one cache, not the output
    commands = [bench.CLI_COMMANDS[0]] + [c for c in bench.CLI_COMMANDS[1:] for _ in range(2)]
    assert len(calls) == len(commands)
    for (cmd, _), (_label, full, short) in zip(calls, commands):
        assert cmd[:3] == [sys.executable, "-m", "torch_adaptive"]
        assert cmd[3:-1] == list(short if quick else full)[:-1] and cmd[-1].startswith(str(tmp_path))
    assert len({cmd[-1] for cmd, _ in calls}) == len(calls)  # a fresh --out each run
    assert [r["process_s"] for r in rows] == [1.5 * (i + 1) for i in range(len(calls))]
    assert all(r["path"] == "exit 0" and r["error"] == "" for r in rows) and len(tails) == len(rows)


def test_the_quick_commands_are_the_full_ones_made_small():
    for _label, full, short in bench.CLI_COMMANDS:
        assert full[:2] == short[:2] and full[-2:] == short[-2:] == ("--out", "{out}")
    assert bench.CLI_COMMANDS[0][2][2:-2] == bench.quick_settings().cli_args  # the one-plant target's arguments
