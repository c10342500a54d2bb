"""Output folders that hold one run: atomic files, checks before the work, a manifest marked incomplete.

STYLE §12. Every file of a run is written to a temporary name in its own folder and renamed into place
(:func:`atomic_target`, :func:`write_text_atomic`; ``os.replace`` is atomic on POSIX), so a reader sees the
old file or the new one, never a part. A full disk is a :class:`DiskFullError`, one line naming the folder,
and the temporary file is removed.

A run claims its folder before the work (:func:`claim_folder`):

1. a folder whose ``manifest.json`` records other settings (``settings``: what the command line asked for) is
   refused, naming the difference, unless ``overwrite`` is given; the same settings resume the run (the
   finished chunks are reused, as before);
2. what could fail late is checked: the figure backend (matplotlib importable, drawing on the Agg canvas),
   the writability of every subfolder, the free space (``shutil.disk_usage``) against the run's estimate;
3. only then the folder changes: with ``overwrite`` its old contents are removed whole, stale temporary
   files of killed runs and an earlier ``failures.txt`` are removed, and the manifest is written marked
   incomplete (``"complete": false``).

:func:`~torch_adaptive.design._config.write_manifest` writes the complete manifest last, after the tables
and figures, carrying the claimed settings; so a late failure leaves a manifest marked incomplete, never new
tables beside an old complete manifest. This module imports neither torch nor matplotlib at import time.
"""

from __future__ import annotations

import datetime
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

MANIFEST_NAME = "manifest.json"
FAILURES_NAME = "failures.txt"
MIN_FREE_BYTES = 1 << 20  # the tables, figures and manifest of a run need well under 1 MiB beyond its chunks
_TEMPORARY = re.compile(r"^\..+\.\d+\.tmp(\.[A-Za-z0-9]+)?$")  # .<name>.<pid>.tmp[.<suffix>], see temporary_path
_NO_SPACE = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


class DiskFullError(OSError):
    """No space left on the device of an output folder; ``str()`` is one line naming the folder."""

    def __init__(self, folder, name: str = ""):
        what = f"cannot write {name} into {folder}" if name else f"cannot write into {folder}"
        super().__init__(errno.ENOSPC, f"no space left on device: {what}", str(folder))

    def __str__(self) -> str:
        return self.strerror


def is_disk_full(err: BaseException) -> bool:
    """Whether ``err`` is an OSError of a full device or quota."""
    return isinstance(err, OSError) and err.errno in _NO_SPACE


