"""Issue 17, items 1 and 5: what a user wrote is never replaced, and bad library calls fail by name before work.

Item 1: an explicit value of the command line or of ``--config`` (0, ``""`` and ``[]`` included) is used or
refused with a one-line error naming it; only an absent value takes the default. Each command test stops the
command where its work would start (the step probe, the sweep, the simulation), so a value swapped for a default
shows as "work started" instead of the expected usage error (exit 2).

Item 5: complex overrides, an int override key, a bfloat16/float16 dtype, ``transient >= T`` (API and CLI, one
rule) and ``SimResult.to_frame(plant=B)`` are named errors raised before any work.
"""

from __future__ import annotations

import pytest
import torch

from torch_adaptive import build_example, simulate
from torch_adaptive.cli import main


class WorkStarted(Exception):
    """Raised by the patched entry points of the work: the command accepted its inputs."""


@pytest.fixture
def no_work(monkeypatch):
    """Make every entry point of a command's work raise :class:`WorkStarted` (nothing is simulated)."""
    import torch_adaptive.sim._simulate as sim_module
    from torch_adaptive.studies import _accuracy, _sweep

    def started(*args, **kwargs):
        raise WorkStarted

    monkeypatch.setattr(_accuracy, "choose_step", started)
    monkeypatch.setattr(_sweep, "run_sweep", started)
    monkeypatch.setattr(_sweep, "open_executor", started)
    monkeypatch.setattr(sim_module, "simulate", started)
    return started


def _config(tmp_path, text: str):
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def _usage_error(capsys, argv) -> str:
    """Run the CLI; assert exit 2 with a one-line message on stderr and return it."""
    try:
        code = main([str(a) for a in argv])
    except WorkStarted:
        pytest.fail(f"{argv}: the work started (an explicit value was replaced by a default)")
    err = capsys.readouterr().err.strip()
    assert code == 2, (code, err)
    assert "Traceback" not in err
    return err.splitlines()[-1]


# ------------------------------------------------------------------------------------------- item 1: commands
@pytest.mark.parametrize("command, table, key, value, expected", [
    ("ablate", "run", "plants", "0", "[run] plants = 0: expected an integer >= 1"),
    ("ablate", "ablation", "variants", "[]", "[ablation] variants = []: expected one or more variant names"),
    ("margins", "margins", "plants", "0", "[margins] plants = 0: expected an integer >= 1"),
    ("margins", "margins", "variants", "[]", "[margins] variants = []: expected one or more variant names"),
    ("tune", "tune", "samples", "0", "[tune] samples = 0: expected an integer >= 1"),
])
def test_explicit_zero_or_empty_study_setting_is_refused(tmp_path, capsys, no_work, command, table, key, value,
                                                         expected):
    """[run] plants = 0 ran 64 plants, [ablation] variants = [] all 13, [margins] plants = 0 16 (exit 0)."""
    config = _config(tmp_path, f'example = "example2"\n[{table}]\n{key} = {value}\n')
    line = _usage_error(capsys, [command, "--config", config, "--T", "0.8", "--dt", "0.04",
                                 "--out", tmp_path / "out"])
    assert expected in line
    assert str(config) in line  # names the file it came from
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["simulate", "tune"])
def test_empty_variant_is_refused_not_proposed(tmp_path, capsys, no_work, command):
    """variant = "" ran the proposed design."""
    config = _config(tmp_path, 'example = "example2"\nvariant = ""\n')
    extra = ["--samples", "2"] if command == "tune" else []
    line = _usage_error(capsys, [command, "--config", config, "--T", "0.8", "--dt", "0.04", *extra,
                                 "--out", tmp_path / "out"])
    assert "variant ''" in line and "unknown variant" in line


def test_empty_variant_flag_is_refused(tmp_path, capsys, no_work):
    """--variant "" on the command line was replaced by the config's or 'proposed'."""
    line = _usage_error(capsys, ["simulate", "example2", "--variant", "", "--T", "0.8", "--dt", "0.04",
                                 "--out", tmp_path / "out"])
    assert "--variant '': unknown variant; expected one of [" in line and "'proposed'" in line


def test_empty_example_is_refused_not_the_configs(tmp_path, capsys, no_work):
    """An empty positional example was replaced by the config's example."""
    config = _config(tmp_path, 'example = "example2"\n')
    line = _usage_error(capsys, ["simulate", "", "--config", config, "--T", "0.8", "--dt", "0.04",
                                 "--out", tmp_path / "out"])
    assert "example: unknown example ''" in line


def test_run_setting_names_the_config_key(tmp_path, capsys, no_work):
    """[run] dt = 0 in tune was reported as '--dt 0' (a flag the user did not write)."""
    config = _config(tmp_path, 'example = "example2"\n[run]\ndt = 0\n')
    line = _usage_error(capsys, ["tune", "--config", config, "--samples", "2", "--out", tmp_path / "out"])
    assert "[run] dt = 0: expected a finite number > 0" in line


