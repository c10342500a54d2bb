"""The on-disk caches of a user: where they live, and the keys that keep a stale artifact from being reused.

``cache_dir()``: ``$TORCH_ADAPTIVE_CACHE`` (a folder; ``off`` turns every cache off), else
``$XDG_CACHE_HOME/torch_adaptive``, else ``~/.cache/torch_adaptive``; never the repository. Two caches use it:

* ``probe/``: the accuracy probe's runs (:mod:`torch_adaptive.studies._accuracy`), one JSON file a run;
* ``steps/``: the compiled step of the simulator (:func:`compiled_step`): an AOTInductor package (``.pt2``) a
  key, so that a new process loads the step in a fraction of a second instead of tracing and compiling it again
  (torch.compile traces its function anew in every process, ~6 s for the Example 2 step even with inductor's
  FX graph cache warm).

A key (:func:`artifact_key`) is the SHA-256 of a JSON record of everything the artifact depends on: the package
source digest (:func:`~torch_adaptive.base._provenance.package_source_digest`), the torch version, the
machine (CPU architecture and the vector ISA inductor compiles for), and what the caller adds (the step
configuration, the system's structure, shapes and dtypes). The values of the system's buffers are not part
of it: they are the package's constants, loaded from the live system on every use.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
from pathlib import Path

CACHE_ENV = "TORCH_ADAPTIVE_CACHE"
OFF = ("off", "0", "none", "false")


def cache_dir() -> Path | None:
    """The cache folder (not created here), or None where ``$TORCH_ADAPTIVE_CACHE`` is ``off``."""
    given = os.environ.get(CACHE_ENV, "").strip()
    if given.lower() in OFF:
        return None
    if given:
        return Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base).expanduser() if base else Path.home() / ".cache") / "torch_adaptive"


@functools.lru_cache(maxsize=1)
def machine_identity() -> str:
    """The machine a compiled artifact is built for: OS, architecture, torch version and inductor's CPU ISA."""
    import torch

    try:
        from torch._inductor.cpu_vec_isa import pick_vec_isa

        isa = str(pick_vec_isa())
    except Exception:  # noqa: BLE001 - an ISA probe that fails only makes the key coarser
        isa = "unknown"
    return f"{platform.system()} {platform.machine()} torch {torch.__version__} isa {isa}"


def artifact_key(**parts) -> str:
    """SHA-256 (hex) of ``parts`` with the code and the machine (:func:`machine_identity`): any changed part, a
    changed source file of the package, another torch or another CPU ISA gives another key."""
    from ..base._provenance import package_source_digest

    record = {"source": package_source_digest(), "machine": machine_identity(), **parts}
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=repr).encode()).hexdigest()
