r"""Accuracy as a parameter: the largest grid-compatible step whose metrics change by at most REL.

A *probe* integrates plant 0 (the nominal plant) and :data:`PROBE_PLANTS` plants of the studies'
population (:func:`~torch_adaptive.design._population.sample_population`, a fixed seed: plants
1..P of that seed's population) as **one** batched run at dt and one at dt/2, and compares the
metrics the tables report (:data:`PROBED_METRICS`, spec §9):

    e_m(dt) = max_b |m_b(dt) - m_b(dt/2)| / max(|m_b(dt/2)|, floor_{m,b})

``floor_{m,b}`` is :data:`ABSOLUTE_FLOOR` and, for ``z1_final`` (a signed value that may cross 0),
plant b's ``rms_z1_late`` at dt/2: the scale of the settled error, so that an offset near 0 is
compared with the error it is a sample of (:data:`FLOOR_METRIC`). A plant must be bounded at both
steps or at neither (else the step fails, e = inf); for a plant diverged at both only ``t_div`` is
compared (the tables leave its metrics out). NaN at both steps counts as agreement, NaN at one as
inf. The error of the step is the largest e_m.

The error of a step is the largest e_m times :data:`BOUND_FACTOR` = 2, a bound on the error of dt itself:
for a scheme of order p >= 1, m(dt) - m(0) ~ C dt^p, so m(dt) - m(dt/2) ~ C dt^p (1 - 2^-p) is at
least half of the error (2^-p <= 1/2): |m(dt) - m(0)| <= 2 |m(dt) - m(dt/2)|. (Without the factor a
chosen step measured 1.7e-3 against a dt/10 reference of 32 plants at REL = 1e-3; the probe has
:data:`PROBE_PLANTS` + 1 = 8 plants for the same reason: the worst of 4 plants under-sampled the
worst of 32.) tests/test_accuracy.py checks the chosen dt against dt/4 on the probe plants.

Grid rules (:class:`StepRules`): dt divides T, T_tr, 0.75 T (the ``rms_z1_late`` window), the
recording interval (when one is given; by default it is derived from dt,
:func:`default_record_every`) and every known discontinuity time (the loop's ``discontinuities()``:
Example 2's load step t_step = 20, spec §7); dt <= tau/2 of the nominal plant, and tau >= dt for
every probed plant and every plant of the study.

Search (:func:`choose_step`): the compatible steps of a descending ladder of "nice" steps
(:data:`NICE_STEPS`) from the largest down; the first that meets REL is chosen. A probe's dt/2 run
is reused when dt/2 is the next candidate. The search stops early

* when the steps stop converging: after :data:`STALL_PROBES` probes in a row none brought the error
  below :data:`STALL_FACTOR` times the best finite error before them (any two rungs of the ladder
  shrink dt by at least 2, so a scheme of order >= 1 would have halved it; steps whose boundedness
  differs from dt/2's, e = inf, are too coarse to count). Example 1 is chaotic after a few seconds
  (spec §12);
* at an error floor (:func:`error_floor`): the last :data:`PLATEAU_PROBES` (or more) probes' errors
  lie within :data:`PLATEAU_FACTOR` of each other over steps spanning at least :data:`PLATEAU_SPAN`,
  so the metrics do not converge as dt shrinks (they are sensitive to perturbations at the level of
  the truncation error); finer steps do not bring them closer, so the run uses the **largest step on
  the floor**, and says so. Example 1 is chaotic after a few seconds (spec §12): its per-plant
  metrics change by 5-9 % between dt and dt/2 for every dt from 5e-3 down to 2e-3;
* when REL is out of reach (unless ``out_of_reach_stops=False``, the studies' setting): after two probes
  whose errors fall at least like dt (:func:`_converging`), extrapolating the error as C dt^p (p the order
  measured between the last two probes, at least :data:`OPTIMISTIC_ORDER` = 2, the order of the
  delayed input's linear interpolation, spec §7) needs a step below the finest candidate.

Where no step meets REL the run uses the floor's largest step when one was measured, else
``fallback_dt`` (the spec's or the study's step) or the finest candidate; an :class:`AccuracyWarning`
says so, and the spread measured at the finest probed step is reported.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from ..base._grid import (  # the whole-steps rule (spec §7), written once
    GRID_TOLERANCE,
    is_multiple,
)

PROBED_METRICS = ("rms_z1", "rms_z1_late", "max_z1", "z1_final", "int_abs_u", "int_u2", "tv_u", "peak_lam",
                  "peak_zeta", "rms_obs_err_tr")
FLOOR_METRIC = {"z1_final": "rms_z1_late"}  # metric -> the plant's metric whose dt/2 value floors its denominator
ABSOLUTE_FLOOR = 1e-9  # denominators never below this (a metric that is exactly 0 at both steps agrees)
NICE_STEPS = (0.1, 0.08, 0.05, 0.04, 0.025, 0.02, 0.01, 0.005, 0.004, 0.0025, 0.002, 0.001)
DISCONTINUITY_PARAMETERS = ("t_step",)  # jump-time parameters, for a loop without ``discontinuities()``
DEFAULT_REL = 1e-3  # the studies' default (ablate, tune, reproduce)
PROBE_PLANTS = 7  # population plants probed besides plant 0 (B = 8: a batch costs about what B = 4 does)
BOUND_FACTOR = 2.0  # error(dt) <= change(dt, dt/2) / (1 - 2^-p) <= 2 x change for a scheme of order p >= 1
STALL_PROBES = 6
STALL_FACTOR = 0.75
PLATEAU_FACTOR = 2.0  # an error floor: the last probes' errors within this factor of each other ...
PLATEAU_PROBES = 3  # ... over at least this many probes ...
PLATEAU_SPAN = 2.0  # ... spanning at least this ratio of steps ...
PLATEAU_ORDER = 0.75  # ... with a least-squares order below this (a converging scheme shows >= 1)
CONVERGING_ORDER = 0.9  # REL is declared out of reach only after two probes that fall about like dt or faster
OPTIMISTIC_ORDER = 2.0  # the extrapolation's order (at least): linear interpolation of the delayed input
LATE_FRACTION = 0.75  # rms_z1_late's window [0.75 T, T] (metrics.OnlineMetrics)


class AccuracyWarning(UserWarning):
    """No candidate step meets the requested accuracy (the run falls back to another step)."""


# ------------------------------------------------------------------------------------------------ grid
def check_rel(rel, name: str = "--accuracy") -> float:
    """REL as a float in (0, 1).

    Raises:
        ValueError: naming ``name``, for a non-number, NaN, inf, REL <= 0 or REL >= 1.
    """
    if isinstance(rel, bool) or not isinstance(rel, (int, float)):
        raise ValueError(f"{name} {rel!r}: expected a relative error, a number in (0, 1)")
    rel = float(rel)
    if not (0 < rel < 1):
        raise ValueError(f"{name} {rel!r}: expected a relative error in (0, 1), e.g. 1e-3")
    return rel


@dataclass(frozen=True)
class StepRules:
    """What a step must satisfy on one run (see the module docstring).

    Attributes:
        t_end: T. transient: T_tr (0: none). record_every: a given recording interval (None: derived from dt).
        discontinuities: times of known jumps (t_s / dt must be whole). nominal_delay: tau of plant 0.
        min_delay: the smallest tau over every probed plant and every plant of the study.
    """

    t_end: float
    transient: float = 0.0
    record_every: float | None = None
    discontinuities: tuple[float, ...] = ()
    nominal_delay: float = math.inf
    min_delay: float = math.inf

    def violation(self, dt: float) -> str | None:
        """Why ``dt`` is not compatible (None if it is)."""
        if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and dt > 0 and math.isfinite(dt)):
            return f"expected a finite step > 0, got {dt!r}"
        windows = [("T", self.t_end), ("0.75 T (the rms_z1_late window)", LATE_FRACTION * self.t_end)]
        if 0 < self.transient < self.t_end:
            windows.append(("T_tr", self.transient))
        if self.record_every is not None:
            windows.append(("the recording interval", self.record_every))
        windows += [("the discontinuity time t_s", t) for t in self.discontinuities if t > 0]
        for what, value in windows:
            if not is_multiple(value, dt):
                return f"{what} = {value:g} is not a whole number of steps ({value / dt:g})"
        if dt > 0.5 * self.nominal_delay * (1 + GRID_TOLERANCE):
            return f"dt > tau/2 = {0.5 * self.nominal_delay:g} of the nominal plant"
        if dt > self.min_delay * (1 + GRID_TOLERANCE):
            return f"dt > tau = {self.min_delay:g} of a plant of the study (tau >= dt is required)"
        return None

    def compatible(self, candidates: Sequence[float] = NICE_STEPS) -> tuple[float, ...]:
        """The compatible candidates, largest first."""
        return tuple(sorted({float(c) for c in candidates if self.violation(float(c)) is None}, reverse=True))


def _scalar(name: str, value) -> float:
    """One float of a parameter (a (B,) tensor must hold one value for the probe)."""
    import torch

    tensor = torch.as_tensor(value, dtype=torch.float64).flatten()
    if tensor.numel() != 1 and not bool((tensor == tensor[0]).all()):
        raise ValueError(f"{name}: the accuracy probe needs one value of {name} for every plant")
    return float(tensor[0])


def _nominal(example: str, overrides: dict | None) -> dict:
    from ..design._examples import get_example, resolve_parameters

    params = resolve_parameters(get_example(example), {k: v for k, v in (overrides or {}).items() if v is not None})
    return {k: (v if v is None or isinstance(v, str) else _scalar(k, v)) for k, v in params.items()}


def _nominal_delay(example: str, nominal: dict) -> float:
    """tau of the nominal plant (its :class:`~torch_adaptive.design._parameters.ActuatorParameters`)."""
    from ..design._examples import get_example

    return float(get_example(example).parameters(nominal).actuator.delay)


def probe_population(example: str, overrides: dict | None, probe_plants: int = PROBE_PLANTS, seed: int = 0):
    """The probed plants: plant 0 (nominal) and plants 1..P of the population of ``seed``, as a DataFrame."""
    from ..design._population import sample_population

    return sample_population(example, 1 + probe_plants, seed, _nominal(example, overrides), dt=0.0)


def _discontinuities(example: str, nominal: dict) -> tuple[float, ...]:
    """The jump times of the nominal plant: ``discontinuities()`` of the built loop where it has one, else
    the parameters of :data:`DISCONTINUITY_PARAMETERS`."""
    from ..base._protocols import HasDiscontinuities
    from ..design._examples import build_example

    loop = build_example(example, "proposed", batch=1, overrides=nominal)
    if isinstance(loop, HasDiscontinuities):
        times = loop.discontinuities()
        return () if times is None else tuple(sorted({float(t) for t in times.flatten().tolist()}))
    return tuple(float(nominal[name]) for name in DISCONTINUITY_PARAMETERS if nominal.get(name) is not None)


def step_rules(example: str, overrides: dict | None, t_end: float, transient: float, *,
               record_every: float | None = None, delays: Sequence[float] = (), probe_plants: int = PROBE_PLANTS,
               seed: int = 0) -> StepRules:
    """The :class:`StepRules` of a run: its windows, the example's discontinuities, and the delays.

    Args:
        delays: tau of every plant of the study (e.g. the ablation's population), besides the probed ones.
    """
    nominal = _nominal(example, overrides)
    probed = probe_population(example, overrides, probe_plants, seed)
    taus = [float(t) for t in probed["tau"]] + [float(t) for t in delays]
    jumps = _discontinuities(example, nominal)
    return StepRules(t_end=float(t_end), transient=float(transient), record_every=record_every,
                     discontinuities=jumps, nominal_delay=_nominal_delay(example, nominal), min_delay=min(taus))


# ------------------------------------------------------------------------------------------------ probe
def relative_changes(coarse: dict, fine: dict, metrics: Sequence[str] = PROBED_METRICS) -> tuple[dict, int]:
    """Per metric, the largest relative change over the plants between two runs (the module's formula).

    Args:
        coarse, fine: metric name -> list of per-plant values (the runs at dt and dt/2), with ``bounded``
            and ``t_div``.

    Returns:
        (metric -> max over plants of the relative change, the number of plants whose ``bounded`` differs).
    """
    per_metric: dict[str, float] = {}
    mismatched = 0

    def change(name: str, a: float, b: float, floor: float) -> None:
        if math.isnan(a) and math.isnan(b):
            value = 0.0
        elif math.isnan(a) or math.isnan(b):
            value = math.inf
        else:
            value = abs(a - b) / max(abs(b), floor, ABSOLUTE_FLOOR)
        per_metric[name] = max(per_metric.get(name, 0.0), value)

    for b, (bounded_coarse, bounded_fine) in enumerate(zip(coarse["bounded"], fine["bounded"])):
        if bool(bounded_coarse) != bool(bounded_fine):
            mismatched += 1
            continue
        if not bool(bounded_fine):
            change("t_div", float(coarse["t_div"][b]), float(fine["t_div"][b]), 0.0)
            continue
        for name in metrics:
            if name not in coarse or name not in fine:
                continue
            floor_name = FLOOR_METRIC.get(name)
            floor = abs(float(fine[floor_name][b])) if floor_name in fine else 0.0
            change(name, float(coarse[name][b]), float(fine[name][b]), 0.0 if math.isnan(floor) else floor)
    return per_metric, mismatched


@dataclass(frozen=True)
class StepError:
    """The probe at one step: the error bound from the change of the metrics between dt and dt/2.

    Attributes:
        dt: the step. error: :data:`BOUND_FACTOR` x the largest relative change (inf if a plant's
            boundedness differs). per_metric: metric -> its bound (the factor x its largest relative change
            over the plants). bounded_mismatch: plants whose
        ``bounded`` differs between dt and dt/2.
    """

    dt: float
    error: float
    per_metric: dict
    bounded_mismatch: int


PROBE_CACHE_VERSION = 1  # bumped when the stored record changes


def probe_cache_path(key: dict):
    """Where the metrics of the probe run ``key`` (:meth:`_Prober.run_key`) are kept: a JSON file named by the
    key's SHA-256 under ``<cache dir>/probe`` (:func:`~torch_adaptive.base._user_cache.cache_dir`), or None
    where the cache is off (``TORCH_ADAPTIVE_CACHE=off``). Identical inputs read the stored metrics instead of
    simulating again; any changed input (the code included) is another file."""
    import hashlib
    import json

    from ..base._user_cache import cache_dir

    root = cache_dir()
    if root is None:
        return None
    text = json.dumps({"version": PROBE_CACHE_VERSION, **key}, sort_keys=True)
    return root / "probe" / f"{hashlib.sha256(text.encode()).hexdigest()}.json"


def _read_probe_run(path) -> dict | None:
    """The stored metrics at ``path`` (name -> per-plant list), or None (absent, off, unreadable)."""
    import json

    if path is None:
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    metrics = record.get("metrics") if isinstance(record, dict) else None
    return metrics if isinstance(metrics, dict) else None


def _write_probe_run(path, metrics: dict) -> None:
    """Store a probe run's metrics atomically (a write that fails leaves the run uncached, nothing else)."""
    import json
    import os

    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"metrics": metrics}))
        os.replace(tmp, path)
    except OSError:
        pass


