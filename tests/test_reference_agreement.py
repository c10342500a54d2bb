"""Agreement with the independent numpy implementation of the spec (tests/reference/spec_reference.py).

Both implement §7 exactly (RK4 3/8 rule, queue at grid points with linear interpolation, the "interp"
reading before t = 0), so they should agree to rounding. The brief's tolerance is 1e-6 relative (it was
measured at <= 3e-8 while the library rounded W^0 = 0.08 through float32, see
test_controller.py::test_scalar_parameters_keep_float64); test_agrees_to_rounding_* holds the
implementations to 1e-12 where W^0 = 0.0625 is exact in either precision, so that check does not depend
on that fix.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DT, cached_reference, cached_run, short_horizon
from reference.spec_reference import VARIANTS as REFERENCE_VARIANTS
from reference.spec_reference import simulate_reference

from torch_adaptive.design._examples import build_example
from torch_adaptive.design._variants import VARIANTS
from torch_adaptive.sim._simulate import simulate

# library signal -> reference key
PAIRS = {"y": "y", "u": "u", "zeta": "zeta", "lambda": "lambda", "v": "v", "x_hat": "xhat", "zn": "z2",
         "I": "I", "h_hat": "hhat", "nussbaum": "nussbaum", "x": "x"}
FLOOR = 1e-3  # relative to max(max |ref|, 1e-3): signals that stay ~0 are compared absolutely at 1e-9


def rel_err(lib, ref):
    return np.abs(lib - ref).max() / max(np.abs(ref).max(), FLOOR)


def test_both_implement_the_same_variant_list():
    assert tuple(VARIANTS) == tuple(REFERENCE_VARIANTS)


CASES = [(ex, v) for ex in ("example2", "example1") for v in REFERENCE_VARIANTS]


@pytest.mark.parametrize("example,variant", CASES)
def test_agrees_with_reference(example, variant):
    """Every variant on Example 2 (T = 1 min) and Example 1 (T = 0.5 s); no_dsc 0.2 min / 0.1 s (~10x the
    cost a step). y, u, zeta, lambda (and v, Xhat, z_n, I, Hhat, N(zeta), x) within 1e-6 relative."""
    T, dt = short_horizon(example, variant), DT[example]
    lib = cached_run(example, variant, T, dt)
    ref = cached_reference(example, variant, T, dt)
    assert math.isnan(float(ref["diverged_at"])) and bool(lib.bounded.all())
    assert np.allclose(lib.t.numpy(), ref["t"], rtol=0, atol=1e-12)
    for name, key in PAIRS.items():
        a = lib.series[name][:, 0].numpy()
        err = rel_err(a, ref[key])
        assert err <= 1e-6, (name, err)  # measured <= 2.5e-8 with float32 W^0, ~1e-14 without
    for name in ("zeta2", "nussbaum2"):
        if name in lib.series:
            assert rel_err(lib.series[name][:, 0].numpy(), ref[name]) <= 1e-6, name


@pytest.mark.parametrize("example,variant", [("example2", "proposed"), ("example2", "nussbaum_last_step"),
                                             ("example2", "multi_nussbaum"), ("example1", "proposed"),
                                             ("example1", "no_lambda")])
def test_agrees_to_rounding_when_w0_is_exact_in_float32(example, variant):
    """With W^0 = 0.0625 (exact in float32 and float64) the two implementations agree to 1e-12 relative
    (measured ~1e-14): no modelling difference hides under the 1e-6 tolerance above."""
    T, dt = {"example2": (0.3, 2e-3), "example1": (0.2, 1e-3)}[example]
    lib = simulate(build_example(example, variant, overrides={"W0": 0.0625}), T, dt, record_every=dt,
                   record=("y", "u", "zeta", "lambda", "x_hat"))
    ref = simulate_reference(example, variant, T=T, dt=dt, overrides={"W0": 0.0625})
    for name in ("y", "u", "zeta", "lambda", "x_hat"):
        assert rel_err(lib.series[name][:, 0].numpy(), ref[PAIRS[name]]) <= 1e-12, name


def test_agreement_is_discriminating():
    """Negative control: the reference's neighbouring variant (no_sat_comp vs proposed on Example 1,
    where the actuator saturates at once) differs by far more than the tolerance."""
    lib = cached_run("example1", "proposed", 0.5, 1e-3)
    ref = cached_reference("example1", "no_sat_comp", 0.5, 1e-3)
    assert rel_err(lib.series["lambda"][:, 0].numpy(), ref["lambda"]) > 1e-2


def _trapezoid(f, dt):
    return dt * (np.sum(f) - 0.5 * (f[0] + f[-1]))


def reference_metrics(ref, T_tr=10.0):
    """§9 metrics recomputed from the reference's arrays (every grid point; rms as trapezoid integrals)."""
    t, z1, u, v, N = ref["t"], ref["z1"], ref["u"], ref["v"], ref["nussbaum"]
    dt = t[1] - t[0]
    signs = np.sign(N[N != 0])
    tr, late = t >= T_tr - 1e-12, t >= 0.75 * t[-1] - 1e-12
    return {
        "rms_z1": math.sqrt(_trapezoid(z1[tr] ** 2, dt) / (t[-1] - T_tr)),
        "rms_z1_late": math.sqrt(_trapezoid(z1[late] ** 2, dt) / (0.25 * t[-1])),
        "z1_final": z1[-1],
        "peak_lam": np.abs(ref["lambda"]).max(),
        "tv_u": np.abs(np.diff(u)).sum(),
        "int_u2": _trapezoid(u**2, dt),
        "frac_sat": np.mean(u != v),
        "n_sign_N": int(np.sum(signs[1:] != signs[:-1])),
        "peak_zeta": np.abs(ref["zeta"]).max(),
    }


@pytest.mark.slow
def test_example2_full_horizon():
    """Example 2 proposed at T = 40 min (20,000 steps): trajectories within 1e-4 relative of the reference
    (both under the 2026-12-15 rule: the load step held at the step's start), the library's metrics within
    1e-4 of those recomputed from the reference arrays, and the §12 numbers: rms z_1 after 10 min 0.3086
    (trapezoid; the plain grid mean gave 0.3087), last 10 min 0.1418, z_1(40) = -0.136, peak lambda 5.13,
    TV 17.69, int u^2 555, 23 % saturated, one sign change of N, peak zeta 2.13 (tolerance: half a unit of
    the quoted digit)."""
    lib = simulate(build_example("example2"), 40.0, 2e-3, record_every=2e-3, transient=10.0,
                   record=("y", "u", "zeta", "lambda"))
    ref = simulate_reference("example2", "proposed")
    for name in ("y", "u", "zeta", "lambda"):
        assert rel_err(lib.series[name][:, 0].numpy(), ref[name]) <= 1e-4, name
    m = {k: v.item() for k, v in lib.metrics.items()}
    for key, value in reference_metrics(ref).items():
        assert m[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    assert m["rms_z1"] == pytest.approx(0.3086, abs=5e-5)
    assert m["rms_z1_late"] == pytest.approx(0.1418, abs=5e-5)
    assert m["z1_final"] == pytest.approx(-0.136, abs=5e-4)
    assert m["peak_lam"] == pytest.approx(5.13, abs=5e-3)
    assert m["tv_u"] == pytest.approx(17.69, abs=5e-3)
    assert m["int_u2"] == pytest.approx(555, abs=0.5)
    assert m["frac_sat"] == pytest.approx(0.23, abs=5e-3)
    assert m["n_sign_N"] == 1
    assert m["peak_zeta"] == pytest.approx(2.13, abs=5e-3)
    assert m["bounded"] == 1.0
