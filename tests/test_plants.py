"""Plants of spec §11 (eqs. (89), (100)-(102)) and the benchmark chain: right-hand sides written out by
hand, the model facts of §11.2, the coordinate change X = x / prod g of Remark 1 (spec §1)."""

from __future__ import annotations

import math

import pytest
import torch
from scipy.optimize import brentq

from torch_adaptive.systems._plants import ChainBenchmarkPlant, CSTRPlant, Example1Plant

F64 = torch.float64


def scalar_plant(cls, **over):
    params = dict(cls.nominal)
    params.update(over)
    return cls(batch=1, x0=[0.0] * cls.order, **params)


def test_example1_rhs_by_hand():
    """x1' = g1 x2 - x1/(1+x1^4) + 0.2 sin(t/3); x2' = 7 u/(15 + tanh(1+x1)) - x2 e^{-x1^2} - 0.1 cos(t/6)."""
    plant = scalar_plant(Example1Plant)
    t, x1, x2, u = 1.7, 0.8, -1.3, 4.2
    got = plant.rhs(torch.tensor(t, dtype=F64), torch.tensor([[x1, x2]], dtype=F64), torch.tensor([u], dtype=F64))
    dx1 = 0.3 * x2 - x1 / (1 + x1**4) + 0.2 * math.sin(t / 3)
    dx2 = 7 * u / (15 + math.tanh(1 + x1)) - x2 * math.exp(-x1 * x1) - 0.1 * math.cos(t / 6)
    assert got[0].tolist() == pytest.approx([dx1, dx2], rel=1e-14)


def test_cstr_rhs_by_hand():
    """(100): x1' = (F1/V2) x2 - (F2/V2) x1 - kr2 x1^2 + d1/V2; x2' = (Fi/V1) u - (F1/V1) x2 - kr1 x2^2 + d2/V1."""
    plant = scalar_plant(CSTRPlant)
    x1, x2, u = 1.3, 2.2, 7.5
    for t, d1 in ((5.0, 0.0), (25.0, 5.0)):
        got = plant.rhs(torch.tensor(t, dtype=F64), torch.tensor([[x1, x2]], dtype=F64),
                        torch.tensor([u], dtype=F64))
        dx1 = 0.4 * x2 - 0.4 * x1 - 0.454 * x1**2 + d1 / 25
        dx2 = 0.4 * u - 0.4 * x2 - 0.428 * x2**2 + 6 / 25
        assert got[0].tolist() == pytest.approx([dx1, dx2], rel=1e-14)


@pytest.mark.parametrize("t,after", [(19.99, False), (20.0 - 1e-12, True), (20.0, True), (20.002, True)])
def test_cstr_load_step_at_stage_time(t, after):
    """d_1 steps 0 -> 5 mol/min at t = 20 min, evaluated at the stage time (a grid point within rounding
    of 20 counts as after the step, spec §13)."""
    plant = scalar_plant(CSTRPlant)
    x = torch.tensor([[1.0, 1.0]], dtype=F64)
    dx1 = plant.rhs(torch.tensor(t, dtype=F64), x, torch.zeros(1, dtype=F64))[0, 0].item()
    base = 0.4 - 0.4 - 0.454
    assert dx1 == pytest.approx(base + (5 / 25 if after else 0.0), abs=1e-14)


def cstr_steady_state(plant: CSTRPlant, t: float, y: float = 1.15):
    """(C_A1, C_Ai) with C_A2 = y at rest, solved with brentq on the library's own rhs."""
    tt = torch.tensor(t, dtype=F64)

    def f(x2, u, row):
        return plant.rhs(tt, torch.tensor([[y, x2]], dtype=F64), torch.tensor([u], dtype=F64))[0, row].item()

    ca1 = brentq(lambda x2: f(x2, 0.0, 0), 0.0, 20.0, xtol=1e-14)  # x1' does not depend on u
    cai = brentq(lambda u: f(ca1, u, 1), -50.0, 50.0, xtol=1e-14)
    return ca1, cai


@pytest.mark.parametrize("t,ca1,cai", [(0.0, 2.651, 9.57), (30.0, 2.151, 6.50)])
def test_cstr_model_facts(t, ca1, cai):
    """Spec §11.2: steady state at y = 1.15: C_A1 = 2.651, C_Ai = 9.57 (d_1 = 0); after the load step
    (d_1 = 5): C_A1 = 2.151, C_Ai = 6.50; both inside [0, 20]. Tolerance: half a unit of the last
    quoted digit."""
    got_ca1, got_cai = cstr_steady_state(scalar_plant(CSTRPlant), t)
    assert got_ca1 == pytest.approx(ca1, abs=5e-4)
    assert got_cai == pytest.approx(cai, abs=5e-3)
    assert 0.0 <= got_cai <= 20.0
    # closed form (R20): C_A1 = (F2 y / V2 + kr2 y^2 - d1 / V2) / (F1 / V2)
    d1 = 5.0 if t >= 20 else 0.0
    assert got_ca1 == pytest.approx((0.4 * 1.15 + 0.454 * 1.15**2 - d1 / 25) / 0.4, rel=1e-12)


