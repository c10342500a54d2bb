"""User examples and designs wherever a built-in one goes: registration, entry points and ``MODULE:ATTR``.

Three routes make a user's :class:`~torch_adaptive.design._examples.ExampleSpec` or
:class:`~torch_adaptive.design._variants.Design` known by name to every function, study and command:

* :func:`register_example` / :func:`register_design`, called from the user's code;
* the entry-point groups ``torch_adaptive.examples`` and ``torch_adaptive.designs`` of an installed
  distribution (``[project.entry-points."torch_adaptive.examples"] arm = "mylab.plants:ARM"``), read once, on
  the first look-up of a name the library does not know, and each loaded when its name is looked up;
* ``MODULE:ATTR`` text (:func:`resolve_example`, :func:`resolve_design`), as the command line and config files
  take it: the module is imported from the working directory (put on ``sys.path``, where it stays, so that a
  process pool's workers, which inherit ``sys.path``, import it too) or from the installed packages.

A loaded object is registered under its own name (``ExampleSpec.name``; ``Design.name``, else the attribute's
name), so tables and folders use that name. Every error is a one-line ``ValueError`` naming what was expected.
:func:`user_code_digest` hashes the source of the modules a user object comes from, so that a chunk computed
with a user's plant or design is recomputed when that source changes
(:class:`~torch_adaptive.studies._sweep.ChunkTask`).
"""

from __future__ import annotations

import hashlib
import importlib
import os
import sys
from dataclasses import replace
from pathlib import Path

from ._examples import EXAMPLES, ExampleSpec
from ._variants import DESIGNS, Design

EXAMPLE_GROUP = "torch_adaptive.examples"
DESIGN_GROUP = "torch_adaptive.designs"
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # torch_adaptive/: its source is in the code identity already


class _Registry:
    """The user-registered examples and designs (the built-in designs stay in ``DESIGNS``, which this
    extends), the entry points not yet loaded, and the module each loaded object came from."""

    def __init__(self) -> None:
        self.examples: dict[str, ExampleSpec] = {}
        self.user_designs: set[str] = set()
        self.origins: dict[tuple[str, str], str] = {}  # (kind, name) -> the module it was loaded from
        self.entry_points: dict[str, dict] | None = None  # group -> name -> EntryPoint (read once)
        self.texts: dict[tuple[str, str], str] = {}  # (kind, name) -> the MODULE:ATTR it was loaded from


_REGISTRY = _Registry()


# ------------------------------------------------------------------------------------------------ the API
def register_example(spec: ExampleSpec, name: str | None = None) -> ExampleSpec:
    """Make ``spec`` known by ``name`` (default: ``spec.name``) to every function and command.

    Raises:
        ValueError: if ``spec`` is not an ExampleSpec, or the name is a built-in example's or another
            registered example's (registering an equal spec again is allowed).
    """
    if not isinstance(spec, ExampleSpec):
        raise ValueError(f"example: expected an ExampleSpec, got {type(spec).__name__}")
    name = spec.name if name is None else name
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    if name != spec.name:
        spec = replace(spec, name=name)
    builtin = EXAMPLES.get(name) or (_chain(name) if name.startswith("chain") else None)
    held = builtin or _REGISTRY.examples.get(name)
    if held is not None and held != spec:
        raise ValueError(f"example: the name {name!r} is taken by {'a built-in' if builtin else 'another'} "
                         f"example; give ExampleSpec.name another value")
    _REGISTRY.examples[name] = spec
    return spec


