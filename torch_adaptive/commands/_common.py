"""Command-line helpers shared by the commands: where a value came from, and its check.

A value the user wrote (a flag, a key of ``--config``) is used as written or refused with a one-line error
naming it (``[run] plants = 0: expected an integer >= 1``); only an absent value (None) takes the default.
Nothing here imports torch.
"""

from __future__ import annotations

import numbers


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
