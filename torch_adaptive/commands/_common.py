"""Command-line helpers shared by the commands: where a value came from and its check, the sweep options, and
the validated setup of a study command (:func:`resolve_study`; the setup itself,
:class:`~torch_adaptive.studies._pipeline.StudySetup`, and what follows belong to the studies).

A value the user wrote (a flag, a key of ``--config``) is used as written or refused with a one-line error
naming it (``[run] plants = 0: expected an integer >= 1``); only an absent value (None) takes the default.
Nothing here imports torch.
"""

from __future__ import annotations

import argparse
import math
import numbers

from ..studies._pipeline import EXAMPLES, StudySetup, resolve_transient


def given(*sources: tuple[object, str]) -> tuple[object, str]:
    """The first ``(value, name)`` of ``sources`` whose value is not None, e.g. ``given((args.plants, "--plants"),
    (table.get("plants"), "[run] plants"), (64, "plants"))``: an explicit 0, ``""`` or ``[]`` is kept (never
    replaced by a later source); ``(None, name of the last source)`` where every value is None."""
    for value, name in sources:
        if value is not None:
            return value, name
    return None, sources[-1][1] if sources else ""


def config_source(args) -> str:
    """How messages name the configuration file: ``"--config FILE: "``, or ``""`` without one."""
    path = getattr(args, "config", None)
    return f"--config {path}: " if path else ""


def check_count(value, name: str, minimum: int = 1) -> int:
    """``value`` as an int if it is a whole number >= ``minimum`` (``2.0`` of a TOML file is 2; a bool is not),
    else a ValueError naming ``name`` (``[run] plants = 0: expected an integer >= 1``)."""
    whole = isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not whole or value < minimum:
        raise ValueError(f"{name} = {value!r}: expected an integer >= {minimum}")
    return int(value)


def check_names(values, name: str) -> list[str]:
    """``values`` as a list if it is a non-empty list of non-empty names, else a ValueError naming ``name``
    (``[ablation] variants = []: expected one or more variant names``); whether each name is known is the
    study's check (a registry the command does not import)."""
    if isinstance(values, (str, bytes)) or not isinstance(values, (list, tuple)) or not values or not all(
            isinstance(v, str) and v.strip() for v in values):
        raise ValueError(f"{name} = {values!r}: expected one or more variant names")
    return list(values)


def add_sweep_arguments(parser: argparse.ArgumentParser, *, default_chunk: int | None) -> None:
    """``--chunk-size``, ``--executor`` and ``--workers`` (shared by ablate, margins and tune)."""
    from ..studies._sweep import EXECUTORS
    from . import add_allow_large_argument, positive_int

    chunk_help = f"rows a chunk (default {default_chunk})" if default_chunk else \
        "rows a chunk (default: N / workers, at most 128)"
    parser.add_argument("--chunk-size", type=positive_int, default=default_chunk, metavar="C", help=chunk_help)
    parser.add_argument("--executor", choices=EXECUTORS, default="process",
                        help="where chunks run: process pool (default), thread pool, serial, or a local dask cluster")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="W",
                        help="workers (default: one a core)")
    add_allow_large_argument(parser)