class _Prober:
    """Batched probe runs of one example / variant / horizon, each step simulated once."""

    def __init__(self, example: str, variant: str, overrides: dict | None, t_end: float, transient: float,
                 probe_plants: int, seed: int, path: str) -> None:
        import torch

        population = probe_population(example, overrides, probe_plants, seed)
        sampled = [c for c in population.columns if c != "plant"]
        self.overrides = {k: v for k, v in (overrides or {}).items() if k not in sampled}
        for name in sampled:  # one value a plant: a (B,) tensor
            self.overrides[name] = torch.tensor(population[name].tolist(), dtype=torch.float64)
        self.example, self.variant, self.batch = example, variant, len(population)
        self.t_end, self.transient, self.path = float(t_end), float(transient), path
        self.runs: dict[str, dict] = {}
        self.wall_s = 0.0
        self.steps = 0
        self.cached = 0  # runs read from the on-disk cache (probe_cache_path)

    def metrics(self, dt: float) -> dict:
        key = f"{dt:.12g}"
        if key not in self.runs:
            started = time.perf_counter()
            stored = probe_cache_path(self.run_key(dt))
            cached = _read_probe_run(stored)
            if cached is None:
                from ..design._examples import build_example
                from ..sim._simulate import simulate

                loop = build_example(self.example, self.variant, batch=self.batch, overrides=self.overrides)
                result = simulate(loop, self.t_end, dt, record_every=None, transient=self.transient, path=self.path,
                                  commit=False)
                cached = {name: values.tolist() for name, values in result.metrics.items()}
                _write_probe_run(stored, cached)
            else:
                self.cached += 1
            self.runs[key] = cached
            self.wall_s += time.perf_counter() - started
            self.steps += round(self.t_end / dt)
        return self.runs[key]

    def run_key(self, dt: float) -> dict:
        """Everything one probe run's metrics depend on (the on-disk cache's key, :func:`probe_cache_path`): the
        code (package source, torch, torchdiffeq), example, variant, every parameter of every probed plant (the
        population's seed and size, the parameter set), T, T_tr, dt, the simulator path and the default dtype."""
        import torch

        from ._sweep import code_identity

        def plain(value):
            if isinstance(value, torch.Tensor):
                return {"tensor": [float(v) for v in value.flatten().tolist()], "dtype": str(value.dtype),
                        "shape": list(value.shape)}
            if value is None or isinstance(value, (str, bool, int)):
                return value
            return repr(float(value)) if isinstance(value, float) else repr(value)

        return {"kind": "probe_run", "code": code_identity(), "example": self.example, "variant": self.variant,
                "batch": self.batch, "overrides": {k: plain(v) for k, v in sorted(self.overrides.items())},
                "t_end": repr(self.t_end), "transient": repr(self.transient), "dt": repr(float(dt)),
                "path": self.path, "dtype": str(torch.get_default_dtype())}

    def estimate(self, dt: float) -> StepError:
        changes, mismatched = relative_changes(self.metrics(dt), self.metrics(0.5 * dt))
        per_metric = {name: BOUND_FACTOR * change for name, change in changes.items()}  # a bound on dt's error
        error = math.inf if mismatched else max(per_metric.values(), default=0.0)
        return StepError(dt=dt, error=error, per_metric=per_metric, bounded_mismatch=mismatched)


