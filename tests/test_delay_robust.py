"""The delay-robust step 1 (docs/delay_robust_design.md, torch_adaptive/control/_delay_robust.py), against
independent checks: a hand computation of one evaluation of the new law, the freeze rule and the clipped
gain on hand-made cases, the exact reduction to ``proposed`` with every new part off, the unsaturated case
where the freeze rule never acts, and the small-delay limit, where the new step 1 approaches the paper's
at the rate of tau (first order: the preview and the lead are rho tau long)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from torch_adaptive.control._controller import Measurements
from torch_adaptive.control._delay_robust import FREEZE_RULES, DelayRobustController, clipped_gain, freeze_mask
from torch_adaptive.design._examples import build_example
from torch_adaptive.design._variants import DELAY_ROBUST, DESIGNS, EXTENSIONS, VARIANTS, design_of
from torch_adaptive.sim._simulate import simulate

F64 = torch.float64
DT = 5e-3
# every new part off: no preview, no lead, the +5 of (39), a bound no N reaches, no freeze
# the new parameters are table parameters (examples._COMMON): every part off by overrides, the freeze by the design
OFF = replace(DELAY_ROBUST, freeze="none")
OFF_PARAMS = dict(rho=0.0, rho_r=0.0, c_0=5.0, kappa=1e300)
SIGNALS = ("y", "u", "v", "zeta", "lambda", "z1", "x_hat", "h_hat", "I", "nussbaum")


def run(example, design, T, overrides=None, dt=DT):
    loop = build_example(example, design, overrides=overrides)
    return simulate(loop, T, dt, path="fused", record_every=dt, progress=False, workers=1)


def test_registered_beside_the_spec_list():
    """A registered design, not one of spec §8's normative variants (their list stays as it is)."""
    assert "delay_robust" in EXTENSIONS and "delay_robust" in DESIGNS and "delay_robust" not in VARIANTS
    assert design_of("delay_robust") is DELAY_ROBUST
    loop = build_example("example1", "delay_robust")
    assert isinstance(loop.controller, DelayRobustController)
    assert dict(loop.state_layout()) == dict(build_example("example1", "proposed").state_layout())  # no new states
    with pytest.raises(ValueError, match="defined for n in"):
        build_example("chain3", "delay_robust")


def test_clipped_gain_by_hand():
    n = torch.tensor([-9.0, -2.0, 0.0, 1.5, 4.0], dtype=F64)
    assert clipped_gain(n, torch.tensor(3.0, dtype=F64)).tolist() == [-3.0, -2.0, 0.0, 1.5, 3.0]


def test_freeze_rule_by_hand():
    """chi = 0 only when saturated (u != v) and z_1 (d/dt error) < 0 (error already decreasing)."""
    z = torch.tensor([0.5, 0.5, 0.5, -0.5, 0.5], dtype=F64)
    rate = torch.tensor([-1.0, 1.0, -1.0, -1.0, 0.0], dtype=F64)
    u = torch.tensor([10.0, 10.0, 3.0, -10.0, 10.0], dtype=F64)
    v = torch.tensor([12.0, 12.0, 3.0, -11.0, 12.0], dtype=F64)
    assert freeze_mask("saturated_decreasing", z, rate, u, v).tolist() == [0.0, 1.0, 1.0, 1.0, 1.0]
    assert freeze_mask("saturated", z, rate, u, v).tolist() == [0.0, 0.0, 1.0, 0.0, 0.0]
    assert freeze_mask("none", z, rate, u, v).tolist() == [1.0] * 5
    with pytest.raises(ValueError, match="freeze"):
        freeze_mask("sometimes", z, rate, u, v)
    assert FREEZE_RULES == ("none", "saturated", "saturated_decreasing")


