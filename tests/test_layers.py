"""The package's layers: every import inside torch_adaptive flows down the floors, never up.

The floors (bottom first) are the subpackages of torch_adaptive; a module may import from its own floor and the
floors below it. The check reads every ``import`` statement with :mod:`ast`, including those inside functions
(the lazy imports that keep ``torch-adaptive --version`` free of torch), so it cannot be fooled by an import
that only runs later.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torch_adaptive"

FLOORS = {  # the first dotted component below torch_adaptive -> its floor
    "_version": 0,
    "base": 0,
    "systems": 1,
    "control": 2,
    "design": 3,
    "sim": 4,
    "studies": 5,
    "benchmarks": 6,
    "commands": 7,
    "cli": 8,
    "__main__": 8,
    "__init__": 9,  # the public list: lazily imports from every floor
}


def _module_name(path: Path, package: Path = PACKAGE) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, package_dir: Path = PACKAGE) -> list[tuple[int, str]]:
    """(line, absolute module) of every import of the package in ``path``."""
    module = _module_name(path, package_dir)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("torch_adaptive"):
                if node.module is None or target.count(".") == 0:  # from . import x: x may be a module
                    found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names]
                else:
                    found.append((node.lineno, target))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("torch_adaptive")]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and str(arg.value).startswith("torch_adaptive"):
                found.append((node.lineno, str(arg.value)))
    return found


def floor_of(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return FLOORS["__init__"]
    key = parts[1]
    if key not in FLOORS:
        raise KeyError(f"{module}: torch_adaptive/{key} is on no floor of tests/test_layers.py FLOORS")
    return FLOORS[key]


def upward_imports(package: Path = PACKAGE) -> list[str]:
    bad = []
    for path in sorted(package.rglob("*.py")):
        here = _module_name(path, package)
        for line, target in _imports(path, package):
            if target == "torch_adaptive" or target.startswith("torch_adaptive.__init__"):
                if floor_of(here) < FLOORS["__init__"]:
                    bad.append(f"{path.relative_to(package.parent)}:{line} imports the package's public list")
                continue
            if floor_of(target) > floor_of(here):
                bad.append(f"{path.relative_to(package.parent)}:{line} ({here}, floor {floor_of(here)}) imports "
                           f"{target} (floor {floor_of(target)})")
    return bad


def test_every_module_is_on_a_floor():
    for path in PACKAGE.rglob("*.py"):
        floor_of(_module_name(path))  # raises for a folder that is on no floor


def test_imports_flow_down_the_floors():
    assert upward_imports() == []


def test_an_upward_import_is_caught(tmp_path):
    """The check itself can fail: a copy of the package with one import that climbs is flagged."""
    import shutil

    copy = tmp_path / "torch_adaptive"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    victim = copy / "control" / "_nussbaum.py"
    victim.write_text(victim.read_text() + "\n\ndef _late():\n    from ..sim._simulate import simulate  # climbs\n")
    bad = upward_imports(copy)
    assert len(bad) == 1 and "control/_nussbaum.py" in bad[0] and "sim._simulate" in bad[0]


SHARED_COMMAND_HELPERS = ("__init__", "_common")  # commands/: what every command may import


def command_cross_imports(package: Path = PACKAGE) -> list[str]:
    """Every import, by a module of commands/, of a command module (``commands/<name>.py`` other than the shared
    helpers): a command's logic that another needs belongs to a lower floor (studies/) or to the helpers."""
    folder = package / "commands"
    commands = {p.stem for p in folder.glob("*.py")} - set(SHARED_COMMAND_HELPERS)
    bad = []
    for path in sorted(folder.glob("*.py")):
        for line, target in _imports(path, package):
            parts = target.split(".")
            if len(parts) >= 3 and parts[1] == "commands" and parts[2] in commands and parts[2] != path.stem:
                bad.append(f"{path.relative_to(package.parent)}:{line} imports {'.'.join(parts[:3])}")
    return bad


def test_commands_do_not_import_each_other():
    assert command_cross_imports() == []


def test_a_command_importing_another_is_caught(tmp_path):
    """The check itself can fail: a copy with ``from .tune import ...`` inside a function of ablate is flagged (and
    names of the shared helpers, ``from . import positive_int``, are not)."""
    import shutil

    copy = tmp_path / "torch_adaptive"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    victim = copy / "commands" / "ablate.py"
    victim.write_text(victim.read_text() + "\n\ndef _late():\n    from .tune import register  # a sibling\n")
    bad = command_cross_imports(copy)
    assert len(bad) == 1 and "commands/ablate.py" in bad[0] and bad[0].endswith("torch_adaptive.commands.tune")


@pytest.mark.parametrize("floor", ["base", "systems", "control", "design", "sim", "studies", "benchmarks"])
def test_implementation_modules_are_private(floor):
    """Inside a floor's folder every implementation module is private (``_name.py``); the public names are the
    package's list (torch_adaptive.__all__)."""
    public = [p.name for p in (PACKAGE / floor).glob("*.py") if not p.name.startswith("_")]
    assert public == []


def test_public_list_imports_without_torch():
    """``import torch_adaptive`` and its public list stay free of torch until a name is used."""
    code = ("import sys, torch_adaptive as ta; names = ta.__all__; "
            "assert 'torch' not in sys.modules, 'torch imported'; print(len(names))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) > 40


def test_static_public_list_matches_the_lazy_one():
    """The TYPE_CHECKING block (what a type checker sees) names exactly the lazily exported names, from the same
    modules."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    static = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", "") == "TYPE_CHECKING":
            for imp in node.body:
                for alias in imp.names:
                    assert alias.asname == alias.name, f"{alias.name}: re-export as 'X as X'"
                    static[alias.name] = imp.module
    import torch_adaptive

    assert static == dict(torch_adaptive._PUBLIC)


def import_cycles(package: Path = PACKAGE) -> list[list[str]]:
    """Every cycle of the graph "module A imports module B" (module-level and function-level imports, package
    ``__init__`` files left out: a package re-exporting its modules is no cycle), as module lists."""
    modules = {_module_name(p, package): p for p in package.rglob("*.py") if p.name != "__init__.py"}
    graph = {m: sorted({t for _, t in _imports(p, package) if t in modules and t != m}) for m, p in modules.items()}
    cycles, state = [], {}  # state: 1 on the path, 2 done

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return cycles


# Known loops, all late name look-ups inside functions of design/ (an example or design named by a string resolves
# through the registry, which holds the built-in ones): to be broken by moving get_example / design_of into the
# registry. No other loop may appear; sim/ and studies/ have none (issue 16 item 3: simulate <-> parallel).
KNOWN_CYCLES = [
    ["design._examples", "design._population", "design._examples"],
    ["design._examples", "design._registry", "design._examples"],
    ["design._registry", "design._variants", "design._registry"],
]


def test_no_import_cycles():
    """No two modules import each other, directly or around a loop, beyond the known look-ups of design/."""
    found = [[m.replace("torch_adaptive.", "") for m in cycle] for cycle in import_cycles()]
    assert found == KNOWN_CYCLES


def test_an_import_cycle_is_caught(tmp_path):
    """The check itself can fail: a copy where sim/_parallel imports sim/_simulate inside a function is flagged."""
    import shutil

    copy = tmp_path / "torch_adaptive"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    victim = copy / "sim" / "_parallel.py"
    victim.write_text(victim.read_text() + "\n\ndef _late():\n    from ._simulate import simulate  # a loop\n")
    cycles = import_cycles(copy)
    assert any({"torch_adaptive.sim._simulate", "torch_adaptive.sim._parallel"} <= set(c) for c in cycles)