def estimate_error(example: str, variant: str, overrides: dict | None, t_end: float, transient: float, dt: float, *,
                   probe_plants: int = PROBE_PLANTS, seed: int = 0, path: str = "auto") -> StepError:
    """The probe at one step ``dt`` (runs at dt and dt/2; nothing is checked against grid rules).

    Args:
        example, variant, overrides: what is simulated (scalar overrides by spec name).
        t_end, transient: T and T_tr of the metrics.
        dt: the step.
        probe_plants: population plants besides plant 0. seed: the population's seed.
        path: the simulator path.
    """
    return _Prober(example, variant, overrides, t_end, transient, probe_plants, seed, path).estimate(float(dt))


# ------------------------------------------------------------------------------------------------ choice
@dataclass(frozen=True)
class StepChoice:
    """The step a run uses and its measured numerical error.

    Attributes:
        dt: the step to run with. rel: the requested REL.
        error: the error bound at ``error_dt`` (:data:`BOUND_FACTOR` x the largest relative change between
            error_dt and error_dt/2). per_metric: metric -> its bound at ``error_dt``. meets: error <= rel at dt.
        probed: ((dt, error), ...) in probe order. source: ``"chosen"`` (the largest step meeting REL),
            ``"given"`` (--dt, estimated) or ``"fallback"`` (no step met REL).
        error_dt: where the error was measured (dt, except for a fallback without a floor: the finest
            probed step).
        probe_wall_s: seconds spent in probe runs. probe_steps: grid steps integrated by them (each run a
            batch of ``probe_plants`` plants; runs read from the cache counted too). probe_plants: plant 0 plus
            the population plants. probe_cached: probe runs read from the on-disk cache.
        example, variant, seed, t_end, transient: what was probed. note: why the search stopped, if it failed.
        floor: ((dt, error), ...) of the error floor the search stopped at (:func:`error_floor`), else ().
    """

    dt: float
    rel: float
    error: float
    per_metric: dict
    meets: bool
    probed: tuple
    source: str
    error_dt: float
    probe_wall_s: float
    probe_steps: int
    probe_plants: int
    example: str = ""
    variant: str = ""
    seed: int = 0
    t_end: float = math.nan
    transient: float = math.nan
    note: str = ""
    bounded_mismatch: int = 0
    candidates: tuple = field(default_factory=tuple)
    floor: tuple = ()  # ((dt, error), ...) of a measured error floor (see error_floor), else empty
    probe_cached: int = 0  # probe runs read from the on-disk cache (probe_cache_path) instead of simulated

    def caption(self) -> str:
        """The caption line of every table computed at this step."""
        how = (f"{BOUND_FACTOR:g} x the largest relative change of the metrics between dt and dt/2 over "
               f"{self.probe_plants} probe plants, {self.variant}")
        if self.source == "fallback":
            where = "" if self.floor else ", the finest probed"
            return (f"numerical error > {self.rel:g} at every probed step: spread {self.error:.2g} at dt = "
                    f"{self.error_dt:g}{where} ({how}; {self.note}); run at dt = {self.dt:g}")
        given = "given, " if self.source == "given" else ""
        if self.meets:
            return f"numerical error <= {self.error:.1e} at dt = {self.dt:g} ({given}{how}; requested {self.rel:g})"
        return (f"numerical error {self.error:.2g} at dt = {self.dt:g} ({given}{how}) exceeds the requested "
                f"{self.rel:g}")

    def describe(self) -> dict:
        """A JSON-friendly record for the manifest."""
        return {"dt": self.dt, "rel": self.rel, "source": self.source, "meets": self.meets, "error": self.error,
                "error_dt": self.error_dt, "per_metric": dict(self.per_metric),
                "bounded_mismatch": self.bounded_mismatch,
                "probed": [[dt, error] for dt, error in self.probed], "candidates": list(self.candidates),
                "probe_wall_s": self.probe_wall_s, "probe_steps": self.probe_steps,
                "probe_plants": self.probe_plants, "probe_cached": self.probe_cached,
                "floor": [[dt, error] for dt, error in self.floor],
                "variant": self.variant, "seed": self.seed,
                "t_end": self.t_end, "transient": self.transient, "note": self.note, "caption": self.caption()}

    def config_table(self) -> dict:
        """The ``[accuracy]`` table of config.toml (``rel`` is the setting; the rest is a record)."""
        return {"rel": self.rel, "source": self.source, "error": self.error, "error_dt": self.error_dt,
                "meets": self.meets}


