"""Known discontinuities (spec §7, 2026-12-15), thread defaults and worker processes of the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import SignalSystem

from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._simulate import simulate

T_STEP = 1.0  # Example 2's load step moved to t = 1 min, so that a short run crosses it


def _y(dt: float, rule: str, t_end: float = 2.0) -> np.ndarray:
    """Example 2 (proposed), y on the common grid 0.02 Z, with the load step d_1 = 5 at t_s = 1."""
    loop = build_example("example2", overrides={"t_step": T_STEP})
    r = simulate(loop, t_end, dt, path="fused", record_every=0.02, record=("y",), discontinuity=rule)
    return r.series["y"][:, 0].numpy()


@pytest.fixture(scope="module")
def load_step_runs():
    return {(dt, rule): _y(dt, rule) for dt in (1e-2, 2e-3) for rule in ("step_start", "stage")}


def test_load_step_first_order_term_is_gone(load_step_runs):
    """The figure of spec §7: max |y(1e-2) - y(2e-3)|. Under the old rule ("stage") the last stage of the step into
    t_s already sees d_1, which adds w_4 dt d_1 / V_2 to y (w_4 = 1/8, the 3/8 rule): the difference of the two
    steps is (1e-2 - 2e-3) / 8 * 5 / 25 = 2.0e-4 (hand-derived). Holding d_1 at the step's start removes that
    first-order term: the figure shrinks far more than 10x (spec: 2.0e-4 -> 4.4e-6 at t_s = 20)."""
    old = np.abs(load_step_runs[(1e-2, "stage")] - load_step_runs[(2e-3, "stage")]).max()
    new = np.abs(load_step_runs[(1e-2, "step_start")] - load_step_runs[(2e-3, "step_start")]).max()
    assert old == pytest.approx((1e-2 - 2e-3) / 8 * 5 / 25, rel=0.1)
    assert new <= old / 10
    assert new < 1e-5


def test_rules_agree_before_the_step():
    """Before t_s nothing is held: both rules give the same trajectory to the last bit."""
    a, b = _y(1e-2, "step_start", t_end=0.9), _y(1e-2, "stage", t_end=0.9)
    assert np.array_equal(a, b)


def test_discontinuity_off_the_grid_is_refused_before_any_work():
    """t_s = 1 is not a grid point of dt = 0.03: an error naming dt and t_s (spec §7); the old rule allows it."""
    loop = build_example("example2", overrides={"t_step": T_STEP})
    with pytest.raises(ValueError, match=r"dt.*t_s = 1\b.*0\.03"):
        simulate(loop, 1.2, 0.03, record_every=None)
    assert simulate(loop, 0.06, 0.03, record_every=None, discontinuity="stage", path="fused").info["steps"] == 2
    with pytest.raises(ValueError, match="discontinuity"):
        simulate(loop, 0.06, 0.03, discontinuity="later")


def test_discontinuity_after_the_horizon_is_not_checked():
    """A jump the run never reaches (t_s = 20 with T = 0.3) does not constrain dt."""
    assert simulate(build_example("example2"), 0.3, 0.03, record_every=None, path="fused").info["steps"] == 10


class _ThreadProbe(SignalSystem):
    """Records torch's intra-op thread count inside the right-hand side."""

    def __init__(self):
        super().__init__(lambda t, y, k: {"z1": y, "u": y}, dt=0.1)
        self.seen: set[int] = set()

    def evaluate(self, t, state, u_delayed, feature_major: bool = False):
        self.seen.add(torch.get_num_threads())
        return super().evaluate(t, state, u_delayed, feature_major=feature_major)


@pytest.mark.parametrize("path", ["fused", "torchdiffeq"])
def test_one_intra_op_thread_by_default_and_restored(path):
    """The library default (measured: threads hurt this step) is one thread during the run; the caller's
    setting comes back afterwards; ``threads=2`` asks for two."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        probe = _ThreadProbe()
        simulate(probe, 0.5, 0.1, path=path)
        assert probe.seen == {1}
        assert torch.get_num_threads() == 2
        probe = _ThreadProbe()
        simulate(probe, 0.5, 0.1, path=path, threads=2)
        assert probe.seen == {2}
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads"):
        simulate(_ThreadProbe(), 0.5, 0.1, threads=0)


def test_worker_processes_equal_one_process():
    """Plants split over two forked processes give bitwise the same results, and commit the same final state
    and delay history (a warm start continues identically)."""
    overrides = {"kr1": torch.tensor([0.428, 0.4, 0.45, 0.5]), "x0_1": torch.tensor([3.1, 2.0, 2.5, 3.0])}
    one, two = (build_example("example2", batch=4, overrides=overrides) for _ in range(2))
    a = simulate(one, 0.1, 2e-3, path="fused", record_every=0.01, workers=1)
    b = simulate(two, 0.1, 2e-3, path="fused", record_every=0.01, workers=2)
    assert b.info["workers"] == 2
    for name in a.series:
        assert torch.equal(a.series[name], b.series[name]), name
    for name in a.metrics:
        assert torch.equal(a.metrics[name].nan_to_num(-7.0), b.metrics[name].nan_to_num(-7.0)), name
    assert torch.equal(one.pack(), two.pack()) and torch.equal(one.input_history, two.input_history)
    c = simulate(one, 0.05, 2e-3, path="fused", record_every=None)
    d = simulate(two, 0.05, 2e-3, path="fused", record_every=None)
    assert torch.equal(c.final_state, d.final_state)


def test_workers_bad_input():
    loop = build_example("example2", batch=2)
    with pytest.raises(ValueError, match="workers"):
        simulate(loop, 0.01, 2e-3, workers=3)
    with pytest.raises(ValueError, match="workers"):
        simulate(loop, 0.01, 2e-3, workers=0)


def test_auto_workers_stay_one_for_short_or_small_runs():
    """workers="auto" forks only for long batched compiled runs (>= 128 plants, >= ~30 s)."""
    from torch_adaptive.sim._parallel import default_workers

    assert default_workers(64, 1e3) == 1 and default_workers(1024, 5.0) == 1
    assert default_workers(1024, 100.0) == min(2, len(__import__("os").sched_getaffinity(0)))
    r = simulate(build_example("example2", batch=2), 0.02, 2e-3, record_every=None)
    assert "workers" not in r.info and math.isfinite(r.metrics["tv_u"][0].item())


def test_compiled_path_falls_back_without_a_compiler():
    """Where the C++ toolchain is missing the compiled path warns and runs the eager fused step (same numbers)."""
    import torch._inductor.config as inductor_config

    torch._dynamo.reset()  # no graph compiled earlier in this session may stand in for the missing compiler
    loop, reference = build_example("example2"), build_example("example2")
    with inductor_config.patch({"cpp.cxx": ("/nonexistent/c++",), "fx_graph_cache": False}):
        with pytest.warns(UserWarning, match="eager fused path"):
            result = simulate(loop, 0.02, 2e-3, path="compiled", record_every=None)
    torch._dynamo.reset()
    assert result.info["path"] == "fused"
    expected = simulate(reference, 0.02, 2e-3, path="fused", record_every=None)
    assert torch.equal(result.final_state, expected.final_state)