def register_design(name: str, design: Design) -> Design:
    """Make ``design`` known as ``name`` (a ``--variant`` / ``--variants`` name); returns it, named ``name``.

    Raises:
        ValueError: if ``design`` is not a Design, or ``name`` is a built-in design's or another registered
            design's (registering an equal design again is allowed).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"name: expected a non-empty string without ':', got {name!r}")
    if not isinstance(design, Design):
        raise ValueError(f"design: expected a Design, got {type(design).__name__}")
    design = replace(design, name=name) if design.name != name else design
    held = DESIGNS.get(name)
    if held is not None and held != design:
        owner = "another registered" if name in _REGISTRY.user_designs else "a built-in"
        raise ValueError(f"design: the name {name!r} is taken by {owner} design; register it under another "
                         f"name")
    DESIGNS[name] = design
    _REGISTRY.user_designs.add(name)
    return design


def resolve_example(text) -> ExampleSpec:
    """The example ``text`` names: an ExampleSpec as it is, a known name, or ``MODULE:ATTR`` (imported and
    registered under its ``name``).

    Raises:
        ValueError: one line: a malformed ``MODULE:ATTR``, the module's own import error, no such attribute,
            an attribute that is not an ExampleSpec, an unknown name.
    """
    if isinstance(text, ExampleSpec):
        return text
    if not isinstance(text, str):
        raise ValueError(f"example: expected a name or MODULE:ATTR, got {text!r} ({type(text).__name__})")
    if ":" not in text:
        from ._examples import get_example

        return get_example(text)
    module, value = _load(text, "example")
    if not isinstance(value, ExampleSpec):
        raise ValueError(f"example {text}: expected an ExampleSpec, got {type(value).__name__}")
    spec = register_example(value)
    _REGISTRY.origins[("example", spec.name)] = module
    _REGISTRY.texts[("example", spec.name)] = text
    return spec


def resolve_design(text) -> Design:
    """The design ``text`` names: a Design as it is (unnamed: named ``"design"``), a registered name, or
    ``MODULE:ATTR`` (imported and registered under its ``name``, or the attribute's name when it has none or
    keeps the name of a built-in design it was derived from with ``dataclasses.replace``).

    Raises:
        ValueError: one line: a malformed ``MODULE:ATTR``, the module's own import error, no such attribute,
            an attribute that is not a Design, an unknown name.
    """
    if isinstance(text, Design):
        return text
    if not isinstance(text, str):
        raise ValueError(f"variant: expected a name or MODULE:ATTR, got {text!r} ({type(text).__name__})")
    if ":" not in text:
        from ._variants import design_of

        return design_of(text)
    module, value = _load(text, "variant")
    if not isinstance(value, Design):
        raise ValueError(f"variant {text}: expected a Design, got {type(value).__name__}")
    name = value.name
    if not name or (name in DESIGNS and DESIGNS[name] != value):
        name = text.rpartition(":")[2]
    design = register_design(name, value)
    _REGISTRY.origins[("design", name)] = module
    _REGISTRY.texts[("design", name)] = text
    return design


def design_name(variant) -> str:
    """The registry name of a variant: a name as it is; a Design by its name (registered under it when
    unknown; an unnamed design is refused)."""
    if isinstance(variant, str):
        if variant in DESIGNS:
            return variant
        if ":" in variant:
            return resolve_design(variant).name
        # an entry point is loaded; an unknown name is returned as it is, for the caller's own message
        return lookup_design(variant).name if variant in _entry_points(DESIGN_GROUP) else variant
    if isinstance(variant, Design):
        if not variant.name:
            raise ValueError("variants: an unnamed Design; give it a name (dataclasses.replace(design, "
                             "name='mine')) or register it (register_design)")
        if DESIGNS.get(variant.name) != variant:
            register_design(variant.name, variant)
        return variant.name
    raise ValueError(f"variants: expected a name or a Design, got {variant!r} ({type(variant).__name__})")


def example_name(example) -> str:
    """The registry name of an example: a name as it is (``MODULE:ATTR`` resolved); an ExampleSpec by its
    name (registered under it when unknown)."""
    if isinstance(example, ExampleSpec):
        return register_example(example).name if example.name not in EXAMPLES else example.name
    if isinstance(example, str) and ":" in example:
        return resolve_example(example).name
    if isinstance(example, str) and example in _entry_points(EXAMPLE_GROUP):
        return lookup_example(example).name
    return example


# ------------------------------------------------------------------------------------------------ look-ups
def lookup_example(name: str) -> ExampleSpec:
    """A user example by name (registered, then an entry point of ``torch_adaptive.examples``, then
    ``MODULE:ATTR``). Raises ValueError for an unknown name."""
    if name in _REGISTRY.examples:
        return _REGISTRY.examples[name]
    if ":" in name:
        return resolve_example(name)
    loaded = _load_entry_point(EXAMPLE_GROUP, name)
    if loaded is not None:
        if not isinstance(loaded[1], ExampleSpec):
            raise ValueError(f"example {name}: the entry point {loaded[0]} of {EXAMPLE_GROUP} is not an "
                             f"ExampleSpec ({type(loaded[1]).__name__})")
        spec = register_example(loaded[1], name)
        _REGISTRY.origins[("example", name)] = loaded[0].partition(":")[0]
        return spec
    known = [*EXAMPLES, "chain2..chain5", *_REGISTRY.examples, *_entry_point_names(EXAMPLE_GROUP)]
    raise ValueError(f"example: unknown example {name!r}; expected one of {known} or MODULE:ATTR (an "
                     f"ExampleSpec)")


def lookup_design(name) -> Design:
    """A design by name not among ``DESIGNS``: an entry point of ``torch_adaptive.designs``, or
    ``MODULE:ATTR``. Raises ValueError for an unknown name."""
    if isinstance(name, str) and ":" in name:
        return resolve_design(name)
    loaded = _load_entry_point(DESIGN_GROUP, name) if isinstance(name, str) else None
    if loaded is not None:
        if not isinstance(loaded[1], Design):
            raise ValueError(f"variant {name}: the entry point {loaded[0]} of {DESIGN_GROUP} is not a Design "
                             f"({type(loaded[1]).__name__})")
        design = register_design(name, loaded[1])
        _REGISTRY.origins[("design", name)] = loaded[0].partition(":")[0]
        return design
    known = [*DESIGNS, *_entry_point_names(DESIGN_GROUP)]
    raise ValueError(f"variant: unknown variant {name!r}; expected one of {known} or MODULE:ATTR (a Design)")


def config_text(kind: str, name: str) -> str:
    """What a config file should hold for the example (``kind="example"``) or design (``"design"``) ``name``:
    the ``MODULE:ATTR`` it was loaded from, so that a replay in a new process finds it; else the name."""
    return _REGISTRY.texts.get((kind, name), name)


def user_example(name) -> ExampleSpec | None:
    """The registered user example ``name`` (None: a built-in one, or not a name)."""
    return _REGISTRY.examples.get(name) if isinstance(name, str) else None


def user_design(name) -> Design | None:
    """The registered user design ``name`` (None: a built-in one, or not a name)."""
    return DESIGNS.get(name) if isinstance(name, str) and name in _REGISTRY.user_designs else None


def reset_entry_points() -> None:
    """Read the entry points again at the next look-up (after installing a distribution in a session)."""
    _REGISTRY.entry_points = None


# ------------------------------------------------------------------------------------------------ code identity
def user_modules(obj) -> list[str]:
    """The modules (outside torch_adaptive) whose code a user ExampleSpec or Design runs: those of its plant
    and reference, of its parts' builders, and the module it was loaded from."""
    callables: list = []
    kind = None
    if isinstance(obj, ExampleSpec):
        kind = "example"
        callables += [obj.plant, obj.reference]
    elif isinstance(obj, Design):
        kind = "design"
        callables += [p.build for p in obj.parts if p.build is not None]
    names = []
    for fn in callables:
        fn = getattr(fn, "func", fn)  # a functools.partial: its function
        module = getattr(fn, "__module__", None) or type(fn).__module__
        names.append(module)
    if kind is not None and (kind, obj.name) in _REGISTRY.origins:
        names.append(_REGISTRY.origins[(kind, obj.name)])
    out = []
    for module in dict.fromkeys(names):
        if module is None or module == "torch_adaptive" or module.startswith("torch_adaptive."):
            continue
        out.append(module)
    return out