def test_chain_rhs_by_hand():
    """x_i' = g x_{i+1} - a x_i + 0.1 sin x1 + dist sin t; x_n' = b (1 + 0.3 sin^2 x1) u - a x_n + ..."""
    plant = ChainBenchmarkPlant(3, batch=1, g=1.5, b=-2.0, a=0.5, dist=0.05)
    t, x, u = 0.9, [0.4, -0.2, 1.1], 3.0
    got = plant.rhs(torch.tensor(t, dtype=F64), torch.tensor([x], dtype=F64), torch.tensor([u], dtype=F64))[0]
    common = 0.1 * math.sin(x[0]) + 0.05 * math.sin(t)
    expected = [1.5 * x[1] - 0.5 * x[0] + common, 1.5 * x[2] - 0.5 * x[1] + common,
                -2.0 * (1 + 0.3 * math.sin(x[0]) ** 2) * u - 0.5 * x[2] + common]
    assert got.tolist() == pytest.approx(expected, rel=1e-14)


def test_ctrl_coeffs_and_transformed_state_example1_by_hand():
    """Remark 1: g_2 := sign(G_2) = sign(b2); X_1 = x_1, X_2 = x_2 / g_2 (n = 2)."""
    plant = Example1Plant(batch=4, x0=[1.5, 1.0], g1=torch.tensor([0.3, -0.3, 0.3, -0.3], dtype=F64),
                          b2=torch.tensor([7.0, 7.0, -7.0, -7.0], dtype=F64), a2=15.0, d1_amp=0.2, d2_amp=0.1)
    assert plant.ctrl_coeffs().tolist() == [[0.3, 1.0], [-0.3, 1.0], [0.3, -1.0], [-0.3, -1.0]]
    x = torch.tensor([[1.5, 2.0]] * 4, dtype=F64)
    assert plant.transformed_state(x).tolist() == [[1.5, 2.0], [1.5, 2.0], [1.5, -2.0], [1.5, -2.0]]


def test_transformed_state_chain3_by_hand():
    """n = 3, g = -2, b = -1 (g_3 = sign b = -1): X_2 = x_2 / (g_2 g_3) = x_2 / 2, X_3 = x_3 / g_3 = -x_3."""
    plant = ChainBenchmarkPlant(3, batch=1, g=-2.0, b=-1.0, a=0.5, dist=0.0)
    assert plant.ctrl_coeffs().tolist() == [[-2.0, -2.0, -1.0]]
    X = plant.transformed_state(torch.tensor([[0.7, 3.0, 5.0]], dtype=F64))
    assert X.tolist() == [[0.7, 1.5, -5.0]]


def test_transformed_state_chain4_by_hand():
    """n = 4, g = 0.5, b = 3: X_i = x_i / prod_{j=i..4} g_j = x_i / (0.5^(4-i) * 1)."""
    plant = ChainBenchmarkPlant(4, batch=1, g=0.5, b=3.0, a=0.5, dist=0.0)
    X = plant.transformed_state(torch.tensor([[1.0, 1.0, 1.0, 1.0]], dtype=F64))
    assert X[0].tolist() == pytest.approx([1.0, 1 / 0.25, 1 / 0.5, 1.0], rel=1e-15)


def test_cstr_transformed_state_is_the_identity():
    """R22: g_1 = F1/V2 = 0.4, g_2 = sign(Fi/V1) = 1, so X = x (X_2 = C_A1)."""
    plant = scalar_plant(CSTRPlant)
    assert plant.ctrl_coeffs()[0].tolist() == pytest.approx([0.4, 1.0], rel=1e-15)
    x = torch.tensor([[1.2, 3.4]], dtype=F64)
    assert torch.equal(plant.transformed_state(x), x)


def test_per_plant_parameters_and_x0():
    plant = CSTRPlant(batch=2, x0=torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=F64),
                      **{**CSTRPlant.nominal, "kr1": torch.tensor([0.4, 0.5], dtype=F64)})
    assert plant.kr1.tolist() == [0.4, 0.5] and plant.V1.tolist() == [25.0, 25.0]
    assert plant.x.tolist() == [[1.0, 2.0], [3.0, 4.0]]
    plant.x = plant.x + 1
    plant.reset()
    assert plant.x.tolist() == [[1.0, 2.0], [3.0, 4.0]]


@pytest.mark.parametrize("kwargs,exc,match", [
    (dict(x0=[1.0, 2.0, 3.0]), ValueError, "x0"),
    (dict(x0=torch.zeros(3, 2, dtype=F64)), ValueError, "x0"),
    (dict(x0=[1.0, 2.0], kr1=torch.ones(3, dtype=F64)), ValueError, "kr1"),
    (dict(x0=[1.0, 2.0], kr1=math.nan), ValueError, "kr1"),
    (dict(x0=[1.0, 2.0], color=1.0), TypeError, "color"),
])
def test_bad_plant_arguments(kwargs, exc, match):
    params = dict(CSTRPlant.nominal)
    params.update({k: v for k, v in kwargs.items() if k != "x0"})
    with pytest.raises(exc, match=match):
        CSTRPlant(batch=2, x0=kwargs["x0"], **params)


def test_chain_order_validated():
    with pytest.raises(ValueError, match="order"):
        ChainBenchmarkPlant(1, batch=1)
