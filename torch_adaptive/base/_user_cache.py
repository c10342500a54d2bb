"""Where a user's on-disk caches live (never the repository).

``cache_dir()``: ``$TORCH_ADAPTIVE_CACHE`` (a folder; ``off`` turns the caches off), else
``$XDG_CACHE_HOME/torch_adaptive``, else ``~/.cache/torch_adaptive``. The accuracy probe keeps its runs under
``probe/`` (:mod:`torch_adaptive.studies._accuracy`, keyed by everything a run depends on, the package source
included). This module imports neither torch nor anything of the package.
"""

from __future__ import annotations

import os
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
