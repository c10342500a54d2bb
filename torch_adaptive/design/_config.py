"""Run configurations: TOML files, ``--set NAME=VALUE`` overrides, parameter resolution, run manifests.

A configuration file has the layout (every part optional)::

    example = "example2"
    variant = "proposed"

    [run]
    T = 40.0            # horizon
    dt = 2e-3           # RK4 step
    record_every = 0.05 # recording interval of the CSV
    plants = 1          # B, copies of the nominal plant
    transient = 10.0    # T_tr of the metrics (default: the example's, or T/4 where that leaves < T/2)
    path = "compiled"   # simulator path ("auto", "fused", "compiled", "torchdiffeq"; default "auto")

    [parameters]        # spec names (docs/method.md#examples; torch_adaptive.design._parameters.PARAMETERS)
    K = 45.0
    sigma = 6.8

    [accuracy]          # written by a run that probed its step (torch_adaptive.studies._accuracy)
    rel = 1e-3          # the setting: a replay estimates the error at [run] dt again
    error = 6.5e-4      # the rest is a record: the estimate, where it was measured, whether it met rel

    [tune]              # tune's settings (samples, seed, method) and, in the files it writes, a record
    [ablation]          # ablate's settings (variants, seed) and, in the files it writes, a record
    [margins]           # margins' grid (variants, tau_scales, u_limits, plants, seed)

Every key and table is checked (:data:`TABLE_KEYS`): an unknown one is an error naming it, with the
closest known name ("unknown table [paramters] (did you mean [parameters]?)"), so that a typo never
runs the defaults. Parameters are resolved as: the example's defaults, then the file's
``[parameters]`` table, then the ``--set`` items
(:func:`torch_adaptive.design._examples.resolve_config`, which knows the example; an unknown name is an error with
a did-you-mean too). This module reads and writes files only: it imports neither torch nor the registry.
:func:`write_manifest` records a run (resolved config, seed, versions, git
revision, command line, date) so that it can be repeated with
``torch-adaptive simulate --config OUT/config.toml``.
"""

from __future__ import annotations

import datetime
import difflib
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
RUN_KEYS = ("T", "dt", "record_every", "plants", "transient", "path")
RUN_FLAGS = ("T", "dt", "record_every", "plants", "transient")  # the [run] keys that simulate has a flag for
RUN_PATHS = ("auto", "fused", "compiled", "torchdiffeq")  # torch_adaptive.sim._simulate.PATHS (not imported: torch)
# The keys of each table (``[parameters]`` is checked by examples.resolve_config, which knows the example). The
# study tables hold the command's settings (tune: samples, seed, method; ablation: variants, seed; margins: its grid)
# and the record the commands write (the searched parameters, T_tr, best candidate; the population, path, tuned
# sets). A command that writes a new key or table must add it here, or its own config.toml is refused.
TABLE_KEYS = {
    "run": RUN_KEYS,
    "accuracy": ("rel", "source", "error", "error_dt", "meets"),  # accuracy.StepChoice.config_table
    "tune": ("samples", "seed", "method", "parameters", "transient", "candidate", "score_rms_z1",
             # the objective, constraints and the winner's record (studies._tuning: best_config, TuningPlan.record)
             "objective", "plants", "population_seed", "max_frac_sat", "max_tv", "score", "status", "warning",
             "error", "error_rel", "error_dt", "score_half_dt",
             "refine", "budget", "refined", "refined_from"),  # tune --refine: the settings, the plant-step account
    "ablation": ("variants", "seed", "plants", "transient", "path", "population", "tuned"),
    "margins": ("variants", "tau_scales", "u_limits", "plants", "seed"),  # commands/margins.py
    "search": ("candidate", "score_rms_z1"),  # the best.toml record of earlier versions (now in [tune])
}
TOP_KEYS = ("example", "variant", "parameters", *TABLE_KEYS)
MANIFEST_NAME = "manifest.json"
CONFIG_NAME = "config.toml"