def _declaration(obj) -> str:
    """The values a user ExampleSpec or Design declares, as text (its parameter tables, horizon, population,
    the qualified names of its callables; a design's parts and forced values): a spec registered from a script
    whose module is unknown still changes its chunks' keys when a value changes."""
    def qualname(fn) -> str:
        fn = getattr(fn, "func", fn)
        return f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', type(fn).__qualname__)}"

    if isinstance(obj, ExampleSpec):
        return repr((obj.name, obj.order, sorted(obj.params.items()), sorted(obj.plant_params.items()), obj.t_end,
                     obj.dt, obj.transient, obj.population, obj.tuning_ranges, obj.margin_grid, qualname(obj.plant),
                     qualname(obj.reference)))
    if isinstance(obj, Design):
        return repr((obj.name, sorted(obj.forced.items()), obj.orders,
                     [(p.role, p.name, p.reads, p.states, p.signals, p.orders, qualname(p.build)) for p in obj.parts]))
    return ""


def user_code_digest(*objects) -> str:
    """SHA-256 (hex) of what user ``objects`` declare (:func:`_declaration`) and of the source files of their
    :func:`user_modules` (name and content each), read from disk now, so that an edit changes it; "" without
    objects."""
    digest = hashlib.sha256()
    found = False
    for obj in objects:
        declared = _declaration(obj)
        if declared:
            found = True
            digest.update(declared.encode() + b"\0")
        for module_name in user_modules(obj):
            module = sys.modules.get(module_name)
            path = getattr(module, "__file__", None)
            if not path or Path(path).resolve().is_relative_to(_PACKAGE_ROOT):
                continue
            found = True
            digest.update(module_name.encode() + b"\0")
            digest.update(hashlib.sha256(Path(path).read_bytes()).digest())
    return digest.hexdigest() if found else ""