def temporary_path(path) -> Path:
    """The temporary name of ``path`` while it is written: ``.<name>.<pid>.tmp<suffix>`` in the same folder
    (the same file system, so the rename is atomic; the suffix kept, so that writers that choose the format
    by the suffix, such as ``savefig``, still do)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")


@contextmanager
def atomic_target(path) -> Iterator[Path]:
    """A temporary path to write ``path`` to; renamed into place when the block ends without an error.

    On an error the temporary file is removed; a full disk becomes a :class:`DiskFullError`.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        if is_disk_full(err):
            raise DiskFullError(path.parent) from None
        raise
    tmp = temporary_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as err:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if is_disk_full(err):
            raise DiskFullError(path.parent, path.name) from None
        raise


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_target`); returns ``path``."""
    with atomic_target(path) as tmp:
        tmp.write_bytes(text.encode())
    return Path(path)


def remove_stale_temporaries(folder) -> int:
    """Remove the temporary files (:func:`temporary_path`) that killed runs left under ``folder``; how many."""
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    removed = 0
    for path in folder.rglob(".*.tmp*"):
        if path.is_file() and _TEMPORARY.match(path.name):
            path.unlink(missing_ok=True)
            removed += 1
    return removed


def remove_stale_failures(folder) -> None:
    """Remove ``failures.txt`` of an earlier run (a run without failures leaves none)."""
    (Path(folder) / FAILURES_NAME).unlink(missing_ok=True)


# ----------------------------------------------------------------------------------- checks before the work
def check_figure_backend(what: str = "figures") -> None:
    """Check that matplotlib can draw the figures: importable (a bad ``MPLBACKEND`` fails here), with the Agg
    canvas the figures are drawn on (a non-interactive backend).

    Raises:
        ValueError: naming ``what`` and the reason.
    """
    try:
        import matplotlib  # noqa: F401 - validates MPLBACKEND and matplotlibrc
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure  # noqa: F401
    except Exception as err:  # noqa: BLE001 - any failure to import is the reason
        reason = " ".join(f"{type(err).__name__}: {err}".split())
        if len(reason) > 160:
            reason = reason[:157] + "..."
        raise ValueError(f"{what}: matplotlib cannot draw them ({reason}); set MPLBACKEND=Agg, or skip the "
                         "figures") from None


def _existing_ancestor(path: Path) -> Path:
    while not path.exists() and path.parent != path:
        path = path.parent
    return path


def check_writable(folder, what: str) -> None:
    """Check that ``folder`` is (or can be created as) a folder this process can write into; create nothing.

    Raises:
        ValueError: naming ``what`` and the folder: it or an ancestor is a file, or it cannot be written.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{what} {folder}: exists and is not a folder")
    ancestor = _existing_ancestor(folder)
    if not ancestor.is_dir():
        raise ValueError(f"{what} {folder}: {ancestor} is a file, so the folder cannot be created")
    try:
        handle, probe = tempfile.mkstemp(prefix=".ta-write-check-", dir=ancestor)
        os.close(handle)
        os.remove(probe)
    except OSError as err:
        raise ValueError(f"{what} {folder}: cannot write into {ancestor} ({err.strerror or err})") from None


def check_free_space(folder, needed_bytes: float, what: str) -> None:
    """Check that the device of ``folder`` has ``needed_bytes`` free (``shutil.disk_usage``).

    Raises:
        ValueError: naming ``what``, the folder, the free space and the estimate.
    """
    ancestor = _existing_ancestor(Path(folder))
    free = shutil.disk_usage(ancestor).free
    if free < needed_bytes:
        raise ValueError(f"{what} {folder}: {free / 1e6:.2f} MB free on its device, the run needs about "
                         f"{needed_bytes / 1e6:.2f} MB")


# ----------------------------------------------------------------------------------- one folder, one run
def plain_settings(settings: dict) -> dict:
    """``settings`` as the manifest stores them (a JSON round trip: tuples become lists, keys strings)."""
    return json.loads(json.dumps(settings, sort_keys=True, default=str))


def read_manifest(folder) -> dict | None:
    """The manifest of ``folder`` (None if it has none); an unreadable one is ``{"unreadable": reason}``."""
    path = Path(folder) / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        return {"unreadable": type(err).__name__}
    return manifest if isinstance(manifest, dict) else {"unreadable": "not a JSON object"}


def settings_difference(old: dict, new: dict, limit: int = 4) -> str:
    """The settings that differ, e.g. ``T: 4.0 there, 2.0 here; plants: 16 there, unset here``."""
    def shown(value) -> str:
        return "unset" if value is None else json.dumps(value, sort_keys=True)[:60]

    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    parts = [f"{key}: {shown(old.get(key))} there, {shown(new.get(key))} here" for key in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"{len(keys) - limit} more")
    return "; ".join(parts)


def _clear_folder(folder: Path) -> None:
    """Remove everything inside ``folder`` (the folder itself stays)."""
    for entry in folder.iterdir():
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def mark_incomplete(folder, settings: dict, command=None) -> Path:
    """Write ``folder``'s manifest marked incomplete (``"complete": false``) with the run's ``settings``; the
    rest of an earlier manifest of the same run is kept until the run writes its own."""
    folder = Path(folder)
    previous = read_manifest(folder) or {}
    manifest = previous if previous.get("settings") == settings and "unreadable" not in previous else {}
    manifest = {**manifest, "complete": False, "settings": settings,
                "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    if command is not None:
        manifest.setdefault("command", command if isinstance(command, str) else " ".join(map(str, command)))
    return write_text_atomic(folder / MANIFEST_NAME, json.dumps(manifest, indent=2, allow_nan=True) + "\n")


def mark_complete(folder, settings: dict) -> bool:
    """Mark the manifest of ``folder`` complete if it is the incomplete one of the run ``settings`` (a run whose
    outputs write no manifest of their own at this level); whether it did."""
    manifest = read_manifest(Path(folder))
    if not manifest or manifest.get("complete", True) or manifest.get("settings") != settings:
        return False
    manifest["complete"] = True
    write_text_atomic(Path(folder) / MANIFEST_NAME, json.dumps(manifest, indent=2, allow_nan=True) + "\n")
    return True


def claim_folder(folder, settings: dict | None, *, overwrite: bool = False, flag: str = "--out", figures: bool = True,
                 subfolders: Sequence[str] = (), needed_bytes: float = MIN_FREE_BYTES, command=None) -> Path:
    """Claim ``folder`` for the run ``settings`` before its work (the steps in the module docstring).

    Args:
        folder: the run's output folder (created if missing).
        settings: what defines the run (JSON-serialisable; compared with the manifest's ``settings``); None:
            run the checks only, change nothing.
        overwrite: replace another run's results (the folder's contents are removed whole).
        flag: how messages name the folder. figures: the run draws figures (the backend is checked).
        subfolders: subfolders the run will write (checked with the existing ones).
        needed_bytes: the run's estimate of the space its files take.
        command: the command line, for the incomplete manifest.

    Returns:
        ``folder`` as a Path.

    Raises:
        ValueError: naming ``flag``: another run's folder (and no ``overwrite``), a failed check.
    """
    folder = Path(folder)
    check_writable(folder, flag)
    if settings is None:  # checks only: the claim itself comes later
        manifest, other = None, False
    else:
        settings = plain_settings(settings)
        manifest = read_manifest(folder) if folder.is_dir() else None
        other = manifest is not None and manifest.get("settings") != settings
    if other and not overwrite:
        if "unreadable" in manifest:
            why = f"its {MANIFEST_NAME} is unreadable ({manifest['unreadable']})"
        elif "settings" not in manifest:
            why = "its manifest records no settings (written by an earlier version)"
        else:
            why = settings_difference(manifest["settings"], settings)
        raise ValueError(f"{flag} {folder}: holds the results of another run ({why}); pass --overwrite to "
                         "replace them, or choose another folder")
    if figures:
        check_figure_backend()
    if folder.is_dir():
        for path in sorted(p for p in folder.rglob("*") if p.is_dir()):
            check_writable(path, flag)
    for name in subfolders:
        check_writable(folder / name, flag)
    check_free_space(folder, needed_bytes, flag)
    if settings is None:
        return folder
    # --- every check passed: the folder changes from here on
    folder.mkdir(parents=True, exist_ok=True)
    if other:
        _clear_folder(folder)
    remove_stale_temporaries(folder)
    remove_stale_failures(folder)  # the run writes its own, if a chunk fails
    mark_incomplete(folder, settings, command)
    return folder