def with_accuracy(caption: str | None, step: StepChoice | None = None) -> str | None:
    """``caption`` followed by the step's accuracy line (:meth:`StepChoice.caption`: ``"numerical error <= x
    at dt = ..."``); ``caption`` alone without a step."""
    if step is None:
        return caption
    return f"{caption}; {step.caption()}" if caption else step.caption()


def error_floor(probed: Sequence, factor: float = PLATEAU_FACTOR, at_least: int = PLATEAU_PROBES,
                span: float = PLATEAU_SPAN, max_order: float = PLATEAU_ORDER) -> tuple | None:
    """The probes of an error floor at the end of ``probed``, or None.

    The longest run of the last probes (each with ``.dt`` and ``.error``, in descending dt) whose errors
    are finite, > 0 and within ``factor`` of each other, if it has at least ``at_least`` probes, its
    steps span at least ``span`` (largest / smallest dt) and the least-squares slope of log error
    against log dt over it (the measured order) is below ``max_order``. A scheme of order p >= 1 shows
    a slope near p (the ladder's first-order errors 0.4, 0.32, 0.2 at dt = 0.05, 0.04, 0.025 lie within
    2x of each other, but their slope is 1).

    Returns:
        The floor's probes, largest step first.
    """
    run: list = []
    for probe in reversed(probed):
        if not (math.isfinite(probe.error) and probe.error > 0):
            break
        errors = [p.error for p in run] + [probe.error]
        if max(errors) > factor * min(errors):
            break
        run.append(probe)
    if len(run) < at_least or run[-1].dt < span * run[0].dt * (1 - GRID_TOLERANCE):
        return None
    xs, ys = [math.log(p.dt) for p in run], [math.log(p.error) for p in run]
    x_mean, y_mean = sum(xs) / len(xs), sum(ys) / len(ys)
    slope = sum((x - x_mean) * (y - y_mean) for x, y in zip(xs, ys)) / sum((x - x_mean) ** 2 for x in xs)
    return tuple(reversed(run)) if slope < max_order else None


