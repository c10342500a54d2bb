"""Run configurations: TOML files, ``--set NAME=VALUE`` overrides, parameter resolution, run manifests.

A configuration file has the layout (every part optional)::

    example = "example2"
    variant = "proposed"

    [run]
    T = 40.0            # horizon
    dt = 2e-3           # RK4 step
    record_every = 0.05 # recording interval of the CSV
    plants = 1          # B, copies of the nominal plant

    [parameters]        # spec names (CONTROLLER.md §11), see ``get_example(name).defaults()``
    K = 45.0
    sigma = 6.8

    [accuracy]          # written by a run that probed its step (torch_adaptive.accuracy)
    rel = 1e-3          # the setting: a replay estimates the error at [run] dt again
    error = 6.5e-4      # the rest is a record: the estimate, where it was measured, whether it met rel

Parameters are resolved as: the example's defaults, then the file's ``[parameters]`` table, then
the ``--set`` items (:func:`resolve`). :func:`write_manifest` records a run (resolved config,
seed, versions, git revision, command line, date) so that it can be repeated with
``torch-adaptive simulate --config OUT/config.toml``.
"""

from __future__ import annotations

import datetime
import json
import math
import numbers
import platform
import subprocess
import sys
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

LAYOUT_KEYS = ("example", "variant", "run", "parameters", "accuracy")
RUN_KEYS = ("T", "dt", "record_every", "plants")
MANIFEST_NAME = "manifest.json"
CONFIG_NAME = "config.toml"


def load_config(path) -> dict:
    """Read a configuration file (TOML, layout in the module docstring).

    Args:
        path: the file.

    Returns:
        The parsed table; ``run`` and ``parameters`` are dicts when present.

    Raises:
        ValueError: naming the path, if the file is missing, unreadable, not valid TOML, or a known
            key has the wrong type (``example``/``variant`` not strings, ``run``/``parameters`` not
            tables, an unknown key in ``[run]``).
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else type(err).__name__
        raise ValueError(f"--config {path}: cannot read the file ({reason})") from None
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"--config {path}: not valid TOML ({err})") from None
    for key in ("example", "variant"):
        if key in config and not isinstance(config[key], str):
            raise ValueError(f"--config {path}: '{key}' must be a string, got {config[key]!r}")
    for key in ("run", "parameters", "accuracy"):
        if key in config and not isinstance(config[key], dict):
            raise ValueError(f"--config {path}: '{key}' must be a table ([{key}]), got {config[key]!r}")
    unknown = sorted(set(config.get("run", {})) - set(RUN_KEYS))
    if unknown:
        raise ValueError(f"--config {path}: unknown key(s) {unknown} in [run]; expected some of "
                         f"{list(RUN_KEYS)}")
    for key, value in config.get("run", {}).items():
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"--config {path}: [run] {key} must be a number, got {value!r}")
    rel = config.get("accuracy", {}).get("rel")
    if rel is not None and (isinstance(rel, bool) or not isinstance(rel, numbers.Real) or not 0 < rel < 1):
        raise ValueError(f"--config {path}: [accuracy] rel must be a relative error in (0, 1), got {rel!r}")
    return config


def parse_value(text: str) -> float | str:
    """A ``--set`` value: a float where it parses as one, else the stripped string."""
    text = text.strip()
    try:
        return float(text)
    except ValueError:
        return text


def parse_set(items: list[str] | None) -> dict:
    """Parse ``--set`` items ``NAME=VALUE`` into {NAME: value} (float where possible, else str).

    Raises:
        ValueError: naming the item, if it has no ``=``, an empty name, or an empty value.
    """
    out: dict = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name or not value.strip():
            raise ValueError(f"--set {item!r}: expected NAME=VALUE, e.g. --set K=5")
        out[name] = parse_value(value)
    return out


def _coerce_parameter(example: str, name: str, value, default, source: str):
    """A parameter value as a float (or None where the default is None, e.g. ``sigma_s1``)."""
    if isinstance(value, str):
        if default is None and value.lower() in ("none", "default"):
            return None
        raise ValueError(f"{source} {name}={value}: expected a number for {example}")
    if value is None:
        if default is None:
            return None
        raise ValueError(f"{source} {name}: expected a number for {example}, got None")
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{source} {name}={value!r}: expected a number for {example}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{source} {name}={value}: expected a finite number for {example}")
    return value


def resolve(example: str, config: dict | None, sets: dict) -> dict:
    """The example's parameters: defaults, then the config's ``[parameters]``, then ``--set``.

    Args:
        example: ``"example1"`` or ``"example2"`` (any name that
            :func:`~torch_adaptive.examples.get_example` knows).
        config: a loaded configuration (:func:`load_config`) or None.
        sets: parsed ``--set`` items (:func:`parse_set`).

    Returns:
        Spec name -> float (None where the default is None and nothing was set: ``sigma_s1`` = sigma).

    Raises:
        ValueError: for an unknown example, an unknown parameter name, or a non-numeric value.
    """
    from .examples import get_example

    spec = get_example(example)
    defaults = spec.defaults()
    params = dict(defaults)
    layers = [("[parameters]", (config or {}).get("parameters", {})), ("--set", sets or {})]
    for source, table in layers:
        for name, value in table.items():
            if name not in defaults:
                raise ValueError(f"{source} {name}: unknown parameter for {spec.name}; "
                                 f"expected one of {sorted(defaults)}")
            params[name] = _coerce_parameter(spec.name, name, value, defaults[name], source)
    return params


def _plain(value):
    """A JSON/TOML-friendly copy: tensors and numpy scalars to floats/lists, paths to strings."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        return _plain(value.tolist())
    if isinstance(value, bool) or value is None or isinstance(value, (int, float, str)):
        return value
    if isinstance(value, numbers.Real):
        return float(value)
    return str(value)


