"""Gradients through the closed loop: ``simulate(..., grad=True)`` against central finite differences.

Every check compares the autograd derivative of a loss of the run (metrics, recorded series, final state) with
the central difference of the same loss computed by plain runs (``grad=False``), float64, on
short horizons (the derivative of the discrete map, whatever the step). The horizons exceed the input delay, so
the design gains reach the plant's output.
"""

from __future__ import annotations

import math

import pytest
import torch

from torch_adaptive.design._examples import build_example
from torch_adaptive.sim._budget import tape_bytes_per_step
from torch_adaptive.sim._simulate import _tape_per_step, simulate

F64 = torch.float64
RTOL = 1e-5  # relative agreement asked of every gradient


def _loss(result) -> torch.Tensor:
    """A loss that reads metrics, the recorded series and the final state, summed over the plants."""
    m = result.metrics
    return (m["rms_z1"].sum() + 0.1 * m["int_u2"].sum() + 0.5 * m["iae_z1"].sum()
            + 0.01 * result.series["u"].sum() + 0.1 * result.final_state[:, :2].sum())


def _run(example, batch, values, t_end, dt, grad, **kwargs):
    loop = build_example(example, "proposed", batch, overrides=values)
    return simulate(loop, t_end, dt, grad=grad, progress=False, record_every=5 * dt, **kwargs)


def _central(fun, value: torch.Tensor, direction: torch.Tensor, h: float) -> float:
    """d/ds fun(value + s direction) at s = 0, the central difference (error O(h^2) ~ 1e-10 relative at h = 1e-5
    |value|, rounding ~ 1e-16 |f| / h; a small h also keeps the two runs on one side of the saturation's kinks:
    Example 2's beta at h = 1e-3 |value| straddles one, 0.2 % off)."""
    return (fun(value + h * direction) - fun(value - h * direction)) / (2 * h)


CASES = [  # example, batch, parameter, its value (0-d: one for all plants; (B,): per plant), T, dt
    ("example1", 2, "C_1", torch.tensor(2.4), 0.8, 0.01),  # design, shared by the plants (0-d)
    ("example1", 2, "sigma", torch.tensor([0.14, 0.3]), 0.8, 0.01),  # design, per plant
    ("example1", 2, "gamma_S", torch.tensor(0.0135), 0.8, 0.01),  # the delay compensator's rate (74)
    ("example1", 2, "k_1", torch.tensor([30.0, 20.0]), 0.8, 0.01),  # observer gain (16)
    ("example1", 2, "a2", torch.tensor(15.0), 0.8, 0.01),  # plant, shared
    ("example1", 2, "g1", torch.tensor([0.3, 0.25]), 0.8, 0.01),  # plant, per plant
    ("example1", 2, "tau", torch.tensor(0.355), 0.8, 0.01),  # the delay, off the grid (the read is linear)
    ("example1", 2, "x0_1", torch.tensor([1.5, 1.2]), 0.8, 0.01),  # initial state
    ("example2", 2, "C_1", torch.tensor([7.0, 6.0]), 1.0, 0.02),
    ("example2", 2, "K", torch.tensor(45.0), 1.0, 0.02),
    ("example2", 2, "beta", torch.tensor(1.5), 1.0, 0.02),  # the auxiliary system (63)
    ("example2", 2, "kr1", torch.tensor([0.428, 0.4]), 1.0, 0.02),  # plant, per plant
    ("example2", 2, "V1", torch.tensor(25.0), 1.0, 0.02),  # plant, shared
]


@pytest.mark.parametrize("example,batch,name,value,t_end,dt", CASES,
                         ids=[f"{c[0]}-{c[2]}" for c in CASES])
def test_gradient_matches_central_differences(example, batch, name, value, t_end, dt):
    value = value.to(F64)
    direction = torch.linspace(1.0, 0.6, value.numel(), dtype=F64).reshape(value.shape)  # (B,) or 0-d
    theta = value.clone().requires_grad_(True)
    result = _run(example, batch, {name: theta}, t_end, dt, grad=True)
    (grad,) = torch.autograd.grad(_loss(result), theta)
    autograd = float((grad * direction).sum())

    def loss_at(v):
        return float(_loss(_run(example, batch, {name: v}, t_end, dt, grad=False)))

    h = 1e-5 * float(value.abs().max())
    fd = _central(loss_at, value, direction, h)
    assert math.isfinite(autograd) and abs(fd) > 1e-9, (autograd, fd)  # a gradient that exists
    assert autograd == pytest.approx(fd, rel=RTOL), (name, autograd, fd)


