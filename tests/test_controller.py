"""The observer-based DSC controller (spec §3-§8): the last-surface identity of §5, the no_dsc closed
form of §8(b), initial conditions of §7, state layout of §6, state_dict / warm start, unknown
control directions (Remark 1)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from conftest import DT, cached_run

from torch_adaptive.control._controller import Measurements
from torch_adaptive.design._examples import build_example, get_example, resolve_parameters
from torch_adaptive.sim._simulate import simulate

F64 = torch.float64


def my_basis(z: torch.Tensor, lo: float, hi: float, width: float, q: int) -> torch.Tensor:
    """Independent Gaussian regressor: itertools.product centers (first input slowest), exp(-d^2/w^2)."""
    axis = np.linspace(lo, hi, q)
    centers = torch.tensor(list(itertools.product(axis, repeat=z.shape[1])), dtype=F64)
    return torch.exp(-((z[:, None, :] - centers[None]) ** 2).sum(-1) / width**2)


def params(example, **over):
    P = resolve_parameters(get_example(example), over)
    return P


def random_state(loop, seed, B):
    """A generic state near the initial one: plant/observer +-1, weights +-0.2, zeta in [-3, 3], ..."""
    gen = torch.Generator().manual_seed(seed)

    def rnd(*shape, lo=-1.0, hi=1.0):
        return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=F64)

    state = loop.pack()
    views = loop.unpack(state)  # views: in-place edits change ``state``
    n = loop.plant.order
    views["x"].add_(rnd(B, n))
    if "x_hat" in views:
        views["x_hat"].add_(rnd(B, n))
    for name in views:
        if name.startswith("w_"):
            views[name].add_(0.2 * rnd(*views[name].shape))
    views["zeta"].copy_(rnd(B, 1, lo=-3, hi=3))
    for name, lo, hi in (("sat_aux", -2, 2), ("delay_integral", 0, 2), ("zeta_last", -3, 3)):
        if name in views:
            views[name].copy_(rnd(B, 1, lo=lo, hi=hi))
    if "filtered_ctrl" in views:
        views["filtered_ctrl"].add_(rnd(*views["filtered_ctrl"].shape))
    return state, rnd


# ------------------------------------------------------------------------------------------------ §5 identity
IDENTITY_CASES = [(ex, v) for ex in ("example2", "example1", "chain3") for v in (
    "proposed", "no_dsc", "nussbaum_last_step", "no_delay_comp", "no_sat_comp", "no_lambda", "N_z2sin",
    "N_expcos", "no_sigma", "cross_z1sq", "exact_hdot", "CH_hatI") if not (ex == "chain3" and v == "cross_z1sq")]


def last_surface_gap(example, variant, B=6, seed=0, claimed=None):
    """zdot_n - (right-hand side of the variant's last-surface identity), at B random states.

    zdot_n = d z_n/dt by forward-mode AD of the library's z_n signal along the closed loop's own
    right-hand side, with ydot replaced by the observer's Xhatdot_1 (what every "known signal"
    derivative of the scheme uses, §8(b), (f5)); z_n depends on x only through y, so this is the
    exact time derivative along that field. The bracket [W_H^T Sdot_H I - W_S^T S_S] is formed
    independently: W_H^T Sdot_H by AD of Hhat along (y, Xhat) only, W_S^T S_S from my_basis.
    Identities (spec §5, §8):
      proposed, N_*, no_sigma, no_dsc:  zdot = -(C_n+3) z_n - c_prev + bracket
      exact_hdot:                       zdot = -(C_n+3) z_n - c_prev           (bracket computed exactly)
      cross_z1sq:                       c_prev = z_1^2 z_2
      no_sat_comp:                      ... + bracket + Hhat (u - v)
      no_lambda:                        ... + bracket + vartheta/(Hhat^2+vartheta) M + Hhat (u - v)
      nussbaum_last_step:               ... + bracket + beta_n + Hhat N(zeta_2) beta_n, beta_n = M + beta lambda
      no_delay_comp:                    ... + Hhat (u(t - tau) - u)  (no Hhat I in z_n, no bracket)
      CH_hatI:                          ... + bracket + (Wdot_H^T S_H - Hhat) I
    ``claimed`` evaluates another variant's identity instead (negative controls).
    """
    loop = build_example(example, variant, batch=B)
    P = params(example)
    n = loop.plant.order
    state, rnd = random_state(loop, seed, B)
    views = loop.unpack(state)
    t = torch.tensor(0.7, dtype=F64)
    u_del = rnd(B, lo=P["u_min"], hi=P["u_max"])
    dstate, sig = loop.evaluate(t, state, u_del)
    tangent = dstate.clone()
    tv = loop.unpack(tangent)
    tv["x"][:, 0] = tv["x_hat"][:, 0]  # ydot -> Xhatdot_1
    _, zdot = torch.func.jvp(lambda tt, st: loop.evaluate(tt, st, u_del)[1]["zn"], (t, state),
                             (torch.ones_like(t), tangent))

    def hhat_rate(keep):
        tan = torch.zeros_like(tangent)
        kv = loop.unpack(tan)
        for name in keep:
            kv[name].copy_(tv[name])
        return torch.func.jvp(lambda st: loop.evaluate(t, st, u_del)[1]["h_hat"], (state,), (tan,))[1]

    y, H, I, z, z1, M = views["x"][:, 0], sig["h_hat"], sig["I"], sig["zn"], sig["z1"], sig["M"]
    u, v = sig["u"], sig["v"]
    if "w_delay_comp" in views:
        psi = torch.cat([y[:, None], views["x_hat"][:, 1:n], H[:, None], I[:, None]], 1)  # R3
        ws = (views["w_delay_comp"] * my_basis(psi, P["lo"], P["hi"], P["width"], int(P["nodes_S"]))).sum(-1)
    else:
        ws = torch.zeros_like(y)
    bracket = hhat_rate(["x", "x_hat"]) * I - ws
    kind = claimed or variant
    if n == 2:
        c_prev = z1**2 * z if kind == "cross_z1sq" else z1
    else:  # z_{n-1} = Xhat_{n-1} - omega_{n-1} (omega from the filter state, or alpha_{n-2} for no_dsc)
        m = Measurements(t=t, y=y, u_delayed=u_del, taudot=torch.zeros_like(y), reference=loop.reference,
                         x=views["x"])
        c_prev = loop.controller.steps(t, y, views, m, n - 1).z[n - 1]
    base = -(P[f"C_{n}"] + 3) * z - c_prev
    if kind == "exact_hdot":
        rhs = base
    elif kind == "no_sat_comp":
        rhs = base + bracket + H * (u - v)
    elif kind == "no_lambda":
        rhs = base + bracket + P["vartheta"] / (H**2 + P["vartheta"]) * M + H * (u - v)
    elif kind == "nussbaum_last_step":
        beta_n = M + P["beta"] * sig["lambda"]
        rhs = base + bracket + beta_n + H * sig["nussbaum2"] * beta_n
    elif kind == "no_delay_comp":
        rhs = base + H * (u_del - u)
    elif kind == "CH_hatI":
        rhs = base + bracket + (hhat_rate(["w_input_gain"]) - H) * I
    else:
        rhs = base + bracket
    saturated = int((u != v).sum())
    return (zdot - rhs).abs().max().item(), zdot.abs().max().item(), saturated


@pytest.mark.parametrize("example,variant", IDENTITY_CASES)
def test_last_surface_identity_direct(example, variant):
    """The identity of spec §5 (and each variant's version of it) at random states, n = 2 and n = 3.

    Exact algebra: the gap is rounding only, measured <= 6e-12 against |zdot| ~ 20..6e4: tolerance
    1e-10 (1 + max |zdot|). At least one plant is saturated (u != v), where lambda's feedback acts.
    """
    gap, scale, saturated = last_surface_gap(example, variant)
    assert gap <= 1e-10 * (1 + scale), (gap, scale)
    assert saturated >= 1


@pytest.mark.parametrize("variant,claimed", [("CH_hatI", "proposed"), ("no_lambda", "proposed"),
                                             ("no_delay_comp", "proposed"), ("proposed", "exact_hdot"),
                                             ("nussbaum_last_step", "proposed")])
def test_last_surface_identity_is_discriminating(variant, claimed):
    """Negative controls: one variant's identity does not hold for another (gap >= 1e-3 |zdot|)."""
    gap, scale, _ = last_surface_gap("example2", variant, claimed=claimed)
    assert gap > 1e-3 * scale


def identity_gap_on_trajectory(variant):
    run = cached_run("example2", variant, 1.0, DT["example2"])
    zn, z1, t = run.series["zn"][:, 0].numpy(), run.series["z1"][:, 0].numpy(), run.t.numpy()
    zdot = (zn[2:] - zn[:-2]) / (2 * DT["example2"])  # central differences on the dt grid
    gap = np.abs(zdot + (5.0 + 3.0) * zn[1:-1] + z1[1:-1])  # C_2 = 5
    return gap, t[1:-1], zdot


def test_last_surface_identity_on_example2_trajectory():
    """Spec §5 reference numbers, exact_hdot on Example 2 (first minute, central differences of z_2):
    max |zdot_2 + (C_2+3) z_2 + z_1| = 1e-3 (2e-4 after t = 0.5) against max |zdot_2| = 22.8.
    Measured 9.95e-4 / 2.03e-4 / 22.78: the remainder is ydot - Xhatdot_1 in dS_H/dt and the O(dt^2)
    central difference. Bounds 1.5e-3 / 3e-4 and 22.8 +- 0.1."""
    gap, t, zdot = identity_gap_on_trajectory("exact_hdot")
    assert gap.max() < 1.5e-3
    assert gap[t > 0.5].max() < 3e-4
    assert np.abs(zdot).max() == pytest.approx(22.8, abs=0.1)


def test_last_surface_identity_on_chain3_trajectory():
    """n = 3 (chain3, exact_hdot, Xhat_1(0) = y(0) = 0.2), 0.3 s at dt = 1e-3, c_prev = z_2 from the recorded
    c_prev signal: |zdot_3 + (C_3+3) z_3 + z_2| measured 1.03e-2 (2.3e-3 after 0.1 s) against max |zdot_3| = 4.1
    (remainder: ydot - Xhatdot_1 in dS_H/dt, and the central difference). Bounds 2e-2 / 5e-3; without c_prev
    the gap is >= 10x larger (the identity is discriminating)."""
    r = simulate(build_example("chain3", "exact_hdot", overrides={"xhat0_1": 0.2}), 0.3, 1e-3, record_every=1e-3,
                 record=("zn", "c_prev"))
    zn, cp, t = r.series["zn"][:, 0].numpy(), r.series["c_prev"][:, 0].numpy(), r.t.numpy()
    zdot = (zn[2:] - zn[:-2]) / 2e-3
    gap = np.abs(zdot + (2.0 + 3.0) * zn[1:-1] + cp[1:-1])  # C_3 = 2
    assert gap.max() < 2e-2
    assert gap[t[1:-1] > 0.1].max() < 5e-3
    assert np.abs(zdot + 5.0 * zn[1:-1]).max() > 10 * gap.max()


def test_c_prev_signal_is_z2_for_order3():
    """The recorded c_prev of chain3 is z_2 = Xhat_2 - omega_2 (filter state), §5."""
    loop = build_example("chain3", batch=3)
    state, rnd = random_state(loop, 11, 3)
    s = loop.unpack(state)
    _, sig = loop.evaluate(torch.tensor(0.2, dtype=F64), state, rnd(3))
    assert torch.allclose(sig["c_prev"], s["x_hat"][:, 1] - s["filtered_ctrl"][:, 0], rtol=0, atol=1e-14)


def test_nominal_ws_network_leaves_its_approximation_error():
    """With the nominal W_S network the same gap is up to 1.2 (spec §5: W_S starts at 0 and barely adapts)."""
    gap, _, _ = identity_gap_on_trajectory("proposed")
    assert gap.max() == pytest.approx(1.2, abs=0.05)


# ------------------------------------------------------------------------------------------------ §8(b) no_dsc
@pytest.mark.parametrize("example", ["example1", "example2"])
def test_no_dsc_rate_equals_closed_form(example):
    """virtual_control_rate(1, ...) (forward-mode AD) == the closed form of spec §8(b), to 1e-10:

    alphadot_1 = N'(zeta) zetadot beta_1 + N(zeta) betadot_1
    betadot_1  = (C_1 + 5)(ydothat - ydot_r) + W_s1dot^T S_s1 + (W_s1^T dS_s1/dy) ydothat - yddot_r
    ydothat    = Xhat_2 + Fbarhat_1 + k_1 e_1,   dS_s1,j/dy = -2 (y - mu_j)/w^2 s_j
    Example 1 has y_r = cos t (ydot_r = -sin t, yddot_r = -cos t), Example 2 y_r = 1.15.
    W^0 = 0.0625 (exact in float32) so the comparison is not blurred by the float32 rounding of
    scalar parameters reported in test_scalar_parameters_keep_float64.
    """
    B = 8
    loop = build_example(example, "no_dsc", batch=B, overrides={"W0": 0.0625})
    P = params(example, W0=0.0625)
    state, rnd = random_state(loop, 3, B)
    s = loop.unpack(state)
    t = torch.tensor(1.3, dtype=F64)
    y = s["x"][:, 0]
    m = Measurements(t=t, y=y, u_delayed=rnd(B, lo=P["u_min"], hi=P["u_max"]), taudot=torch.zeros(B, dtype=F64),
                     reference=loop.reference, x=s["x"])
    rate = loop.controller.virtual_control_rate(1, t, y, s, m)

    tf = float(t)
    yr, ydr, yddr = ((math.cos(tf), -math.sin(tf), -math.cos(tf)) if example == "example1" else (1.15, 0.0, 0.0))
    lo, hi, w = P["lo"], P["hi"], P["width"]
    mu = torch.tensor(np.linspace(lo, hi, 4), dtype=F64)
    Ss1 = torch.exp(-((y[:, None] - mu) ** 2) / w**2)
    dSs1 = -2 * (y[:, None] - mu) / w**2 * Ss1
    S = my_basis(torch.stack([y, s["x_hat"][:, 1]], 1), lo, hi, w, 4)
    Ws1, W1, xh = s["w_step1"], s["w_obs_1"], s["x_hat"]
    z1 = y - yr
    beta1 = (P["C_1"] + 5) * z1 + (Ws1 * Ss1).sum(1) - ydr
    zeta = s["zeta"][:, 0]
    zetadot = z1 * beta1 / P["K"]
    Ws1dot = P["gamma_s1"] * z1[:, None] * Ss1 - P["sigma"] * (Ws1 - P["W0"])
    ydothat = xh[:, 1] + (W1 * S).sum(1) + P["k_1"] * (y - xh[:, 0])
    betadot1 = ((P["C_1"] + 5) * (ydothat - ydr) + (Ws1dot * Ss1).sum(1) + (Ws1 * dSs1).sum(1) * ydothat
                - yddr)
    N, dN = zeta**2 * torch.cos(zeta), 2 * zeta * torch.cos(zeta) - zeta**2 * torch.sin(zeta)
    closed = dN * zetadot * beta1 + N * betadot1
    assert torch.allclose(rate, closed, rtol=1e-10, atol=1e-10)
    assert closed.abs().max() > 1.0  # a non-trivial rate


def test_no_dsc_surface_uses_alpha1():
    """no_dsc has no filter state: omega_2 := alpha_1 in z_2 = Xhat_2 - alpha_1 - lambda + Hhat I (§8(b));
    that omegadot_2 := alphadot_1 enters M is covered by the identity test above."""
    loop = build_example("example1", "no_dsc", batch=4)
    state, rnd = random_state(loop, 5, 4)
    s = loop.unpack(state)
    t = torch.tensor(0.4, dtype=F64)
    _, sig = loop.evaluate(t, state, rnd(4, lo=-10, hi=10))
    y = s["x"][:, 0]
    m = Measurements(t=t, y=y, u_delayed=torch.zeros(4, dtype=F64), taudot=torch.zeros(4, dtype=F64),
                     reference=loop.reference, x=s["x"])
    alpha1 = loop.controller.steps(t, y, s, m, 1).alpha[1]
    expected = s["x_hat"][:, 1] - alpha1 - s["sat_aux"][:, 0] + sig["h_hat"] * s["delay_integral"][:, 0]
    assert torch.allclose(sig["zn"], expected, rtol=1e-13, atol=1e-13)
    assert "filtered_ctrl" not in s


# ------------------------------------------------------------------------------------------------ §6, §7
@pytest.mark.parametrize("variant,size", [("proposed", 316), ("nussbaum_last_step", 317), ("multi_nussbaum", 25)])
def test_state_sizes_of_spec_section6(variant, size):
    """§6: 2 + 2 + 16 + 16 + 16 + 4 + 256 + 1 + 1 + 1 + 1 = 316; +1 for zeta_2; the comparator has 25."""
    assert build_example("example2", variant).state_size == size


def test_initial_conditions_example2():
    """§11.2: x(0), Xhat(0), W(0) every element equal, zeta = lambda = I = 0, omega_2(0) = alpha_1(0) = 0."""
    s = (lambda lp: lp.unpack(lp.pack()))(build_example("example2"))
    assert s["x"].tolist() == [[3.10, 5.05]] and s["x_hat"].tolist() == [[2.10, 2.65]]
    for name, value, size in (("w_step1", 0.1, 4), ("w_obs_1", 0.13, 16), ("w_obs_2", 0.13, 16),
                              ("w_input_gain", 0.5, 16), ("w_delay_comp", 0.0, 256)):
        assert s[name].shape == (1, size) and s[name].eq(value).all(), name
    for name in ("zeta", "sat_aux", "delay_integral", "filtered_ctrl"):
        assert s[name].tolist() == [[0.0]], name


def test_filter_initialised_with_alpha1_when_zeta0_nonzero():
    """§7 / R16: omega_2(0) = alpha_1(0) = N(zeta0) beta_1(0), here by hand with zeta(0) = 1 (Example 1,
    y(0) = 1.5, y_r(0) = 1, ydot_r(0) = 0)."""
    loop = build_example("example1", overrides={"zeta0": 1.0})
    s = loop.unpack(loop.pack())
    S_s1 = np.exp(-((1.5 - np.linspace(-10, 10, 4)) ** 2) / 64)
    beta1 = (2.4 + 5) * (1.5 - 1.0) + 0.1 * S_s1.sum() - 0.0
    assert s["filtered_ctrl"].item() == pytest.approx(math.cos(1.0) * beta1, rel=1e-13)


def test_filters_initialised_sequentially_order3():
    """chain3, zeta(0) = 1, Xhat(0) = [0.1, 0.4, -0.2]: omega_2(0) = alpha_1(0); then with omegadot_2(0) = 0,
    z_2 = Xhat_2 - omega_2, omega_3(0) = alpha_2(0) = -(C_2+2) z_2 - z_2 z_1^2 - Fhat_2 - k_2 e_1 (§4, §7)."""
    over = {"zeta0": 1.0, "xhat0_1": 0.1, "xhat0_2": 0.4, "xhat0_3": -0.2}
    loop = build_example("chain3", overrides=over)
    P = params("chain3", **over)
    s = loop.unpack(loop.pack())
    y, yr, ydr = 0.2, 0.0, 0.25  # y_r = 0.5 sin(0.5 t)
    mu = np.linspace(P["lo"], P["hi"], 4)
    beta1 = (P["C_1"] + 5) * (y - yr) + P["W_s1_0"] * np.exp(-((y - mu) ** 2) / P["width"] ** 2).sum() - ydr
    alpha1 = math.cos(1.0) * beta1
    z1, z2 = y - yr, 0.4 - alpha1
    S2 = my_basis(torch.tensor([[y, 0.4]], dtype=F64), P["lo"], P["hi"], P["width"], 4)
    fhat2 = P["W_f_0"] * S2.sum().item()
    alpha2 = -(P["C_2"] + 2) * z2 - z2 * z1**2 - fhat2 - P["k_2"] * (y - 0.1)
    assert s["filtered_ctrl"][0].tolist() == pytest.approx([alpha1, alpha2], rel=1e-12)


@pytest.mark.parametrize("name,value", [("W0", 0.08), ("u_pre", 0.1), ("width", 6.1)])
def test_scalar_parameters_keep_float64(name, value):
    """Grid / reference-weight scalars stay float64 (they were once rounded through float32: W0 = 0.08 became
    0.07999999821186066, which moved the trajectories by ~1e-8 relative against tests/reference)."""
    loop = build_example("example2", overrides={name: value})
    got = {"W0": lambda: loop.controller.weights_ref, "u_pre": lambda: loop.history,
           "width": lambda: loop.controller.observer.regressors["2"].width}[name]()
    assert got == value


# ------------------------------------------------------------------------------------------------ state_dict
def test_state_dict_round_trip_and_continuation():
    """state_dict after a run, loaded into a fresh build: same packed state (bitwise) and the two loops'
    next runs are bit-identical."""
    loop = build_example("example2", batch=2, overrides={"kr1": torch.tensor([0.428, 0.5], dtype=F64)})
    simulate(loop, 0.1, 2e-3, record_every=None)
    fresh = build_example("example2", batch=2, overrides={"kr1": torch.tensor([0.428, 0.5], dtype=F64)})
    assert not torch.equal(fresh.pack(), loop.pack())
    fresh.load_state_dict(loop.state_dict())
    assert torch.equal(fresh.pack(), loop.pack())
    a = simulate(loop, 0.1, 2e-3, record_every=0.02)
    b = simulate(fresh, 0.1, 2e-3, record_every=0.02)
    assert torch.equal(a.final_state, b.final_state)
    for name in a.series:
        assert torch.equal(a.series[name], b.series[name]), name


def warm_vs_one_run(example, t1, t2, dt, **over):
    """One run of T1 + T2 against: run T1, state_dict into a fresh build, run T2 there."""
    one = simulate(build_example(example, overrides=over), t1 + t2, dt, record_every=dt)
    loop = build_example(example, overrides=over)
    first = simulate(loop, t1, dt, record_every=dt)
    fresh = build_example(example, overrides=over)
    fresh.load_state_dict(loop.state_dict())
    second = simulate(fresh, t2, dt, record_every=dt)
    k1 = round(t1 / dt)
    return one, first, second, k1


@pytest.mark.parametrize("example,t1,t2,dt,why", [
    # u > 0 from t ~ 0.33 min: the queue at T1 holds controls != u_pre, read by the second leg from t = 0.51 on
    ("example2", 0.4, 0.2, 2e-3, "queue"),
    # y_r = cos t, the disturbances sin(t/3), cos(t/6) and u(0) = -10 != u_pre: needs the clock and the queue
    ("example1", 0.15, 0.05, 1e-3, "queue and clock"),
])
def test_warm_start_continues_the_trajectory(example, t1, t2, dt, why):
    """simulate T1, save state_dict, load it into a fresh build, simulate T2 == one run of T1 + T2 (1e-12):
    the committed state carries the plant/controller states, the clock and the delay queue."""
    one, first, second, k1 = warm_vs_one_run(example, t1, t2, dt)
    assert second.t[0].item() == pytest.approx(t1, abs=1e-12)  # the clock continues
    assert torch.allclose(second.t, one.t[k1:], rtol=0, atol=1e-12)
    assert torch.allclose(second.final_state, one.final_state, rtol=1e-12, atol=1e-12)
    for name in ("y", "u", "v", "zeta", "lambda", "x_hat"):
        assert torch.allclose(second.series[name], one.series[name][k1:], rtol=1e-12, atol=1e-12), name
    k_tau = round(build_example(example).delay.max_delay / dt)
    history = one.series["u"][max(k1 - k_tau, 0): k1 + 1]
    assert (history - 0.0).abs().max() > 0.1  # the queue at T1 is not u_pre = 0: the test needs it carried


def test_warm_start_equals_one_run_example2_early():
    """Example 2, T1 = T2 = 0.3 min, where u = 0 = u_pre on [0, 0.3] (§12: the input sits at its lower limit)."""
    one, first, second, k1 = warm_vs_one_run("example2", 0.3, 0.3, 2e-3)
    assert one.series["u"][: k1 + 1].abs().max() == 0.0
    assert one.series["u"][k1:].abs().max() > 0.5  # the second leg does act
    assert torch.allclose(second.final_state, one.final_state, rtol=1e-12, atol=1e-12)


def test_reset_forgets_clock_and_history():
    """reset() returns to t = 0, the initial states and u = u_pre history: a rerun equals a fresh run bitwise."""
    loop = build_example("example1")
    simulate(loop, 0.05, 1e-3, record_every=None)
    loop.reset()
    again = simulate(loop, 0.05, 1e-3, record_every=0.01)
    fresh = simulate(build_example("example1"), 0.05, 1e-3, record_every=0.01)
    assert again.t[0].item() == 0.0
    assert torch.equal(again.final_state, fresh.final_state)
    assert torch.equal(again.series["u"], fresh.series["u"])


def test_commit_false_keeps_the_clock():
    loop = build_example("example2")
    simulate(loop, 0.01, 2e-3, record_every=None, commit=False)
    r = simulate(loop, 0.01, 2e-3, record_every=None)
    assert r.t[0].item() == 0.0


def test_warm_start_with_another_step_is_rejected():
    """The carried delay history is on the dt grid of the first run: another dt raises, naming dt."""
    loop = build_example("example2")
    simulate(loop, 0.02, 2e-3, record_every=None)
    before = loop.pack().clone()
    with pytest.raises(ValueError, match="dt"):
        simulate(loop, 0.02, 1e-3, record_every=None)
    assert torch.equal(loop.pack(), before)


# ------------------------------------------------------------------------------------------------ Remark 1
SIGNS = dict(g1=torch.tensor([0.3, -0.3, 0.3, -0.3], dtype=F64), b2=torch.tensor([7.0, 7.0, -7.0, -7.0], dtype=F64))


def test_opposite_control_directions_same_controller():
    """Example 1 with g_1 = -0.3 and/or b_2 = -7: the controller is built without the signs (its buffers and
    states are identical to the nominal one's), runs, and stays bounded over 0.5 s; X = x / prod g."""
    nominal = build_example("example1", batch=4)
    flipped = build_example("example1", batch=4, overrides=SIGNS)
    ctrl_a, ctrl_b = nominal.controller.state_dict(), flipped.controller.state_dict()
    assert ctrl_a.keys() == ctrl_b.keys() and all(torch.equal(ctrl_a[k], ctrl_b[k]) for k in ctrl_a)
    r = simulate(flipped, 0.5, 1e-3, record_every=0.01, record=("y", "u", "x", "X", "x_hat"))
    assert r.bounded.all()
    assert torch.isfinite(r.final_state).all() and r.final_state.abs().max() < 100
    assert r.series["u"].abs().max() > 1.0  # the controller acts
    x, X = r.series["x"], r.series["X"]
    assert torch.equal(X[..., 0], x[..., 0])
    assert torch.equal(X[..., 1], x[..., 1] / torch.sign(SIGNS["b2"]))  # X_2 = x_2 / g_2, g_2 = sign(b_2)
    # the plant does see the signs: the four trajectories differ
    assert (r.series["y"][-1] - r.series["y"][-1, 0]).abs()[1:].min() > 1e-3


def test_observer_error_uses_transformed_state():
    """obs_err = max_i |X_i - Xhat_i| with X the transformed state (not x), for b_2 = -7."""
    loop = build_example("example1", overrides={"b2": -7.0})
    state = loop.pack()
    _, sig = loop.evaluate(torch.tensor(0.0, dtype=F64), state, torch.zeros(1, dtype=F64))
    X = torch.tensor([[1.5, -1.0]], dtype=F64)  # x(0) = [1.5, 1], X_2 = x_2 / sign(b_2)
    assert torch.equal(sig["X"], X)
    assert sig["obs_err"].item() == pytest.approx((X - torch.tensor([[0.0, 0.0]], dtype=F64)).abs().max().item())