def test_tune_method_and_seed_name_their_config_key(tmp_path, capsys, no_work):
    config = _config(tmp_path, 'example = "example2"\n[tune]\nsamples = 2\nmethod = ""\n')
    line = _usage_error(capsys, ["tune", "--config", config, "--T", "0.8", "--dt", "0.04", "--out", tmp_path / "o"])
    assert "[tune] method ''" in line


def test_absent_values_still_take_the_defaults(tmp_path, monkeypatch):
    """Only an absent value takes the default: without [run] plants, ablate plans DEFAULT_PLANTS plants, every
    variant of spec §8, and margins 16 plants a cell (the plans are captured, nothing runs)."""
    from torch_adaptive.design._variants import VARIANTS
    from torch_adaptive.studies import _ablation, _margins

    seen = {}

    def capture(name):
        def planned(example, out, **kwargs):
            seen[name] = kwargs
            raise WorkStarted
        return planned

    monkeypatch.setattr(_ablation, "plan_ablation", capture("ablate"))
    monkeypatch.setattr(_margins, "plan_margins", capture("margins"))
    config = _config(tmp_path, 'example = "example2"\n')
    for command in ("ablate", "margins"):
        with pytest.raises(WorkStarted):
            main([command, "--config", str(config), "--T", "0.8", "--dt", "0.04", "--out", str(tmp_path / "o")])
    assert seen["ablate"]["n_plants"] == _ablation.DEFAULT_PLANTS == 64
    assert seen["ablate"]["variants"] == list(VARIANTS) and len(VARIANTS) == 13
    assert seen["margins"]["n_plants"] == _margins.DEFAULT_PLANTS == 16
    assert seen["margins"]["variants"] == ["proposed"]


def test_explicit_values_are_used_as_written(tmp_path, monkeypatch):
    """[run] plants = 3 and [ablation] variants = ["no_lambda"] reach the plan unchanged."""
    from torch_adaptive.studies import _ablation

    seen = {}

    def planned(example, out, **kwargs):
        seen.update(kwargs)
        raise WorkStarted

    monkeypatch.setattr(_ablation, "plan_ablation", planned)
    config = _config(tmp_path, 'example = "example2"\n[run]\nplants = 3\n[ablation]\nvariants = ["no_lambda"]\n')
    with pytest.raises(WorkStarted):
        main(["ablate", "--config", str(config), "--T", "0.8", "--dt", "0.04", "--out", str(tmp_path / "o")])
    assert seen["n_plants"] == 3 and seen["variants"] == ["no_lambda"]


# ------------------------------------------------------------------------------------------- item 5: the API
@pytest.mark.parametrize("value", [torch.tensor([5 + 1j, 5 + 0j]), __import__("numpy").complex128(5 + 1j),
                                   __import__("numpy").array([5 + 1j, 5])])
def test_complex_override_is_refused(value):
    """A complex K lost its imaginary part in the float64 cast (a warning at most) and the loop was built."""
    with pytest.raises(TypeError, match=r"^K: expected .*\(real\), got a complex value"):
        build_example("example2", "proposed", 2, {"K": value})


def test_complex_per_plant_value_is_refused():
    """The per-plant path (base.per_plant) refuses complex values too, naming the argument."""
    from torch_adaptive.base._checks import per_plant

    with pytest.raises(TypeError, match=r"^tau: .*complex"):
        per_plant(torch.tensor([1 + 1j, 1 + 0j]), 2, torch.float64, "tau")


def test_int_override_key_is_a_named_error():
    """{1: 5} failed with "'int' object has no attribute 'lower'"."""
    with pytest.raises(TypeError, match=r"^overrides: expected parameter names \(str\) as keys, got 1 \(int\)"):
        build_example("example2", "proposed", 1, {1: 5.0})
    from torch_adaptive.design._parameters import Parameters

    spec = __import__("torch_adaptive").get_example("example2")
    values = {**spec.defaults(), 2: 1.0}
    with pytest.raises(TypeError, match=r"^overrides: expected parameter names"):
        Parameters.from_spec(values, spec.order, spec.plant_params)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_half_precision_dtype_is_refused(dtype):
    """bfloat16 passed the dtype check and failed later ("unsupported ScalarType BFloat16")."""
    with pytest.raises(TypeError, match=r"^dtype: expected a floating-point torch.dtype, torch.float64 or "
                                        r"torch.float32 .*, got torch\."):
        build_example("example2", "proposed", 1, dtype=dtype)


def test_float32_and_float64_are_accepted():
    for dtype in (torch.float32, torch.float64):
        assert build_example("example2", "proposed", 1, dtype=dtype).pack().dtype == dtype