def _converging(probed: Sequence, min_order: float = CONVERGING_ORDER) -> bool:
    """Whether the last two probes show convergence: both finite and > 0, the error falling at least like
    dt^min_order between them. Only then is REL declared out of reach by extrapolation; otherwise the search
    goes on (one finite probe says nothing of the order, and a chaotic example's errors do not fall: its
    fallback is an error floor, which takes more probes to see)."""
    finite = [p for p in probed if math.isfinite(p.error) and p.error > 0]
    if len(finite) < 2 or finite[-1] is not probed[-1]:
        return False
    a, b = finite[-2], finite[-1]
    return b.error < a.error and math.log(a.error / b.error) >= min_order * math.log(a.dt / b.dt) * (1 - 1e-9)


def _step_needed(probed: Sequence[StepError], rel: float) -> float:
    """The step at which the last probe's error would reach ``rel``, extrapolated optimistically.

    e(dt) ~ C dt^p with p the order measured between the last two probes, but at least
    :data:`OPTIMISTIC_ORDER`: the delayed input is interpolated linearly (spec §7), so no metric is
    expected to converge faster than dt^2 unless the probes show it. inf where it cannot be extrapolated.
    """
    last = probed[-1]
    if not (math.isfinite(last.error) and last.error > 0):
        return math.inf  # a step too coarse (boundedness differs) or exact: nothing to extrapolate
    order = OPTIMISTIC_ORDER
    if len(probed) >= 2 and math.isfinite(probed[-2].error) and probed[-2].error > last.error > 0:
        order = max(order, math.log(probed[-2].error / last.error) / math.log(probed[-2].dt / last.dt))
    return last.dt * (rel / last.error) ** (1.0 / order)


