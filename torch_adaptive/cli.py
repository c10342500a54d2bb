"""The ``torch-adaptive`` command line (also ``python -m torch_adaptive``).

Subcommands come from the modules in :data:`COMMAND_MODULES`; each exposes
``register(subparsers)`` and ``run(args) -> int``. A listed module that does not exist (yet) is
skipped; any other import error propagates. Errors in the arguments exit with status 2 and a
one-line message, before any work: argparse's own errors, and a ``ValueError`` raised by a
command's ``run`` (printed as ``torch-adaptive: error: <message>``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

PROG = "torch-adaptive"
COMMAND_MODULES = [
    "torch_adaptive.commands.simulate",
    "torch_adaptive.commands.check",
    "torch_adaptive.commands.ablate",
    "torch_adaptive.commands.tune",
    "torch_adaptive.commands.reproduce",
    "torch_adaptive.commands.bench",
]


class CommandLineParser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: message``), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def available_commands(modules: list[str] | None = None) -> list:
    """Import the command modules that exist; skip only a module that is itself missing."""
    found = []
    for name in COMMAND_MODULES if modules is None else modules:
        try:
            found.append(importlib.import_module(name))
        except ModuleNotFoundError as err:
            if err.name == name:
                continue  # not written yet
            raise
    return found


def build_parser(modules: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser with one subcommand per available command module."""
    try:
        from importlib.metadata import version

        package_version = version("torch_adaptive")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        package_version = "unknown"
    parser = CommandLineParser(prog=PROG, description="Observer-based adaptive NN control with one Nussbaum "
                               "gain, DSC, input delay and saturation (spec: shared/spec/CONTROLLER.md).")
    parser.add_argument("--version", action="version", version=f"{PROG} {package_version}")
    parser.add_argument("--traceback", action="store_true", help="show the traceback of an error")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandLineParser)
    subparsers.required = True
    for module in available_commands(modules):
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status (0 success, 2 bad arguments)."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help/--version (0) or a usage error (2)
        code = exit_.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    args.command_line = [PROG, *argv]
    try:
        return int(args.func(args) or 0)
    except ValueError as err:
        if args.traceback:
            raise
        message = " ".join(str(err).split())
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