@pytest.mark.parametrize("transient", [0.4, 1.0])
def test_simulate_refuses_transient_at_or_after_the_horizon(transient):
    """transient >= T gave NaN metrics with no warning; T = 0.4, so no sample lies after T_tr."""
    loop = build_example("example2", "proposed", 1)
    before = loop.pack().clone()
    with pytest.raises(ValueError, match=r"^transient .*: expected a transient T_tr < T = 0.4"):
        simulate(loop, 0.4, 0.04, transient=transient)
    assert torch.equal(loop.pack(), before)  # refused before any step


def test_transient_just_below_the_horizon_has_finite_metrics():
    """The boundary of the rule: T_tr = T - dt leaves one sample after it, and rms_z1 is finite (so the rule
    refuses exactly the horizons with none)."""
    loop = build_example("example2", "proposed", 1)
    result = simulate(loop, 0.4, 0.04, transient=0.36)
    assert torch.isfinite(result.metrics["rms_z1"]).all()


def test_study_run_refuses_a_given_transient_at_the_horizon():
    """default_run used a given T_tr >= T as it was (every study metric NaN); the example's own T_tr keeps the
    T/4 rule (Example 2: T_tr = 10 min > T/2 at T = 4, so T/4 = 1)."""
    from torch_adaptive.studies._sweep import default_run

    with pytest.raises(ValueError, match=r"^transient 4: expected a transient T_tr < T = 4"):
        default_run("example2", t_end=4.0, dt=0.04, transient=4.0)
    assert default_run("example2", t_end=4.0, dt=0.04).transient == 1.0
    assert default_run("example2", t_end=4.0, dt=0.04, transient=3.0).transient == 3.0


def test_cli_transient_rule_is_the_apis(tmp_path, capsys, no_work):
    """simulate --transient T is refused with the API's message (one rule), before any work."""
    line = _usage_error(capsys, ["simulate", "example2", "--T", "0.8", "--dt", "0.04", "--transient", "0.8",
                                 "--out", tmp_path / "out"])
    assert "--transient 0.8: expected a transient T_tr < T = 0.8" in line


@pytest.mark.parametrize("plant", [2, -1, 1.0, True])
def test_to_frame_refuses_a_plant_outside_the_batch(plant):
    """to_frame(plant=2) at B = 2 was a torch IndexError; -1 silently took the last plant."""
    result = simulate(build_example("example2", "proposed", 2), 0.08, 0.04)
    with pytest.raises(ValueError, match=r"^plant: expected None or an integer in 0..1 \(B = 2\)"):
        result.to_frame(plant=plant)
    assert len(result.to_frame(plant=1)) == len(result.t)
    assert len(result.to_frame(plant=None)) == 2 * len(result.t)


# ------------------------------------------------------------------------- item 7: one whole-steps rule
@pytest.mark.parametrize("value, dt", [(12.0, 0.04), (0.3, 0.1), (0.3, 0.04), (0.02, 0.04), (20.0, 1e-3),
                                       (0.35, 1e-3), (0.7, 0.3), (1.0, 1.0)])
def test_one_whole_steps_rule_everywhere(value, dt):
    """base._grid decides "value / dt is a whole number >= 1" as exact rational arithmetic on the decimal texts
    does (0.3 / 0.1 = 2.9999999999999996 in floats is 3 steps; 0.02 / 0.04 is none), and the simulator, the run
    settings, the studies' runs and their re-stepping all accept or refuse the same pairs."""
    from fractions import Fraction

    from torch_adaptive.base._grid import is_multiple, whole_steps
    from torch_adaptive.design._parameters import RunSettings
    from torch_adaptive.sim._simulate import _grid
    from torch_adaptive.studies._sweep import default_run, run_with_step

    exact = Fraction(str(value)) / Fraction(str(dt))
    expected = int(exact) if exact.denominator == 1 and exact >= 1 else None
    assert whole_steps(value, dt) == expected and is_multiple(value, dt) == (expected is not None)

    def accepted(call) -> bool:
        try:
            call()
        except ValueError as err:
            assert "whole number of steps" in str(err)
            return False
        return True

    one_step = RunSettings(T=value, dt=value, transient=0.0, record_every=value)  # a valid run to re-step
    verdicts = {
        "simulate": accepted(lambda: _grid(value, dt, torch.float64, "cpu")),
        "RunSettings": accepted(lambda: RunSettings(T=value, dt=dt, transient=0.0, record_every=dt)),
        "default_run": accepted(lambda: default_run("example2", t_end=value, dt=dt, transient=0.0)),
        "run_with_step": accepted(lambda: run_with_step(one_step, dt, dt)),
    }
    assert set(verdicts.values()) == {expected is not None}, verdicts
