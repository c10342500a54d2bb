"""Precompiled steps on disk: a new process loads the compiled step instead of re-running Dynamo.

``torch.compile`` caches inductor's kernels on disk (the FX graph cache), but every new process still traces the
step with Dynamo and AOT autograd before its first call (seconds). :func:`precompiled` builds the step with
``torch.compile(...).aot_compile`` once, saves it under the user cache (``precompiled/``, see
:mod:`torch_adaptive.base._user_cache`) and loads it in later processes (``torch.compiler.load_compiled_function``).

What the saved step does not hold: the step's closure (the system, its per-plant parameters and design gains, the
config). Dynamo lifts every tensor reached through the closure into a graph input, so the saved artifact reads the
closure of the *current* process at each call: the closure's objects are passed as ``external_data`` when saving and
loading (the pickled artifact names them, never copies them). The guards Dynamo saved (tensor shapes, dtypes and
strides, Python constants read from the closure) are checked on the first call of every run; a failed check, or
any failure to save or load, falls back to the ordinary ``torch.compile`` (logged, never raised).

The file's key covers what the traced graph depends on beyond the guards: the package's source digest, the torch
and Python versions, inductor's configuration, the caller's key (the :class:`StepConfig`, the shapes), the system's
class and structure, and the source files of the system's own classes outside the package (a user's plant). Not
covered: a module-level constant or function of a user's module that the step reads through a global (edit it, and
clear the cache).
``$TORCH_ADAPTIVE_PRECOMPILED=off`` (or ``$TORCH_ADAPTIVE_CACHE=off``) turns this off.
"""

from __future__ import annotations

import builtins
import hashlib
import inspect
import io
import logging
import os
import pickle
import sys
import tempfile
import types
from pathlib import Path

import torch
import torch._inductor.config as inductor_config
from torch._dynamo.exc import TensorifyScalarRestartAnalysis

from ..base._provenance import PACKAGE_ROOT, package_source_digest
from ..base._user_cache import OFF, cache_dir

log = logging.getLogger(__name__)
_COVERED = (PACKAGE_ROOT, Path(torch.__file__).resolve().parent)  # by the source digest, the torch version

PRECOMPILED_ENV = "TORCH_ADAPTIVE_PRECOMPILED"
FORMAT = 1  # bump when what is saved changes
RESTARTS = 4  # traces again after Dynamo asked to specialise Python scalars (torch.compile restarts the same way)


def precompiled_dir() -> Path | None:
    """The folder of precompiled steps, or None where the precompiled cache is off."""
    if os.environ.get(PRECOMPILED_ENV, "").strip().lower() in OFF:
        return None
    root = cache_dir()
    return None if root is None else root / "precompiled"


def _describe(value) -> str:
    """Structure (never values) of a step argument: a tensor's shape, stride, dtype, device and grad flag."""
    if isinstance(value, torch.Tensor):
        return f"T{tuple(value.shape)}{value.stride()}{value.dtype}{value.device}{value.requires_grad}"
    return f"{type(value).__qualname__}"


def _outside_code(system) -> list[str]:
    """Digests of the source files, outside the package and torch, of the classes the system is built of (its
    modules' classes and their bases: a user's plant or design, which the package's source digest misses)."""
    objects = list(system.modules()) if isinstance(system, torch.nn.Module) else [system]
    files = set()
    for cls in {c for obj in objects for c in type(obj).__mro__}:
        if cls.__module__ == "builtins":
            continue
        try:
            path = Path(inspect.getsourcefile(cls) or "")
        except (TypeError, OSError):
            path = Path("")
        if not path.is_file():  # e.g. a class defined in __main__ of ``python -c``: its code cannot be keyed
            raise ValueError(f"no source file for {cls.__module__}.{cls.__qualname__}")
        if not any(path.resolve().is_relative_to(root) for root in _COVERED):
            files.add(path.resolve())
    return [f"{path} {hashlib.sha256(path.read_bytes()).hexdigest()}" for path in sorted(files)]