def check_request(example: str, overrides: dict | None, t_end: float, transient: float, rel, *,
                  dt: float | None = None, record_every: float | None = None, delays: Sequence[float] = (),
                  candidates: Sequence[float] | None = None, probe_plants: int = PROBE_PLANTS,
                  seed: int = 0) -> StepRules:
    """Validate an accuracy request before any work; return its :class:`StepRules`.

    Raises:
        ValueError: for a bad REL, a given ``dt`` that is not grid compatible, or no compatible candidate.
    """
    check_rel(rel)
    if isinstance(probe_plants, bool) or not isinstance(probe_plants, int) or probe_plants < 0:
        raise ValueError(f"probe_plants {probe_plants!r}: expected an integer >= 0")
    rules = step_rules(example, overrides, t_end, transient, record_every=record_every, delays=delays,
                       probe_plants=probe_plants, seed=seed)
    if dt is not None:
        reason = rules.violation(dt)
        if reason:
            raise ValueError(f"--dt {dt:g} with --accuracy: not grid compatible: {reason}")
    else:
        ladder = NICE_STEPS if candidates is None else tuple(candidates)
        if not rules.compatible(ladder):
            reasons = "; ".join(f"{c:g}: {rules.violation(float(c))}" for c in ladder[:3])
            raise ValueError(f"--accuracy: no candidate step is grid compatible with T = {t_end:g}, T_tr = "
                             f"{transient:g} ({reasons}; ...); give --dt")
    return rules