def load_config(path) -> dict:
    """Read a configuration file (TOML, layout in the module docstring).

    Args:
        path: the file.

    Returns:
        The parsed table; ``run`` and ``parameters`` are dicts when present.

    Raises:
        ValueError: naming the path, if the file is missing, unreadable, not valid TOML, has an unknown
            key or table (:func:`check_layout`, with a did-you-mean), or a known key has the wrong type
            (``example``/``variant`` not strings, ``run``/``parameters`` not tables, a non-numeric ``[run]``
            value, a ``[run] path`` that is not a simulator path).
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
    check_layout(config, f"--config {path}")
    for key in ("example", "variant"):
        if key in config and not isinstance(config[key], str):
            raise ValueError(f"--config {path}: '{key}' must be a string, got {config[key]!r}")
    for key, value in config.get("run", {}).items():
        if key == "path":
            if value not in RUN_PATHS:
                raise ValueError(f"--config {path}: [run] path must be one of {list(RUN_PATHS)}, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"--config {path}: [run] {key} must be a number, got {value!r}")
    rel = config.get("accuracy", {}).get("rel")
    if rel is not None and (isinstance(rel, bool) or not isinstance(rel, numbers.Real) or not 0 < rel < 1):
        raise ValueError(f"--config {path}: [accuracy] rel must be a relative error in (0, 1), got {rel!r}")
    return config


def did_you_mean(name: str, choices, *, table: bool = False) -> str:
    """`` (did you mean X?)`` for the known name closest to ``name`` (difflib; case-insensitive), else ``""``.

    Args:
        table: write the suggestion as a table, ``[X]``, where X is one of :data:`TABLE_KEYS` or ``parameters``.
    """
    choices = [str(c) for c in choices]
    folded = {c.lower(): c for c in choices}
    match = [folded[name.lower()]] if name.lower() in folded else difflib.get_close_matches(name, choices, n=1)
    if not match:
        match = [folded[m] for m in difflib.get_close_matches(name.lower(), list(folded), n=1)]
    if not match:
        return ""
    shown = f"[{match[0]}]" if table and (match[0] in TABLE_KEYS or match[0] == "parameters") else match[0]
    return f" (did you mean {shown}?)"


def check_layout(config: dict, source: str = "--config") -> None:
    """Check that a parsed configuration has only known tables and keys (:data:`TOP_KEYS`, :data:`TABLE_KEYS`).

    ``[parameters]`` is checked by :func:`torch_adaptive.design._examples.resolve_config` (its names depend on the
    example); the nested tables of a
    study record (``[ablation] population``, ``tuned``) are not looked into.

    Raises:
        ValueError: naming ``source`` and the unknown key or table, with the closest known name, e.g.
            ``unknown table [paramters] (did you mean [parameters]?)`` or ``unknown key 'varient' (did you mean
            variant?)``; or if a table is not a table.
    """
    for key, value in config.items():
        if key in TOP_KEYS:
            continue
        if isinstance(value, dict):
            raise ValueError(f"{source}: unknown table [{key}]{did_you_mean(key, TOP_KEYS, table=True)}; "
                             f"expected some of {', '.join(f'[{t}]' for t in ('parameters', *TABLE_KEYS))}")
        owners = [table for table, keys in TABLE_KEYS.items() if key in keys]
        hint = f" (did you mean [{owners[0]}] {key}?)" if owners else did_you_mean(key, TOP_KEYS, table=True)
        raise ValueError(f"{source}: unknown key '{key}'{hint}; expected some of {list(TOP_KEYS)}")
    for table in ("parameters", *TABLE_KEYS):
        if table in config and not isinstance(config[table], dict):
            raise ValueError(f"{source}: '{table}' must be a table ([{table}]), got {config[table]!r}")
    for table, keys in TABLE_KEYS.items():
        unknown = [key for key in config.get(table, {}) if key not in keys]
        if unknown:
            key = unknown[0]
            raise ValueError(f"{source}: unknown key '{key}' in [{table}]{did_you_mean(key, keys)}; expected some "
                             f"of {list(keys)}")


def recorded_transient(config: dict, source: str = "--config") -> tuple[float, str] | None:
    """The T_tr a configuration records, and where: ``[run] transient``, else the transient of the study that
    wrote the file (``[tune] transient`` of tune's best.toml and config.toml, ``[ablation] transient``).

    Returns:
        (T_tr, e.g. ``"[run] transient"``), or None where the file records none.

    Raises:
        ValueError: naming ``source`` and the key, if the value is not a finite number >= 0.
    """
    for table in ("run", "tune", "ablation"):
        value = config.get(table, {}).get("transient")
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
                math.isfinite(value) and value >= 0):
            raise ValueError(f"{source}: [{table}] transient must be a finite number >= 0, got {value!r}")
        return float(value), f"[{table}] transient"
    return None


def recorded_path(config: dict) -> str | None:
    """The simulator path a configuration records (fused and compiled differ in the last bits): ``[run] path``,
    else that of the study that wrote the file: ``[ablation] path``, or ``"fused"`` for tune's files (a ``[tune]``
    record with a transient: tune runs its candidates on the study path, fused unless ``[run] path`` says
    otherwise). None where the file records none (``"auto"`` then)."""
    if "path" in config.get("run", {}):
        return config["run"]["path"]
    path = config.get("ablation", {}).get("path")
    if path is not None:
        if path not in RUN_PATHS:
            raise ValueError(f"--config: [ablation] path must be one of {list(RUN_PATHS)}, got {path!r}")
        return path
    return "fused" if "transient" in config.get("tune", {}) else None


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
        accuracy: the step probe's record (:meth:`~torch_adaptive.studies._accuracy.StepChoice.describe`: chosen dt,
            rel, error estimate, per-metric errors, meets flag, probe cost), the manifest's ``accuracy``.

    Returns:
        The path of ``manifest.json``. ``config.toml`` beside it holds the resolved configuration
        (None values left out) and is accepted by ``simulate --config``. Both are written atomically, the
        manifest last (``"complete": true``, the source digest the chunks are keyed on, ``git_modified``);
        the ``settings`` of the run's claim (:func:`~torch_adaptive.design._files.claim_folder`) are kept.
    """
    import tomli_w

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    config = _plain(as_layout(resolved))
    if command is None:
        command = sys.argv
    if not isinstance(command, str):
        command = " ".join(str(part) for part in command)
    from ..base._provenance import git_tree_modified, package_source_digest
    from ._files import read_manifest, write_text_atomic

    previous = read_manifest(out_dir) or {}
    manifest = {
        "complete": True,  # written last, after the run's other files (design/_files.py)
        "config": config,
        "seed": seed,
        "versions": package_versions(),
        "git_revision": git_revision(),
        "git_modified": git_tree_modified(),  # tracked files changed since git_revision (None: no checkout)
        "source_digest": package_source_digest(),  # the digest in the code identity the chunks are keyed on
        "command": command,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    if accuracy is not None:
        manifest["accuracy"] = _plain(accuracy)
    if not previous.get("complete", True) and "settings" in previous:  # the run's claim (design/_files.py)
        manifest["settings"] = previous["settings"]
    write_text_atomic(out_dir / CONFIG_NAME, tomli_w.dumps(_drop_none(config)))
    return write_text_atomic(out_dir / MANIFEST_NAME, json.dumps(manifest, indent=2, allow_nan=True) + "\n")
