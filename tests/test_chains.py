"""The chain benchmark's study declarations (issue 15 item 2): a population rule, tune ranges for order n and
a margin grid on every chain ExampleSpec, the best set the search found, and Examples 1 and 2 untouched.

The population is checked against its rule by hand (plant 0 nominal, |b| within +-20 %, both polarities
among 64 plants, tau within [0.5, 1.5] x 0.05); the tune ranges against the parameters the order-n proposed
design reads (every C_i, pi_i, gamma_i of the order, nothing of another order); the best set by building it
and running a few steps next to the defaults (it changes the loop: the metrics differ).
"""

from __future__ import annotations

import pytest
import torch

import torch_adaptive as ta
from torch_adaptive.design._examples import CHAIN_BEST_FOUND, CHAIN_POPULATION, EXAMPLE1, EXAMPLE2
from torch_adaptive.design._population import POPULATIONS, population_spec
from torch_adaptive.studies._tuning import design_parameters, search_space


@pytest.mark.parametrize("order", [2, 3, 4, 5])
def test_chain_declares_population_ranges_and_grid(order):
    spec = ta.get_example(f"chain{order}")
    assert population_spec(spec) is CHAIN_POPULATION
    space = search_space(spec)
    steps = [f"C_{i}" for i in range(1, order + 1)] + [f"pi_{i}" for i in range(2, order + 1)] \
        + [f"gamma_{i}" for i in range(1, order + 1)]
    assert set(steps) <= set(space)
    assert not {f"C_{order + 1}", f"gamma_{order + 1}"} & set(space)
    assert set(space) <= set(spec.defaults())
    # the proposed design reads every step's C_i, pi_i, gamma_i of the order: tune searches them all
    assert set(steps) <= set(design_parameters("proposed", spec))
    tau_scales, limits = spec.margin_grid
    assert tau_scales.count(":") == 2 and limits.count(":") == 2


def test_chain_population_follows_its_rule():
    spec = ta.get_example("chain3")
    plants = ta.sample_population("chain3", 64, 0, spec.defaults(), dt=0.0)
    nominal = spec.defaults()
    assert plants.iloc[0][["g", "b", "a", "dist", "x0_1", "tau"]].tolist() == [
        nominal[name] for name in ("g", "b", "a", "dist", "x0_1", "tau")]
    b = torch.tensor(plants["b"].to_numpy())
    assert bool(((b.abs() >= 0.8) & (b.abs() <= 1.2)).all())
    assert 10 < int((b < 0).sum()) < 54  # both polarities (a binomial(63, 1/2) draw)
    assert plants["tau"].between(0.025, 0.075).all()
    assert plants["x0_1"].between(0.0, 0.4).all()
    assert plants["g"].between(0.8, 1.2).all()  # g is scaled, not signed


def test_best_found_set_builds_and_moves_the_loop():
    found = dict(CHAIN_BEST_FOUND[3])
    pole = found.pop("pole")
    found.update({"k_1": 3 * pole, "k_2": 3 * pole**2, "k_3": pole**3})  # (s + p)^3
    runs = [ta.simulate(ta.build_example("chain3", overrides=over), 0.05, 5e-3, transient=0.0).metrics_frame()
            for over in ({}, found)]
    assert bool(runs[1]["bounded"].iloc[0])
    assert runs[0]["int_u2"].iloc[0] != runs[1]["int_u2"].iloc[0]


def test_paper_examples_untouched():
    """Examples 1 and 2 keep their rules and tables (the chain declarations are the chains' own)."""
    assert EXAMPLE1.population is POPULATIONS["example1"] and EXAMPLE2.population is POPULATIONS["example2"]
    assert EXAMPLE1.tuning_ranges is None and EXAMPLE2.tuning_ranges is None
    assert EXAMPLE1.params["k_1"] == 30.0 and EXAMPLE2.params["K"] == 45.0
