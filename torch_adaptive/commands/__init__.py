"""Subcommands of ``torch-adaptive`` and the argument handling they share.

Each command module exposes ``register(subparsers) -> None`` (adds its parser and
``set_defaults(func=run)``) and ``run(args) -> int``; :mod:`torch_adaptive.cli` lists the modules.
This package holds what several commands need: argument types, the common ``--set`` /
``--config`` / run options, and :func:`resolve_run`, which validates them all before any work
(every problem is a ``ValueError`` naming the value; the CLI prints it and exits with status 2).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

EXAMPLE_NAMES = ("example1", "example2")
DEFAULT_RECORD_EVERY = 0.05


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def add_example_argument(parser: argparse.ArgumentParser) -> None:
    """The positional example (optional when ``--config`` names one)."""
    parser.add_argument("example", nargs="?", default=None, metavar="{" + ",".join(EXAMPLE_NAMES) + "}",
                        help="the paper's example (default: the config file's 'example')")


def add_parameter_arguments(parser: argparse.ArgumentParser) -> None:
    """``--set NAME=VALUE ...`` and ``--config FILE``."""
    parser.add_argument("--set", dest="sets", action="extend", nargs="+", default=[], metavar="NAME=VALUE",
                        help="override a parameter by its spec name, e.g. --set K=5 sigma=0.5 (repeatable)")
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="TOML file: example, variant, [run] (T, dt, record_every, plants), [parameters]")


def add_run_arguments(parser: argparse.ArgumentParser, *, plants: bool = True) -> None:
    """``--variant``, ``--dt``, ``--T`` (and ``--plants``)."""
    parser.add_argument("--variant", default=None,
                        help="variant of spec §8 (default: the config's, else 'proposed')")
    parser.add_argument("--dt", type=positive_float, default=None, help="RK4 step (default: the example's)")
    parser.add_argument("--T", dest="T", type=positive_float, default=None,
                        help="horizon (default: the example's, 20 s / 40 min)")
    if plants:
        parser.add_argument("--plants", type=positive_int, default=None, metavar="N",
                            help="run N copies of the nominal plant in one batch (default 1)")


@dataclass
class RunSetup:
    """Everything a command needs, validated: what to run, with which parameters, how long.

    Attributes:
        example, variant: names. params: resolved parameters (spec names).
        T, dt, record_every: horizon, step, recording interval. steps: T/dt. plants: B.
        transient: T_tr of the metrics. config: the loaded file ({} if none). sets: parsed --set.
    """

    example: str
    variant: str
    params: dict
    T: float
    dt: float
    record_every: float
    steps: int
    plants: int
    transient: float
    config: dict
    sets: dict

    def layout(self) -> dict:
        """The resolved configuration in the TOML layout (for "
          ":func:`~torch_adaptive.config.write_manifest`)."""
        return {"example": self.example, "variant": self.variant,
                "run": {"T": self.T, "dt": self.dt, "record_every": self.record_every, "plants": self.plants},
                "parameters": dict(self.params)}


def _whole_steps(T: float, dt: float, what: str) -> int:
    steps = round(T / dt)
    if steps < 1 or abs(steps * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"{what}={T:g}: expected a whole number of steps dt={dt:g} ({T / dt:g} steps)")
    return steps


def resolve_run(args: argparse.Namespace) -> RunSetup:
    """Validate and resolve example, variant, parameters and run settings (flags > config > defaults).

    Reads ``args.example``, ``args.config``, ``args.sets`` and, where present, ``args.variant``,
    ``args.T``, ``args.dt``, ``args.plants``, ``args.record_every``, ``args.transient``.

    Raises:
        ValueError: naming the offending value (unknown example or variant, unreadable config, malformed
            or unknown --set, bad horizon/step/plant count).
    """
    from ..config import load_config, parse_set, resolve
    from ..variants import VARIANTS

    config = load_config(args.config) if getattr(args, "config", None) else {}
    sets = parse_set(getattr(args, "sets", None) or [])
    example = args.example or config.get("example")
    if example is None:
        raise ValueError(f"example: expected one of {list(EXAMPLE_NAMES)} (positional or 'example' in "
                         "--config)")
    if example not in EXAMPLE_NAMES:
        raise ValueError(f"example: unknown example {example!r}; expected one of {list(EXAMPLE_NAMES)}")
    if args.example and config.get("example") and config["example"] != args.example:
        raise ValueError(f"example: {args.example!r} on the command line but {config['example']!r} in "
                         f"--config {args.config}")
    variant = getattr(args, "variant", None) or config.get("variant") or "proposed"
    if variant not in VARIANTS:
        raise ValueError(f"--variant {variant!r}: unknown variant; expected one of {list(VARIANTS)}")
    params = resolve(example, config, sets)
    from ..examples import get_example

    spec = get_example(example)
    run_table = config.get("run", {})
    dt = getattr(args, "dt", None) or run_table.get("dt", spec.dt)
    T = getattr(args, "T", None) or run_table.get("T", spec.t_end)
    record_every = getattr(args, "record_every", None) or run_table.get("record_every", DEFAULT_RECORD_EVERY)
    plants = getattr(args, "plants", None) or run_table.get("plants", 1)
    for name, value in (("dt", dt), ("T", T), ("record_every", record_every)):
        if not (float(value) > 0 and math.isfinite(float(value))):
            raise ValueError(f"{name}={value!r}: expected a finite number > 0")
    if isinstance(plants, bool) or int(plants) != plants or int(plants) < 1:
        raise ValueError(f"--plants {plants!r}: expected an integer >= 1")
    dt, T, record_every, plants = float(dt), float(T), float(record_every), int(plants)
    steps = _whole_steps(T, dt, "T")
    stride = round(record_every / dt)
    if stride < 1 or abs(stride * dt - record_every) > 1e-9 * max(1.0, record_every):
        raise ValueError(f"record_every={record_every:g}: expected a positive multiple of dt={dt:g}")
    transient = getattr(args, "transient", None)
    transient = spec.transient if transient is None else float(transient)
    return RunSetup(example, variant, params, T, dt, record_every, steps, plants, transient, config, sets)
