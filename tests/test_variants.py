"""Variants of spec §8: the list, the parts each one swaps, that each runs (both examples; every variant
defined for n >= 3 on chain3), and that per-plant parameters in one batch equal separate runs."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import DT, cached_run, short_horizon

from torch_adaptive.design._examples import build_example
from torch_adaptive.design._variants import ROW_LABELS, VARIANTS
from torch_adaptive.sim._simulate import simulate

F64 = torch.float64
SPEC_VARIANTS = ("proposed", "no_dsc", "multi_nussbaum", "nussbaum_last_step", "no_delay_comp", "no_sat_comp",
                 "no_lambda", "N_z2sin", "N_expcos", "no_sigma", "cross_z1sq", "exact_hdot", "CH_hatI")


def test_variant_names_are_the_spec_list():
    """§8: 'the one list; names are normative'."""
    assert tuple(VARIANTS) == SPEC_VARIANTS
    assert ROW_LABELS["proposed"] == "a" and ROW_LABELS["nussbaum_last_step"] == "c2" and ROW_LABELS["CH_hatI"] == "f6"


def states(variant, example="example2"):
    return dict(build_example(example, variant).state_layout())


@pytest.mark.parametrize("variant,present,absent", [
    ("proposed", {"filtered_ctrl", "sat_aux", "w_delay_comp", "delay_integral", "zeta"}, {"zeta_last", "zetas"}),
    ("no_dsc", {"sat_aux", "w_delay_comp"}, {"filtered_ctrl"}),  # (b): no filter state
    ("multi_nussbaum", {"zetas", "w_step1", "w_sf_2", "filtered_ctrl"},
     {"x_hat", "sat_aux", "delay_integral", "w_input_gain"}),  # (c): no observer, lambda, I
    ("nussbaum_last_step", {"zeta_last", "sat_aux"}, set()),  # (c2): second Nussbaum state
    ("no_delay_comp", {"delay_integral"}, {"w_delay_comp"}),  # (d): I still reported, W_S not adapted
    ("no_lambda", {"w_delay_comp"}, {"sat_aux"}),  # (e2)
    ("exact_hdot", {"delay_integral"}, {"w_delay_comp"}),  # (f5): W_S dropped
])
def test_variant_state_layout(variant, present, absent):
    names = set(states(variant))
    assert present <= names, present - names
    assert not (absent & names), absent & names


def test_no_sigma_forces_sigma_zero():
    """(f3): sigma = 0 in every law whatever the user sets."""
    loop = build_example("example2", "no_sigma", overrides={"sigma": 5.0})
    assert loop.controller.leak.tolist() == [0.0]
    assert loop.controller.delay_comp.residual.leak.tolist() == [0.0]  # the W_S law (74)
    assert loop.controller.leak_step1.tolist() == [0.0]  # the W_s1 law (42)
    assert build_example("example2", overrides={"sigma": 5.0}).controller.leak.tolist() == [5.0]


@pytest.mark.parametrize("variant,name", [("N_z2sin", "z2sin"), ("N_expcos", "expcos"), ("proposed", "z2cos")])
def test_nussbaum_choice(variant, name):
    assert build_example("example1", variant).controller.nussbaum.name == name


CASES = [(ex, v) for ex in ("example2", "example1") for v in SPEC_VARIANTS]


@pytest.mark.parametrize("example,variant", CASES)
def test_every_variant_runs_on_both_examples(example, variant):
    """Short horizon (the runs of the reference comparison): bounded, every recorded signal finite, the
    structural outputs of §8(c)/(e2) hold (lambda = 0 without a lambda system; multi_nussbaum reports
    Xhat := X and Hhat := 0; a second Nussbaum state only where the variant has one)."""
    run = cached_run(example, variant, short_horizon(example, variant), DT[example])
    assert bool(run.bounded.all())
    for name, series in run.series.items():
        assert torch.isfinite(series).all(), name
    assert math.isfinite(run.metrics["rms_z1_late"].item())
    lam = run.series["lambda"]
    if variant in ("no_lambda", "multi_nussbaum"):
        assert lam.abs().max() == 0
    else:
        assert lam.abs().max() > 0
    if variant == "multi_nussbaum":
        assert run.series["h_hat"].abs().max() == 0
        assert torch.equal(run.series["x_hat"], run.series["x"])  # G_2 > 0 in both examples: X = x
    has_second = variant in ("nussbaum_last_step", "multi_nussbaum")
    assert ("zeta2" in run.series) == has_second
    assert ("nussbaum2" in run.series) == has_second


CHAIN3_VARIANTS = [v for v in SPEC_VARIANTS if v != "cross_z1sq"]


@pytest.mark.parametrize("variant", CHAIN3_VARIANTS)
def test_every_order3_variant_runs_on_chain3(variant):
    """Every variant the spec defines for n >= 3 runs on chain3: finite and bounded over 0.05 s (no_dsc:
    3 steps, its nested forward-mode AD costs ~0.4 s a step); the W_S network has 4^5 = 1024 nodes (§2).
    nussbaum_last_step runs with K_2 = 20 (at chain3's default K_2 = 2 it diverges, see below)."""
    T = 0.003 if variant == "no_dsc" else 0.05
    loop = build_example("chain3", variant, overrides={"K_2": 20.0} if variant == "nussbaum_last_step" else None)
    r = simulate(loop, T, 1e-3, record_every=1e-3)
    assert bool(r.bounded.all())
    assert torch.isfinite(r.final_state).all()
    for name, series in r.series.items():
        assert torch.isfinite(series).all(), name
    assert r.series["u"].abs().max() > 0
    layout = dict(loop.state_layout())
    if "w_delay_comp" in layout:
        assert layout["w_delay_comp"] == 4**5
    if variant != "multi_nussbaum":
        assert layout["x_hat"] == 3


def test_nussbaum_last_step_chain3_default_diverges_gracefully():
    """At chain3's K_2 = 2, z_3(0) ~ 22 drives zeta_2 through N's sign changes (|v| ~ 2e8 by t = 0.01 s):
    the plant is flagged at t = 0.01 and frozen at a finite state; the run completes."""
    r = simulate(build_example("chain3", "nussbaum_last_step"), 0.05, 1e-3, record_every=1e-3)
    assert not bool(r.bounded.item())
    assert r.t_div.item() == pytest.approx(0.01, abs=1e-12)
    assert torch.isfinite(r.final_state).all() and r.final_state.abs().max() <= 1e6
    assert math.isnan(r.metrics["rms_z1_late"].item())  # no samples after the divergence (late window t >= 0.0375)


def test_cross_z1sq_is_defined_for_n2_only():
    with pytest.raises(ValueError, match="variant"):
        build_example("chain3", "cross_z1sq")


@pytest.mark.parametrize("variant,over", [
    ("nussbaum_last_step", {"K_2": torch.tensor([4.0, 1.0, 20.0], dtype=F64)}),
    ("multi_nussbaum", {"K_2": torch.tensor([4.0, 1.0, 20.0], dtype=F64), "C_2": torch.tensor([3.0, 1.0, 6.0],
                                                                                             dtype=F64)}),
    ("proposed", {"vartheta": torch.tensor([0.19, 1.0, 0.05], dtype=F64), "g1": torch.tensor([0.3, -0.3, 0.5],
                                                                                            dtype=F64)}),
])
def test_per_plant_parameters_equal_separate_runs(variant, over):
    """Example 1, 0.1 s: plant i of a batch with per-plant parameters == the solo run with its values (1e-12)."""
    batch = simulate(build_example("example1", variant, batch=3, overrides=over), 0.1, 1e-3, record_every=0.01)
    for i in range(3):
        solo = simulate(build_example("example1", variant, overrides={k: v[i].item() for k, v in over.items()}),
                        0.1, 1e-3, record_every=0.01)
        for name in batch.series:
            assert torch.allclose(batch.series[name][:, i], solo.series[name][:, 0], rtol=1e-12, atol=1e-12), name
        assert torch.allclose(batch.final_state[i], solo.final_state[0], rtol=1e-12, atol=1e-12)
    assert (batch.final_state[1] - batch.final_state[0]).abs().max() > 1e-6  # the parameters matter
