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


def test_the_whole_process_targets_read_the_cached_runs_and_the_probe_share():
    import pandas as pd

    def row(label, run, seconds, code=0):
        return dict(section="whole process CLI", command=label, run=run, args=f"simulate {label}",
                    process_s=seconds, path=f"exit {code}")

    frame = pd.DataFrame([row("simulate example2 --accuracy 1e-3, one plant", "first", 9.0),
                          row("simulate example2 --accuracy 1e-3, one plant", "again", 2.5),
                          row("simulate example2 --plants 1024 --accuracy 1e-3", "first", 30.0),
                          row("simulate example2 --plants 1024 --accuracy 1e-3", "again", 6.0),
                          row("ablate example2, 2 variants, 32 plants", "first", 40.0),
                          row("ablate example2, 2 variants, 32 plants", "again", 30.0)])
    one, many, share = bench._cli_targets(frame)
    assert one["value"] == 2.5 and one["goal"] == "<= 3 s" and one["verdict"].startswith("met")
    assert "first run, probe simulated: 9.0 s" in one["measured"]
    assert many["value"] == 6.0 and many["verdict"] == "missed by 1.2x"  # 6 s against 5 s
    assert share["value"] == 0.25 and share["verdict"] == "missed by 2.5x"  # 1 - 30/40 against 10 %
    failed = bench._cli_targets(frame.assign(path="exit 1"))
    assert failed[0]["verdict"] == "failed" and failed[1]["verdict"] == "failed"
    assert bench._cli_targets(frame.iloc[:0]) == []