def test_several_parameters_at_once_and_the_grad_path_equals_the_plain_run():
    """C_1, K, sigma (per plant), a2 together; and the forward values with grad=True are the plain run's."""
    values = dict(C_1=torch.tensor(2.4, dtype=F64, requires_grad=True), K=torch.tensor(4.0, dtype=F64,
                  requires_grad=True), sigma=torch.tensor([0.14, 0.2], dtype=F64, requires_grad=True),
                  a2=torch.tensor(15.0, dtype=F64, requires_grad=True))
    result = _run("example1", 2, values, 0.8, 0.01, grad=True)
    plain = _run("example1", 2, {k: v.detach() for k, v in values.items()}, 0.8, 0.01, grad=False)
    for key in ("rms_z1", "int_u2", "tv_u"):
        assert torch.equal(result.metrics[key].detach(), plain.metrics[key])
    assert torch.equal(result.final_state.detach(), plain.final_state)
    assert not plain.final_state.requires_grad and result.final_state.requires_grad
    grads = torch.autograd.grad(_loss(result), list(values.values()))
    for (name, value), grad in zip(values.items(), grads):
        def loss_at(v, name=name):
            table = {k: x.detach() for k, x in values.items()}
            table[name] = v
            return float(_loss(_run("example1", 2, table, 0.8, 0.01, grad=False)))
        base = value.detach()
        direction = torch.ones_like(base)
        fd = _central(loss_at, base, direction, 1e-5 * float(base.abs().max()))
        assert float(grad.sum()) == pytest.approx(fd, rel=RTOL), name


def test_parameter_requiring_grad_without_grad_is_refused_before_work():
    c1 = torch.tensor(2.4, dtype=F64, requires_grad=True)
    loop = build_example("example1", "proposed", 2, overrides={"C_1": c1})
    with pytest.raises(ValueError, match=r"grad: the system holds tensors that require grad.*pass grad=True"):
        simulate(loop, 1e9, 1e-3, progress=False)  # refused before the (huge) run's size is even checked


def test_grad_refuses_compiled_torchdiffeq_cubic_v_and_workers():
    loop = build_example("example1", "proposed", 2)
    for kwargs, pattern in ((dict(path="compiled"), r"path: 'compiled' has no autograd"),
                            (dict(path="torchdiffeq"), r"path: 'torchdiffeq' writes .* in place"),
                            (dict(history="cubic_v"), r"history: 'cubic_v' has no gradient support"),
                            (dict(workers=2), r"workers: the tape cannot cross processes")):
        with pytest.raises(ValueError, match=pattern):
            simulate(loop, 0.1, 0.01, grad=True, progress=False, **kwargs)
    with pytest.raises(ValueError, match=r"checkpoint: chunked recomputation of the tape needs grad=True"):
        simulate(loop, 0.1, 0.01, checkpoint=5, progress=False)
    with pytest.raises(ValueError, match=r"checkpoint: expected None or a whole number of steps >= 1"):
        simulate(loop, 0.1, 0.01, grad=True, checkpoint=0, progress=False)
    with pytest.raises(TypeError, match=r"grad: expected True or False"):
        simulate(loop, 0.1, 0.01, grad=1, progress=False)


def test_shared_grid_parameter_requiring_grad_is_refused():
    for name, value in (("W0", 0.08), ("width", 8.0), ("u_pre", 0.0)):
        with pytest.raises(ValueError, match=rf"{name}: a shared parameter .* carries no gradient"):
            build_example("example1", "proposed", 2,
                          overrides={name: torch.tensor(value, dtype=F64, requires_grad=True)})


def test_diverging_plant_does_not_poison_the_others():
    """Plant 3's observer gain makes RK4 blow up to inf/NaN within a step (bound 1e300: detected late): without
    the masked redo of that step its NaN reached the shared C_1's gradient (checked by hand: C_1.grad = NaN)."""
    def run(k1):
        c1 = torch.tensor(2.4, dtype=F64, requires_grad=True)
        g1 = torch.full((len(k1),), 0.3, dtype=F64, requires_grad=True)
        loop = build_example("example1", "proposed", len(k1), overrides={
            "C_1": c1, "g1": g1, "k_1": torch.tensor(k1, dtype=F64)})
        result = simulate(loop, 0.8, 0.01, grad=True, progress=False, divergence_bound=1e300)
        loss = result.metrics["rms_z1"][torch.isfinite(result.metrics["rms_z1"])].sum()
        return result, torch.autograd.grad(loss, (c1, g1))

    both, (c1_all, g1_all) = run([30.0, 20.0, 1e8])
    assert both.bounded.tolist() == [True, True, False]
    assert torch.isfinite(c1_all) and bool(torch.isfinite(g1_all).all())
    _, (c1_two, g1_two) = run([30.0, 20.0])
    assert torch.allclose(g1_all[:2], g1_two, rtol=1e-12, atol=0)  # the neighbours' per-plant gradients
    assert float(g1_all[2]) != 0.0  # its rms_z1 over [0, t_div] is in the loss, with a finite gradient