def resolve_study(args: argparse.Namespace, examples=EXAMPLES) -> StudySetup:
    """Validate example, --config, --set, --T, --dt, --record-every, --transient and --accuracy (flags > config >
    defaults).

    T_tr is :func:`resolve_transient`'s (``--transient`` where the command has it, else the
    config's ``[run] transient`` or study record recorded for this T, else the example's T_tr or T/4); the
    simulator path is the config's (:func:`~torch_adaptive.design._config.recorded_path`), else ``"fused"``.

    The step of the returned run is provisional (the given one, else the study's default, else the finest
    candidate compatible with the grid); the probe that chooses it runs later (:meth:`StudySetup.choose_step`).

    Raises:
        ValueError: naming the offending value.
    """
    from ..design._config import load_config, parse_set
    from ..design._examples import get_example
    from ..design._examples import resolve_config as resolve
    from ..studies._sweep import default_run
    from . import accuracy_request, resolve_example

    config = load_config(args.config) if getattr(args, "config", None) else {}
    sets = parse_set(getattr(args, "sets", None) or [])
    example = resolve_example(args, config, examples)
    params = resolve(example, config, sets)
    defaults = get_example(example).defaults()
    overrides = {k: v for k, v in params.to_spec().items() if v is not None and v != defaults[k]}
    run_table = config.get("run", {})
    cfg = config_source(args)
    chosen = {key: given((getattr(args, key, None), f"--{key.replace('_', '-')}"),
                         (run_table.get(key), f"{cfg}[run] {key}"))
              for key in ("T", "dt", "record_every")}
    for value, where in chosen.values():
        if value is not None and (isinstance(value, bool) or not float(value) > 0 or not math.isfinite(value)):
            raise ValueError(f"{where} = {value!r}: expected a finite number > 0")
    t_end, dt, record_every = (chosen[key][0] for key in ("T", "dt", "record_every"))
    from ..design._config import recorded_path
    from ..studies._accuracy import DEFAULT_REL, check_request
    from ..studies._sweep import STUDY_DT, run_with_step

    accuracy = accuracy_request(args, config, default=DEFAULT_REL)
    spec = get_example(example)
    horizon = float(spec.t_end if t_end is None else t_end)
    transient, _ = resolve_transient(config, horizon, spec.transient, getattr(args, "transient", None),
                                     source=f"--config {args.config}" if getattr(args, "config", None) else "--config")
    from ..sim._budget import step_count

    step_count(horizon, float(dt or STUDY_DT.get(example, spec.dt)), "T")  # T / dt overflowing: named, before work
    provisional = dt
    if dt is None:  # the study's default step if the grid allows it, else the finest compatible candidate
        rules = check_request(example, overrides, horizon, transient, accuracy, record_every=record_every)
        default = STUDY_DT.get(example, spec.dt)
        provisional = default if rules.violation(default) is None else rules.compatible()[-1]
    run = default_run(example, t_end=t_end, dt=provisional, transient=transient, path=recorded_path(config) or "fused")
    if record_every is not None:
        run = run_with_step(run, run.dt, float(record_every))
    return StudySetup(example, config, sets, overrides, run, accuracy=accuracy,
                      dt_given=None if dt is None else float(dt),
                      record_every_given=None if record_every is None else float(record_every))


def probe_wanted(args: argparse.Namespace, config: dict, dt_given) -> bool:
    """Whether a study runs its accuracy probe: always when it chooses the step; with a given step (``--dt`` or
    the config's ``[run] dt``) only when asked, by ``--estimate-error``, ``--accuracy`` or the config's
    ``[accuracy] rel`` (the probe then estimates the given step's error); the study's default REL alone does
    not make a given step pay for a probe."""
    if dt_given is None:
        return True
    accuracy_table = config.get("accuracy", {})
    return bool(getattr(args, "estimate_error", False) or getattr(args, "accuracy", None) is not None
                or (isinstance(accuracy_table, dict) and accuracy_table.get("rel") is not None))


def study_step(setup: StudySetup, args: argparse.Namespace, variant: str, overrides: dict, delays=()):
    """The probe of a study (:meth:`StudySetup.choose_step`) where :func:`probe_wanted`, and the run at its step.

    Returns:
        (the StepChoice, or None where the given step is not probed; the study's run at that step).
    """
    if not probe_wanted(args, setup.config, setup.dt_given):  # the run a probe at the given dt would give
        from types import SimpleNamespace

        return None, setup.run_at(SimpleNamespace(dt=setup.run.dt))
    step = setup.choose_step(variant, overrides, delays)
    return step, setup.run_at(step)


STUDY_KEYS = {"ablation": {"variants": list, "seed": int}, "tune": {"samples": int, "seed": int, "method": str}}


def study_table(config: dict, name: str, path) -> dict:
    """The study options of a configuration file: ``[ablation]`` (variants, seed) or ``[tune]``
    (samples, seed, method); the other keys of the table are the record the commands write
    (:data:`~torch_adaptive.design._config.TABLE_KEYS`; :func:`~torch_adaptive.design._config.load_config` refuses
    unknown ones).

    Raises:
        ValueError: naming the file, if the table or a known key has the wrong type.
    """
    table = config.get(name, {})
    if not isinstance(table, dict):
        raise ValueError(f"--config {path}: '{name}' must be a table ([{name}])")
    for key, kind in STUDY_KEYS[name].items():
        if key in table and (isinstance(table[key], bool) or not isinstance(table[key], kind)):
            raise ValueError(f"--config {path}: [{name}] {key} must be of type {kind.__name__}, got {table[key]!r}")
    return {k: table[k] for k in STUDY_KEYS[name] if k in table}


def design_argument(variant, where: str) -> str:
    """The registry name of the design ``variant`` names (a registered name, an entry point or ``MODULE:ATTR``).

    Raises:
        ValueError: one line naming ``where`` (the flag or config key the name came from).
    """
    from ..design._registry import resolve_design

    try:
        return resolve_design(variant).name
    except ValueError as err:
        prefix = f"variant: unknown variant {variant!r}; "
        if str(err).startswith(prefix):  # the registry's label replaced by where the name was written
            raise ValueError(f"{where} {variant!r}: unknown variant; {str(err)[len(prefix):]}") from None
        raise