def artifact_key(system, key: tuple, args: tuple) -> str:
    """SHA-256 naming the file of a step: code, versions, the caller's key, the system's structure, the args."""
    parts = [
        f"format {FORMAT}",
        f"source {package_source_digest()}",
        f"torch {torch.__version__} python {sys.version_info[:3]} {torch.get_num_threads()}",
        f"grad {torch.is_grad_enabled()} dtype {torch.get_default_dtype()}",
        # the compiler's settings (the C++ compiler, its flags, ...), as inductor's own FX graph cache keys them
        f"inductor {sorted(inductor_config.save_config_portable().items())!r}",
        f"system {type(system).__module__}.{type(system).__qualname__}",
        f"structure {[getattr(system, name, None) for name in ('n', 'nodes', 'batch')]}",
        f"outside code {_outside_code(system)}",
        f"key {key!r}",
        f"args {[_describe(a) for a in args]}",
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _closure_data(fn) -> dict[str, object]:
    """The contents of ``fn``'s closure cells, by free-variable name (the artifact's external data)."""
    return {name: cell.cell_contents for name, cell in zip(fn.__code__.co_freevars, fn.__closure__ or ())}


def _code_digest(code: types.CodeType) -> str:
    """SHA-256 of a code object's bytecode, names and constants (nested code objects by their own digest: their
    ``repr`` holds an address), the same in every process."""
    consts = [_code_digest(c) if isinstance(c, types.CodeType)
              else repr(sorted(map(repr, c))) if isinstance(c, frozenset)  # its repr's order follows the hash seed
              else repr(c) for c in code.co_consts]
    text = repr((code.co_name, code.co_names, code.co_varnames, code.co_freevars, consts))
    return hashlib.sha256(code.co_code + text.encode()).hexdigest()


def _identity(value) -> str | None:
    """What an identity guard checked, comparable across processes; None where the object has no such name.

    A function: its module, qualified name and a digest of its code (a user's function outside the package is
    not covered by the source digest); a class or module: its name; another object: its type and ``repr`` unless
    that shows an address.
    """
    if isinstance(value, types.FunctionType):
        return f"function {value.__module__}.{value.__qualname__} {_code_digest(value.__code__)[:16]}"
    if isinstance(value, type):
        return f"class {value.__module__}.{value.__qualname__}"
    if isinstance(value, types.ModuleType):
        return f"module {value.__name__}"
    text = repr(value)
    return None if " at 0x" in text else f"{type(value).__module__}.{type(value).__qualname__} {text}"


def _evaluate(name: str, f_locals: dict):
    """The object a (non-global) guard's source names, read from the current call's locals and closure."""
    return eval(name, {"__builtins__": builtins}, dict(f_locals))  # noqa: S307 (Dynamo's own source text)


class Precompiled:
    """A step built by ``aot_compile`` (saved to or loaded from ``path``), with the ordinary compile as fallback.

    Call it like the compiled step. :meth:`begin` must be called before the first call of each run: it checks the
    saved guards against the arguments (once; later calls of the run skip the check, as the ordinary path does
    with ``skip_guard_eval_unsafe``) and falls back to ``fallback()`` where the check fails.

    The guards ``aot_compile`` cannot save (on the identity of functions, classes and objects: e.g. which
    Nussbaum function a design's controller calls) are recorded in the file as ``(source, identity)`` pairs
    (:func:`_identity`) and compared before a loaded step is used; a step with such a guard on an object without
    a comparable identity is not saved. Dropped guards on globals are covered by the key (the package source,
    the torch version).
    """

    def __init__(self, fn, fallback, directory: Path, system, key: tuple, options: dict) -> None:
        self.fn, self.make_fallback, self.options = fn, fallback, options
        self.directory, self.system, self.key = directory, system, key
        self.path: Path | None = None  # named at the first call (from the arguments' structure)
        self.aot = None  # the AOTCompiledFunction, once built or loaded
        self.fallback = None  # the ordinary torch.compile'd step, once the precompiled one failed
        self.source = None  # "loaded", "saved", "compiled" (not saved) or "fallback"
        self.checked = False

    def _use_fallback(self, why: str) -> None:
        log.warning("precompiled step: %s; using torch.compile", why)
        self.aot, self.source = None, "fallback"
        self.fallback = self.make_fallback()

    def _load(self, args: tuple, external: dict) -> bool:
        try:
            with open(self.path, "rb") as f:
                saved = pickle.load(f)
            if saved.get("format") != FORMAT:
                raise ValueError(f"format {saved.get('format')!r}, expected {FORMAT}")
            aot = torch.compiler.load_compiled_function(io.BytesIO(saved["artifact"]), f_globals=self.fn.__globals__,
                                                        external_data=external)
            f_locals = aot.prepare_f_locals(*args)
            for name, identity in saved["identities"]:
                now = _identity(_evaluate(name, f_locals))
                if now != identity:
                    raise ValueError(f"{name} is {now}, the saved step's is {identity}")
        except Exception as err:  # a stale or broken file, another design: compile again (and overwrite it)
            log.warning("precompiled step: not loading %s (%s: %s)", self.path, type(err).__name__, str(err)[:300])
            return False
        self.aot, self.source = aot, "loaded"
        return True

    def _build(self, args: tuple) -> None:
        self.path = self.directory / f"{artifact_key(self.system, self.key, args)}.pt2"
        external = _closure_data(self.fn)
        if self.path.exists() and self._load(args, external):
            return
        dropped: list = []

        def keep(entries):  # aot_compile's default filter, recording what it drops
            from torch._dynamo.guards import CheckFunctionManager

            out = [not (e.is_global or e.guard_type in CheckFunctionManager.UNSUPPORTED_SERIALIZATION_GUARD_TYPES)
                   for e in entries]
            dropped.extend(e for e, k in zip(entries, out) if not k)
            return out

        compiled = torch.compile(self.fn, fullgraph=True, dynamic=False,
                                 options=dict(self.options, guard_filter_fn=keep))
        for attempt in range(RESTARTS + 1):
            dropped.clear()
            try:
                self.aot = compiled.aot_compile((args, {}))
                break
            except TensorifyScalarRestartAnalysis:  # as torch.compile does: trace again, the scalars specialised
                if attempt == RESTARTS:
                    raise
        self.source = "compiled"
        identities = sorted({(e.name, _identity(e.value)) for e in dropped if not e.is_global and e.has_value})
        unnamed = [name for name, identity in identities if identity is None]
        if unnamed:
            log.warning("precompiled step: not saved, guards on objects without a name (%s)", unnamed[:3])
            return
        try:
            artifact = type(self.aot).serialize(self.aot, external).serialized_data
            data = pickle.dumps({"format": FORMAT, "identities": identities, "artifact": artifact})
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=self.path.parent, delete=False, suffix=".tmp") as f:
                f.write(data)
            os.replace(f.name, self.path)  # atomic: a concurrent reader sees the old file or the new one
            self.source = "saved"
        except Exception as err:
            log.warning("precompiled step: saving %s failed (%s: %s)", self.path, type(err).__name__,
                        str(err)[:300])

    def begin(self) -> None:
        """A new run: check the guards on its first call."""
        self.checked = False

    def __call__(self, *args):
        if self.fallback is not None:
            return self.fallback(*args)
        if not self.checked:
            if self.aot is None:
                try:
                    self._build(args)
                except Exception as err:
                    self._use_fallback(f"aot_compile failed ({type(err).__name__}: {str(err)[:300]})")
                    return self.fallback(*args)
            try:
                ok, why = self.aot.guard_check(*args), ""
                if not ok:
                    why = str(self.aot._artifacts.guard_manager.check_verbose(self.aot.prepare_f_locals(*args)))
            except Exception as err:
                ok, why = False, f"{type(err).__name__}: {err}"
            if not ok:
                self._use_fallback(f"the saved guards fail ({why[:300]})")
                return self.fallback(*args)
            self.checked = True
        return self.aot.fn(*args)  # the guards passed on this run's first call (see begin)


def precompiled(fn, fallback, system, key: tuple, options: dict) -> Precompiled | None:
    """A :class:`Precompiled` step for ``fn`` (its file is named at the first call, from the arguments), or None
    where the precompiled cache is off (the caller uses ``fallback()``, the ordinary ``torch.compile``)."""
    root = precompiled_dir()
    return None if root is None else Precompiled(fn, fallback, root, system, key, options)