# ------------------------------------------------------------------------------------------------ helpers
def _chain(name: str) -> ExampleSpec | None:
    from ._examples import chain_example

    digits = name[5:]
    return chain_example(int(digits)) if digits.isdigit() and int(digits) in (2, 3, 4, 5) else None


def _load(text: str, what: str) -> tuple[str, object]:
    """(module name, attribute) of ``MODULE:ATTR`` (ATTR may be dotted), the working directory on sys.path."""
    module_name, _, attr = text.partition(":")
    if not module_name or not attr or ":" in attr:
        raise ValueError(f"{what} {text!r}: expected MODULE:ATTR (e.g. mylab.plants:ARM)")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)  # kept: spawned workers inherit sys.path and unpickle the user's objects
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # noqa: BLE001 - the module's own error, whatever it is, in one line
        raise ValueError(f"{what} {text}: cannot import {module_name!r}: {type(err).__name__}: {err}") from None
    value = module
    for part in attr.split("."):
        if not hasattr(value, part):
            raise ValueError(f"{what} {text}: module {module_name!r} has no attribute {attr!r}")
        value = getattr(value, part)
    return module_name, value


def _entry_points(group: str) -> dict:
    if _REGISTRY.entry_points is None:
        from importlib.metadata import entry_points

        _REGISTRY.entry_points = {g: {ep.name: ep for ep in entry_points(group=g)}
                                  for g in (EXAMPLE_GROUP, DESIGN_GROUP)}
    return _REGISTRY.entry_points[group]


def _entry_point_names(group: str) -> list[str]:
    return list(_entry_points(group))


def _load_entry_point(group: str, name: str) -> tuple[str, object] | None:
    """(the entry point's value text, the loaded object) of ``name`` in ``group``; None if it has none."""
    point = _entry_points(group).get(name)
    if point is None:
        return None
    try:
        return point.value, point.load()
    except Exception as err:  # noqa: BLE001 - the module's own error, in one line
        raise ValueError(f"{group} entry point {name} = {point.value!r}: cannot load it: "
                         f"{type(err).__name__}: {err}") from None