def test_checkpointed_gradients_equal_the_plain_ones():
    def grads(checkpoint):
        values = dict(C_1=torch.tensor(2.4, dtype=F64, requires_grad=True),
                      sigma=torch.tensor([0.14, 0.2], dtype=F64, requires_grad=True),  # W_S's leak: low-rank rows
                      x0_1=torch.tensor([1.5, 1.2], dtype=F64, requires_grad=True),
                      a2=torch.tensor(15.0, dtype=F64, requires_grad=True))
        result = _run("example1", 2, values, 0.6, 0.01, grad=True, checkpoint=checkpoint)
        return result, torch.autograd.grad(_loss(result), list(values.values()))

    plain, reference = grads(None)
    for checkpoint in (7, 60, 1000):
        result, found = grads(checkpoint)
        assert torch.equal(result.final_state.detach(), plain.final_state.detach())
        assert torch.equal(result.series["u"].detach(), plain.series["u"].detach())
        for a, b in zip(found, reference):
            assert torch.allclose(a, b, rtol=1e-12, atol=1e-15), (checkpoint, a, b)


def test_committed_state_is_detached():
    c1 = torch.tensor(2.4, dtype=F64, requires_grad=True)
    loop = build_example("example1", "proposed", 1, overrides={"C_1": c1})
    simulate(loop, 0.1, 0.01, grad=True, progress=False)
    assert not loop.pack().requires_grad and not loop.input_history.requires_grad


def test_tape_estimate_refuses_an_oversize_grad_run_and_checkpoint_shrinks_it():
    loop = build_example("example1", "proposed", 4)
    with pytest.raises(ValueError, match=r"too large: .*tape .*gradients' tape"):
        simulate(loop, 2000.0, 1e-3, grad=True, progress=False)  # 2e6 steps x ~1.7 MB
    state0 = loop.pack()
    whole = _tape_per_step(loop, state0, "rk4", 1e-3, 2000.0, True, None)
    chunked = _tape_per_step(loop, state0, "rk4", 1e-3, 2000.0, True, 1000)
    assert whole == tape_bytes_per_step(batch=4, state_size=state0.shape[1], stages=4, itemsize=8,
                                        queue_slots=512)
    assert chunked < whole / 500  # a chunk of 1,000 of 2e6 steps (twice, for its backward) and the carried states
    assert _tape_per_step(loop, state0, "rk4", 1e-3, 2000.0, False, None) == 0


def test_tape_estimate_bounds_the_measured_saved_tensors():
    """The model is on the safe side of the bytes autograd saves (counted by storage through the hooks)."""
    c1 = torch.tensor(2.4, dtype=F64, requires_grad=True)
    batch, steps, dt = 8, 20, 0.01
    loop = build_example("example1", "proposed", batch, overrides={"C_1": c1})
    seen = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        simulate(loop, steps * dt, dt, grad=True, progress=False, record_every=None)
    measured = sum(seen.values()) / steps
    model = tape_bytes_per_step(batch=batch, state_size=loop.state_size, stages=4, itemsize=8, queue_slots=128)
    assert measured < model < 20 * measured + 2e6


def test_refine_descends_counts_its_budget_and_refuses_bad_names():
    from torch_adaptive.studies._refine import GRADIENT_COST, refine

    with pytest.raises(ValueError, match=r"names: 'W0' cannot be refined"):
        refine("example1", names=("C_1", "W0"))
    with pytest.raises(ValueError, match=r"objective: expected one of"):
        refine("example1", objective="median")
    run = dict(population=2, t_end=0.8, dt=0.02, lr=0.01, names=("C_1", "K"))
    result = refine("example1", steps=1, **run)
    history = result.history
    assert list(history["iteration"]) == [0, 1]
    # one Adam step of 1 % along the gradient's signs lowers a smooth objective (first order)
    assert history["objective"].iloc[1] < history["objective"].iloc[0]
    forward = 2 * 40  # plants x steps
    assert result.plant_steps == round(forward * GRADIENT_COST + forward)  # one gradient, one plain evaluation
    # Adam's first step: lr g / (|g| + eps) in log space, |step| = lr up to eps / |g|
    assert abs(math.log(history["C_1"].iloc[1] / get_default("C_1"))) == pytest.approx(0.01, rel=1e-3)
    stopped = refine("example1", steps=5, budget=forward * GRADIENT_COST * 1.5, **run)
    assert list(stopped.history["iteration"]) == [0] and stopped.plant_steps <= forward * GRADIENT_COST * 1.5


def get_default(name):
    from torch_adaptive.design._examples import get_example

    return get_example("example1").defaults()[name]