def _drop_none(value):
    """TOML has no null: drop None entries (a None parameter means 'the default')."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none(v) for v in value if v is not None]
    return value


def as_layout(resolved: dict) -> dict:
    """A resolved configuration in the file layout; a flat parameter dict becomes ``[parameters]``."""
    if any(key in resolved for key in LAYOUT_KEYS):
        return dict(resolved)
    return {"parameters": dict(resolved)}


def git_revision(cwd=None) -> str:
    """``git rev-parse HEAD`` of the package's checkout, or ``"unknown"``."""
    cwd = Path(cwd) if cwd is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    revision = out.stdout.strip()
    return revision if out.returncode == 0 and revision else "unknown"


def package_versions() -> dict:
    """Versions of python, torch, torchdiffeq, numpy, pandas ("not installed" where absent)."""
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in ("torch", "torchdiffeq", "numpy", "pandas"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def write_manifest(out_dir, resolved: dict, *, seed=None, command=None, accuracy: dict | None = None) -> Path:
    """Write ``manifest.json`` and ``config.toml`` describing a run into ``out_dir``.

    Args:
        out_dir: the output folder (created if missing).
        resolved: the resolved configuration, in the file layout (``example``, ``variant``, ``run``,
            ``parameters``, ``accuracy``) or a flat dict of parameters (written as ``[parameters]``).
        seed: the random seed of the run, if any.
        command: the command line (a string or a list of arguments; default ``sys.argv``).
        accuracy: the step probe's record (:meth:`~torch_adaptive.accuracy.StepChoice.describe`: chosen dt,
            rel, error estimate, per-metric errors, meets flag, probe cost), the manifest's ``accuracy``.

    Returns:
        The path of ``manifest.json``. ``config.toml`` beside it holds the resolved configuration
        (None values left out) and is accepted by ``simulate --config``.
    """
    import tomli_w

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = _plain(as_layout(resolved))
    if command is None:
        command = sys.argv
    if not isinstance(command, str):
        command = " ".join(str(part) for part in command)
    manifest = {
        "config": config,
        "seed": seed,
        "versions": package_versions(),
        "git_revision": git_revision(),
        "command": command,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    if accuracy is not None:
        manifest["accuracy"] = _plain(accuracy)
    path = out_dir / MANIFEST_NAME
    path.write_text(json.dumps(manifest, indent=2, allow_nan=True) + "\n")
    (out_dir / CONFIG_NAME).write_text(tomli_w.dumps(_drop_none(config)))
    return path
