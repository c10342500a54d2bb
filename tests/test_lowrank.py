"""The low-rank W_S step (control._lowrank): exact algebra, agreement with the dense reference, freezing."""

import importlib

import pytest
import torch

from torch_adaptive import build_example, simulate
from torch_adaptive.control._lowrank import LowRankRate, LowRankStage, coefficient_rate, contract, materialise, outer
from torch_adaptive.control._rbf import GridRBF, separable_grid_basis

sim = importlib.import_module("torch_adaptive.sim._simulate")  # the module (the package exports the function)

F64 = torch.float64
TOL = 1e-12


def _random_factors(gen, dims, q, batch):
    return [torch.rand(q, batch, generator=gen, dtype=F64) for _ in range(dims)]


def test_outer_is_the_separable_grid_basis():
    rbf = GridRBF(4, -8.0, 8.0, 6.0, 4)
    z = torch.randn(5, 4, dtype=F64) * 3
    assert torch.equal(outer(rbf.factors(z)).t(), separable_grid_basis(z, [rbf.axis] * 4, rbf.width))
    assert torch.equal(outer(rbf.factors(z)).t(), rbf.basis(z))


@pytest.mark.parametrize("dims", [1, 4, 5])
def test_stage_dot_equals_dense(dims):
    gen = torch.Generator().manual_seed(dims)
    q, batch, w0 = 4, 7, 0.08
    weights = torch.randn(q**dims, batch, generator=gen, dtype=F64)  # W_k, (r, B)
    coef = torch.randn(batch, generator=gen, dtype=F64)
    terms = [(torch.randn(batch, generator=gen, dtype=F64), _random_factors(gen, dims, q, batch)) for _ in range(3)]
    factors = _random_factors(gen, dims, q, batch)
    stage = LowRankStage(weights, w0, coef, terms)
    dense_w = weights + coef * (weights - w0) + sum(beta * outer(f) for beta, f in terms)
    dense = (dense_w * outer(factors)).sum(0)  # W_stage^T S
    torch.testing.assert_close(stage.dot(factors), dense, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(LowRankStage(weights, w0).dot(factors), (weights * outer(factors)).sum(0),
                               rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(contract(weights, factors), (weights * outer(factors)).sum(0), rtol=1e-13, atol=1e-13)
    # W_{k+1} from the end coefficients (c, beta_1..beta_3)
    end = torch.stack([coef] + [beta for beta, _ in terms])
    torch.testing.assert_close(materialise(weights, w0, end, [f for _, f in terms]), dense_w, rtol=1e-13, atol=1e-13)


def test_coefficient_rate_is_the_law():
    """(74) on the coefficients: d/dt [W_k + c V_k + sum_j beta_j S_j] = a S_i - sigma (W_stage - W^0)."""
    gen = torch.Generator().manual_seed(3)
    q, dims, batch, w0 = 4, 2, 5, 0.08
    weights = torch.randn(q**dims, batch, generator=gen, dtype=F64)
    stage_factors = [_random_factors(gen, dims, q, batch) for _ in range(4)]
    coefficients = torch.randn(5, batch, generator=gen, dtype=F64)
    leak, gain = torch.rand(batch, generator=gen, dtype=F64), torch.randn(batch, generator=gen, dtype=F64)
    for stage in range(4):
        rate = coefficient_rate(LowRankRate(gain, stage_factors[stage]), coefficients, leak, stage)
        w_stage = materialise(weights, w0, coefficients, stage_factors)
        law = gain * outer(stage_factors[stage]) - leak * (w_stage - w0)
        d_w = rate[0] * (weights - w0) + sum(rate[1 + j] * outer(f) for j, f in enumerate(stage_factors))
        torch.testing.assert_close(d_w, law, rtol=1e-12, atol=1e-12)


def _compare(example, variant, t_end, dt, path, overrides=None):
    build = lambda: build_example(example, variant, 3, overrides=overrides)  # noqa: E731
    assert "w_delay_comp" in build().lowrank_states()
    ref = simulate(build(), t_end, dt, path="torchdiffeq", record_every=dt, commit=False)
    fast = simulate(build(), t_end, dt, path=path, record_every=dt, commit=False)
    assert fast.info["path"] == path
    for name, series in ref.series.items():
        err = (fast.series[name] - series).abs().max().item()
        assert err <= TOL * max(1.0, series.abs().max().item()), (name, err)
    err = (fast.final_state - ref.final_state).abs().max().item()
    assert err <= TOL * ref.final_state.abs().max().item(), ("final_state", err)
    for name, value in ref.metrics.items():
        torch.testing.assert_close(fast.metrics[name], value, rtol=TOL, atol=TOL, equal_nan=True)


CASES = [
    ("example2", "proposed", 0.1, 2e-3, {"kr1": torch.tensor([0.4, 0.43, 0.46])}),
    ("chain3", "proposed", 0.05, 1e-3, {"C_1": torch.tensor([2.0, 3.0, 5.0])}),
    ("example2", "nussbaum_last_step", 0.1, 2e-3, None),
    ("example2", "no_sat_comp", 0.1, 2e-3, None),
    ("example2", "CH_hatI", 0.1, 2e-3, None),
    ("example2", "no_sigma", 0.1, 2e-3, None),
]


@pytest.mark.parametrize(("example", "variant", "t_end", "dt", "overrides"), CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_lowrank_step_equals_torchdiffeq(example, variant, t_end, dt, overrides):
    """The fused step (the same function the compiled path runs in its while_loop) for every case; the compiled
    path itself for W2 and chain3 in test_fast_paths.py (each compile costs about a minute on these machines)
    and for a variant with a second Nussbaum state below."""
    _compare(example, variant, t_end, dt, "fused", overrides)


def test_lowrank_compiled_second_nussbaum_state():
    _compare("example2", "nussbaum_last_step", 0.1, 2e-3, "compiled")


@pytest.mark.parametrize("method", ["euler", "midpoint"])
def test_lowrank_step_other_tableaux(method):
    build = lambda: build_example("example2", "proposed", 2)  # noqa: E731
    ref = simulate(build(), 0.05, 2e-3, path="torchdiffeq", method=method, record_every=None, commit=False)
    fast = simulate(build(), 0.05, 2e-3, path="fused", method=method, record_every=None, commit=False)
    err = (fast.final_state - ref.final_state).abs().max().item()
    assert err <= TOL * ref.final_state.abs().max().item()


def test_switched_off_is_the_dense_step(monkeypatch):
    build = lambda: build_example("example2", "proposed", 2)  # noqa: E731
    on = simulate(build(), 0.02, 2e-3, path="fused", record_every=None, commit=False)
    monkeypatch.setattr(sim, "LOWRANK_NETWORKS", False)
    off = simulate(build(), 0.02, 2e-3, path="fused", record_every=None, commit=False)
    torch.testing.assert_close(on.final_state, off.final_state, rtol=TOL, atol=0.0)


@pytest.mark.parametrize("path", ["fused", "compiled"])
def test_diverging_plant_frozen_neighbours_bitwise(path):
    """Example 2 with k_r1 = -5 (finite-time blow-up) in plant 1 of 3: it is frozen, W_S included, and
    plants 0 and 2 are bit-identical to the batch in which plant 1 is nominal."""
    kr = torch.tensor([0.428, -5.0, 0.5], dtype=F64)
    kr_ok = torch.tensor([0.428, 0.428, 0.5], dtype=F64)
    def run(k, t_end=0.2):  # build_example refuses a negative rate: the fault is injected into the built plant
        loop = build_example("example2", batch=3, overrides={"kr1": kr_ok})
        loop.plant.kr1 = k.clone()
        return simulate(loop, t_end, 2e-3, path=path, record_every=2e-3, commit=False)

    r, r_ok = run(kr), run(kr_ok)
    assert r.bounded.tolist() == [True, False, True]
    assert r_ok.bounded.all()
    t_div = r.t_div[1].item()
    k = round(t_div / 2e-3)
    assert k > 1 and k < 100  # diverges within the run, after its first step
    assert torch.isfinite(r.final_state[1]).all() and r.final_state[1].abs().max() <= 1e6
    # frozen at its state at t_div - dt, every state (W_S's 256 rows included) bit for bit
    before = run(kr, (k - 1) * 2e-3)
    assert torch.equal(r.final_state[1], before.final_state[1])
    x = r.series["x"][:, 1]
    assert torch.equal(x[k - 1:], x[k - 1].expand_as(x[k - 1:]))
    for i in (0, 2):
        for name, series in r.series.items():
            assert torch.equal(series[:, i], r_ok.series[name][:, i]), name
        assert torch.equal(r.final_state[i], r_ok.final_state[i])
        for key in r.metrics:
            assert torch.equal(r.metrics[key][i].nan_to_num(), r_ok.metrics[key][i].nan_to_num()), key
