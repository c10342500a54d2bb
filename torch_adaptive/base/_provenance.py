"""The code a result comes from: a digest of the package's source, and whether the git tree was modified.

The digest is the one the study chunks are keyed on (:func:`torch_adaptive.studies._sweep.code_identity`) and
the one the run manifest records (:func:`torch_adaptive.design._config.write_manifest`), so a manifest names the
code of the chunks beside it. This module imports neither torch nor anything of the package.
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # torch_adaptive/, whose source is hashed into every chunk key


def source_digest(root: Path) -> str:
    """SHA-256 (hex) of the ``*.py`` files under ``root``: their paths (relative, sorted) and contents.

    Each file contributes ``path NUL sha256(content)``, so a renamed, added, removed or edited
    file changes the digest, while ``__pycache__`` and other non-source files do not.
    """
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py"), key=lambda p: p.relative_to(root).as_posix()):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def package_source_digest() -> str:
    """:func:`source_digest` of the installed package (computed once per process)."""
    return source_digest(PACKAGE_ROOT)


def git_tree_modified(cwd=None) -> bool | None:
    """Whether the git checkout holding the package has changes to tracked files (``git status --porcelain
    --untracked-files=no`` prints something); None outside a git checkout or without git."""
    cwd = Path(cwd) if cwd is not None else PACKAGE_ROOT
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                             capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return bool(out.stdout.strip())
