"""The fast paths (fused loop, compiled step) equal the torchdiffeq reference path (Speed issue, item 4)."""

import pytest
import torch

from torch_adaptive import build_example, simulate

# float64, same tableau and queue scheme: only the order of floating-point operations may differ
TOL = 1e-12
SIGNALS = ("y", "u", "v", "zeta", "lambda", "x", "x_hat")


def _run(example, variant, batch, t_end, dt, path, overrides=None):
    loop = build_example(example, variant, batch, overrides=overrides)
    return simulate(loop, t_end, dt, path=path, record_every=dt, commit=False)


@pytest.mark.parametrize(
    ("example", "variant", "t_end", "dt"),
    [("example2", "proposed", 0.4, 2e-3),  # W2 (short horizon), past the first delayed samples (tau = 90 dt)
     ("chain3", "proposed", 0.1, 1e-3)],  # the order-3 benchmark, tau = 50 dt
)
@pytest.mark.parametrize("path", ["fused", "compiled"])
def test_fast_path_equals_torchdiffeq(example, variant, t_end, dt, path):
    per_plant = {"chain3": {"C_1": torch.tensor([2.0, 3.0, 5.0])}, "example2": {"kr1": torch.tensor([0.4, 0.43, 0.46])}}
    overrides = per_plant[example]
    ref = _run(example, variant, 3, t_end, dt, "torchdiffeq", overrides)
    fast = _run(example, variant, 3, t_end, dt, path, overrides)
    for name in SIGNALS:
        err = (fast.series[name] - ref.series[name]).abs().max().item()
        assert err <= TOL * max(1.0, ref.series[name].abs().max().item()), (name, err)
    for name, value in ref.metrics.items():
        torch.testing.assert_close(fast.metrics[name], value, rtol=TOL, atol=TOL, equal_nan=True)


def test_auto_path_picks_compiled_only_for_long_batched_runs():
    loop = build_example("example2", "proposed", 2)
    assert simulate(loop, 0.01, 2e-3, commit=False).info["path"] == "fused"


@pytest.mark.bench
def test_benchmark_fused_step(benchmark):
    """pytest-benchmark of the eager fused path on W2 (B = 64, 20 steps); CI runs it once (--benchmark-disable)."""
    loop = build_example("example2", "proposed", 64)
    result = benchmark(simulate, loop, 0.04, 2e-3, path="fused", record_every=None, commit=False)
    assert bool(result.bounded.all())