def choose_step(example: str, variant: str, overrides: dict | None, t_end: float, transient: float,
                rel: float = DEFAULT_REL, *, probe_plants: int = PROBE_PLANTS,
                candidates: Sequence[float] | None = None, seed: int = 0, dt: float | None = None,
                record_every: float | None = None, delays: Sequence[float] = (), fallback_dt: float | None = None,
                stall: int = STALL_PROBES, path: str = "auto", log: Callable[[str], None] | None = None,
                out_of_reach_stops: bool = True) -> StepChoice:
    """The largest grid-compatible step whose metrics change by at most ``rel`` (module docstring).

    Args:
        example, variant, overrides: what is simulated (scalar overrides by spec name).
        t_end, transient: T and T_tr of the run.
        rel: REL, the largest relative change of a reported metric between dt and dt/2.
        probe_plants: population plants probed besides plant 0. seed: their population's seed.
        candidates: the ladder (default :data:`NICE_STEPS`), searched from the largest compatible down.
        dt: a given step (``--dt``): no search, its error is estimated and reported.
        record_every: a given recording interval (dt must divide it; None: derived from dt).
        delays: tau of every plant of the study (tau >= dt for each).
        fallback_dt: the step where none meets REL and no error floor was measured (default: the finest
            compatible candidate); at a floor, the floor's largest step.
        stall: stop after this many probes in a row that did not bring the error below
            :data:`STALL_FACTOR` x the best before them.
        path: the simulator path of the probe runs.
        log: called with one line a probe (e.g. ``print``).
        out_of_reach_stops: stop once REL is out of reach by extrapolation (a single run's probe: cheap); False
            (the studies: their probes cost far less than the study) goes on down the ladder, so that an
            error floor (a chaotic example) is found and run at instead of the finest step. Example 1's
            errors fall like dt^1.7 from 0.02 to 0.01 (1.4 -> 0.43 over 8 plants) and then stay at 5-9 %.

    Returns:
        A :class:`StepChoice`; where no step meets REL, an :class:`AccuracyWarning` is issued too.

    Raises:
        ValueError: before any run, for a bad ``rel``, an incompatible ``dt``, or no compatible candidate.
    """
    rel = check_rel(rel)
    if isinstance(stall, bool) or not isinstance(stall, int) or stall < 1:
        raise ValueError(f"stall {stall!r}: expected an integer >= 1")
    rules = check_request(example, overrides, t_end, transient, rel, dt=dt, record_every=record_every,
                          delays=delays, candidates=candidates, probe_plants=probe_plants, seed=seed)
    ladder = (float(dt),) if dt is not None else rules.compatible(NICE_STEPS if candidates is None else candidates)
    prober = _Prober(example, variant, overrides, t_end, transient, probe_plants, seed, path)
    probed: list[StepError] = []
    best, since_best, note, floor_dt = math.inf, 0, "", None
    for step in ladder:
        estimate = prober.estimate(step)
        probed.append(estimate)
        if log is not None:
            verdict = "meets" if estimate.error <= rel else "exceeds"
            log(f"accuracy {example}/{variant}: dt = {step:g}: error {estimate.error:.2g} ({verdict} {rel:g})")
        if estimate.error <= rel or dt is not None:
            break
        floor = error_floor(probed)
        if floor is not None:
            errors = [p.error for p in floor]
            note = (f"an error floor: the error stays within {min(errors):.2g}..{max(errors):.2g} from dt = "
                    f"{floor[0].dt:g} down to {floor[-1].dt:g} (finer steps do not bring the metrics closer: they "
                    f"are sensitive to perturbations at the truncation error's level); run at the floor's largest "
                    f"step")
            floor_dt = floor[0].dt
            break
        if math.isinf(best) or estimate.error < STALL_FACTOR * best:  # converging (inf: too coarse to count)
            best, since_best = estimate.error, 0
            needed = _step_needed(probed, rel)
            if needed < ladder[-1] * (1 - GRID_TOLERANCE) and out_of_reach_stops and _converging(probed):
                note = (f"out of reach: the error {estimate.error:.2g} at dt = {step:g} would need dt ~ "
                        f"{needed:.2g} (order >= {OPTIMISTIC_ORDER:g}), below the finest candidate {ladder[-1]:g}")
                break
        else:
            since_best += 1
            if since_best >= stall:
                note = (f"not converging: {stall} finer steps did not bring the error below {STALL_FACTOR:g} x "
                        f"{best:.2g}, stopped at dt = {step:g}")
                break
    last = probed[-1]
    common = dict(rel=rel, per_metric=dict(last.per_metric), probed=tuple((p.dt, p.error) for p in probed),
                  probe_wall_s=prober.wall_s, probe_steps=prober.steps, probe_plants=prober.batch,
                  probe_cached=prober.cached, example=example,
                  variant=variant, seed=seed, t_end=float(t_end), transient=float(transient),
                  bounded_mismatch=last.bounded_mismatch, candidates=ladder)
    if dt is not None or last.error <= rel:
        return StepChoice(dt=last.dt, error=last.error, meets=last.error <= rel, error_dt=last.dt,
                          source="given" if dt is not None else "chosen", **common)
    note = note or f"every compatible candidate down to dt = {last.dt:g} probed"
    fallback = ladder[-1]
    if floor_dt is not None:
        fallback = floor_dt
    elif fallback_dt is not None and rules.violation(float(fallback_dt)) is None:
        fallback = float(fallback_dt)
    at = last
    if floor_dt is not None:  # the error at the step the run uses, and the floor it sits on
        at = next(p for p in probed if p.dt == floor_dt)
        common.update(per_metric=dict(at.per_metric), bounded_mismatch=at.bounded_mismatch,
                      floor=tuple((p.dt, p.error) for p in floor))
    choice = StepChoice(dt=fallback, error=at.error, meets=False, error_dt=at.dt, source="fallback",
                        note=note, **common)
    warnings.warn(f"{example}/{variant}: no step meets the requested accuracy {rel:g}; {choice.caption()}",
                  AccuracyWarning, stacklevel=2)
    return choice