def test_one_evaluation_by_hand():
    """Step 1 at a hand-made state, recomputed from the definitions with plain floats.

    zhat_1 = y + rho tau Xhatdot_1 - cos(t + rho_r tau), Xhatdot_1 = Xhat_2 + W_1^T S + k_1 (y - Xhat_1);
    beta_1 = (C_1 + c_0) zhat_1 + W_s1^T S_s1 + sin(t + rho_r tau); Nbar = clip(zeta^2 cos zeta, +-kappa /
    (tau (C_1 + c_0))); alpha_1 = Nbar beta_1; zetadot = chi zhat_1 beta_1 / K.
    """
    extras = dict(rho=0.6, rho_r=1.0, c_0=0.0, kappa=1.0)
    loop = build_example("example1", DELAY_ROBUST, overrides=extras)
    ctrl = loop.controller
    s = loop.unpack(loop.pack())
    s = {k: v.clone() for k, v in s.items()}
    s["x"][:] = torch.tensor([[0.4, -1.2]], dtype=F64)
    s["x_hat"][:] = torch.tensor([[0.3, 2.0]], dtype=F64)
    s["zeta"][:] = 2.9  # N(2.9) = -8.14: beyond the bound, so the clip acts
    t, tau, C1, K, k1 = 1.3, 0.35, 2.4, 4.0, 30.0
    m = Measurements(t=torch.tensor(t, dtype=F64), y=s["x"][:, 0], u_delayed=torch.tensor([2.0], dtype=F64),
                     taudot=torch.zeros(1, dtype=F64), reference=loop.reference, x=s["x"])
    ctx = ctrl.steps(m.t, m.y, s, m, 1)
    # by hand: the 16-node regressor S([y, Xhat_2]) and the 4-node S_s1(y), widths 8 on linspace(-10, 10, 4)
    centers = [-10.0 + 20.0 * j / 3 for j in range(4)]
    y, xh1, xh2 = 0.4, 0.3, 2.0
    s16 = [math.exp(-((y - a) ** 2 + (xh2 - b) ** 2) / 64.0) for a in centers for b in centers]
    s4 = [math.exp(-((y - a) ** 2) / 64.0) for a in centers]
    f1_bar = 0.13 * sum(s16)  # W_1(0) = 0.13, every element
    y_dot_hat = xh2 + f1_bar + k1 * (y - xh1)
    z1_hat = y + 0.6 * tau * y_dot_hat - math.cos(t + tau)
    beta1 = C1 * z1_hat + 0.1 * sum(s4) + math.sin(t + tau)  # W_s1(0) = 0.1; -ydot_r = +sin
    nbar = 1.0 / (tau * C1)
    gain = max(-nbar, min(nbar, 2.9**2 * math.cos(2.9)))
    assert gain == -nbar
    assert ctx.z[1].item() == pytest.approx(z1_hat, rel=1e-13)
    assert ctx.nussbaum_gain.item() == pytest.approx(gain, rel=1e-13)
    assert ctx.alpha[1].item() == pytest.approx(gain * beta1, rel=1e-12)
    assert ctx.zeta_dot.item() == pytest.approx(z1_hat * beta1 / K, rel=1e-12)
    # the whole law: zetadot with the freeze, the tracking error reported as y - y_r(t)
    derivs, signals = ctrl.evaluate(m, s)
    saturated = signals["u"].item() != signals["v"].item()
    chi = 0.0 if saturated and z1_hat * (y_dot_hat + math.sin(t + tau)) < 0 else 1.0
    assert signals["chi"].item() == chi
    assert derivs["zeta"].item() == pytest.approx(chi * z1_hat * beta1 / K, rel=1e-12)
    assert signals["z1"].item() == pytest.approx(y - math.cos(t), rel=1e-14)
    assert signals["z1_hat"].item() == pytest.approx(z1_hat, rel=1e-13)


@pytest.mark.parametrize("example,T", [("example1", 1.0), ("example2", 2.0)])
def test_every_part_off_is_the_paper_design(example, T):
    """rho = rho_r = 0, c_0 = 5, kappa out of reach, no freeze: the trajectories of ``proposed`` exactly."""
    a, b = run(example, "proposed", T), run(example, OFF, T, OFF_PARAMS)
    for name in SIGNALS:
        assert (a.series[name] - b.series[name]).abs().max().item() <= 1e-12, name


def test_freeze_never_acts_unsaturated():
    """With u never saturated (|u| <= 1000 on Example 1, first second) chi = 1 throughout, so the freeze rule
    changes nothing: the delay-robust design with and without it agree exactly."""
    wide = dict(u_min=-1000.0, u_max=1000.0)
    on = run("example1", "delay_robust", 1.0, wide)
    off = run("example1", replace(DELAY_ROBUST, freeze="none"), 1.0, wide)
    assert (on.series["u"] == on.series["v"]).all()
    for name in SIGNALS:
        assert torch.equal(on.series[name], off.series[name]), name


def test_small_delay_limit_is_first_order_in_tau():
    """Unsaturated, c_0 = 5 and kappa out of reach: the new step 1 differs from (39) only by the preview
    and the lead, both rho tau long, so the gap to ``proposed`` vanishes at least like tau (ratio <= ~1/2 per
    halving; measured 0.0139, 0.0038, 0.0014 for tau = 0.04, 0.02, 0.01: between first and second order).

    dt = 2e-3 (tau = 0.01 is 5 steps): the gaps are those at dt = 1e-3 within 1 % (ratios 0.272, 0.361 against
    0.273, 0.362), so the step's own error does not enter the ratios; half the steps of dt = 1e-3 (13 -> 6 s)."""
    wide = dict(u_min=-1000.0, u_max=1000.0)
    lead_only = dict(rho=1.0, rho_r=1.0, c_0=5.0, kappa=1e300)
    gaps = []
    for tau in (0.04, 0.02, 0.01):
        over = dict(wide, tau=tau)
        a = run("example1", "proposed", 0.5, over, dt=2e-3)
        b = run("example1", DELAY_ROBUST, 0.5, dict(over, **lead_only), dt=2e-3)
        gaps.append((a.series["y"] - b.series["y"]).abs().max().item())
    assert gaps[0] > gaps[1] > gaps[2] > 0
    for big, small in zip(gaps, gaps[1:]):
        assert 0.15 < small / big < 0.6, gaps  # at least first order (0.5), not yet exact (0)
