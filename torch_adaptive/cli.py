"""The ``torch-adaptive`` command line (also ``python -m torch_adaptive``).

Subcommands come from the modules in :data:`COMMAND_MODULES`; each exposes
``register(subparsers)`` and ``run(args) -> int``. A listed module that does not exist (yet) is
skipped; any other import error propagates. Errors in the arguments exit with status 2 and a
one-line message, before any work: argparse's own errors, and a ``ValueError`` raised by a
command's ``run`` (printed as ``torch-adaptive: error: <message>``).

Start-up stays light: building a parser imports no torch (commands import it inside ``run``), and
only the chosen command's parser is built. A module ``torch_adaptive.commands.NAME`` provides the
command ``NAME``, so ``--version``, a missing or unknown command, and the usage errors of one
command need no other command's ``register``; the top-level ``--help`` (and a command name that
only a module outside that package may provide) builds them all.

Help is written for people: descriptions built from docstrings lose their reST markup
(:func:`plain_text`), and the names an option accepts are read from their registries when the help
is shown (:func:`torch_adaptive.commands.complete_help`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
from collections.abc import Collection, Iterator
from contextlib import contextmanager

PROG = "torch-adaptive"
COMMANDS_PACKAGE = "torch_adaptive.commands"
COMMAND_MODULES = [
    "torch_adaptive.commands.simulate",
    "torch_adaptive.commands.check",
    "torch_adaptive.commands.ablate",
    "torch_adaptive.commands.tune",
    "torch_adaptive.commands.reproduce",
    "torch_adaptive.commands.margins",
    "torch_adaptive.commands.bench",
]
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a tool killed by the closed pipe of `| head` returns
EXIT_INTERRUPTED = 130  # 128 + SIGINT (Ctrl-C)
EXIT_TERMINATED = 143  # 128 + SIGTERM
EXIT_DISK_FULL = 1


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that it stops the work as Ctrl-C does (finished chunks kept)."""


def _raise_terminated(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
    raise Terminated()


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Inside the block, SIGTERM raises :class:`Terminated` (main thread only); the old handler is restored after."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)

_ROLE = re.compile(r":(?:[a-z]+:)?[a-z]+:`(?P<tilde>~?)(?P<title>[^`<]*?)\s*(?:<(?P<target>[^`>]*)>)?`")
_LITERAL = re.compile(r"``(.+?)``")


def plain_text(text: str) -> str:
    """``text`` without reST markup: ````x```` -> x, :func:`~a.b.f` -> f, :mod:`a.b` -> a.b."""

    def role(match: re.Match) -> str:
        title, target = match["title"], match["target"]
        if target is not None:  # :ref:`title <target>`
            return title or target
        return title.rsplit(".", 1)[-1] if match["tilde"] else title

    return _LITERAL.sub(r"\1", _ROLE.sub(role, text))


class CommandLineParser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: message``, exit status 2) and help for people.

    The help shows no reST markup, completes the help of options that list their valid names
    (:func:`torch_adaptive.commands.complete_help`), and lists the required options (and those
    marked by :func:`torch_adaptive.commands.required_unless`) under "required options".
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.description:
            self.description = plain_text(self.description)
        if self.epilog:
            self.epilog = plain_text(self.epilog)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")

    def format_usage(self) -> str:
        with self._required_shown():
            return super().format_usage()

    def format_help(self) -> str:
        for action in self._actions:
            complete = getattr(action, "help_names", None)
            if complete is not None:  # read the registry now, not when the parser was built
                action.help = f"{action.help}; {complete()}" if action.help else complete()
                action.help_names = None
            if isinstance(action.help, str):
                action.help = plain_text(action.help)
        self._group_required()
        with self._required_shown():
            return super().format_help()

    @contextmanager
    def _required_shown(self) -> Iterator[None]:
        """While the help is formatted, show the options marked ``required_unless`` as required (argparse
        itself must not demand them: a config may give them)."""
        marked = [a for a in self._actions if getattr(a, "required_unless", None) and not a.required]
        for action in marked:
            action.required = True
        try:
            yield
        finally:
            for action in marked:
                action.required = False

    def _group_required(self) -> None:
        """Move the required options out of "options" into a "required options" group (before it)."""
        optionals = self._optionals
        required = [a for a in optionals._group_actions
                    if a.option_strings and (a.required or getattr(a, "required_unless", None))]
        if not required:
            return
        group = self.add_argument_group("required options")
        self._action_groups.remove(group)
        self._action_groups.insert(self._action_groups.index(optionals), group)
        for action in required:
            optionals._group_actions.remove(action)
            group._group_actions.append(action)


def command_name(module_name: str) -> str | None:
    """The command a module of :data:`COMMANDS_PACKAGE` provides (``...commands.NAME`` -> ``NAME``); None for
    a module elsewhere, which may register any name."""
    package, _, name = module_name.rpartition(".")
    return name if package == COMMANDS_PACKAGE else None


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


def build_parser(modules: list[str] | None = None, *, commands: Collection[str] | None = None
                 ) -> argparse.ArgumentParser:
    """The parser with one subcommand per available command module.

    Args:
        modules: the command modules (default :data:`COMMAND_MODULES`).
        commands: the names whose parsers are built (None: all); the other commands of
            :data:`COMMANDS_PACKAGE` are placeholders that only name the command (their ``register`` is not
            called), and a module elsewhere is registered only when ``commands`` is None.
    """
    try:
        from importlib.metadata import version

        package_version = version("torch_adaptive")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        package_version = "unknown"
    parser = CommandLineParser(prog=PROG, description="Observer-based adaptive NN control with one Nussbaum "
                               "gain, DSC, input delay and saturation (the method: docs/method.md).")
    parser.add_argument("--version", action="version", version=f"{PROG} {package_version}")
    parser.add_argument("--traceback", action="store_true", help="show the traceback of an error")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandLineParser)
    subparsers.required = True
    for module in available_commands(modules):
        name = command_name(module.__name__)
        if commands is None or name in commands:
            module.register(subparsers)
        elif name is not None:
            subparsers.add_parser(name)
    return parser


def _commands_to_build(argv: list[str], modules: list[str]) -> list[str] | None:
    """The commands whose parsers ``argv`` needs (None: all): the command it names, or none at all for
    ``--version``, a missing command or one no module of :data:`COMMANDS_PACKAGE` provides."""
    names = [command_name(m) for m in modules]
    for token in argv:
        if token == "-h" or (token.startswith("--h") and "--help".startswith(token)):
            return None  # the top-level help lists every command's help
        if token.startswith("-"):
            continue  # --version, --traceback
        if token in names:
            return [token]
        return [] if all(names) else None  # unknown: the placeholders name the choices
    return []


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status (0 success, 1 a chunk failed or the disk is full, 2 bad
    arguments, 130 interrupted by Ctrl-C, 143 terminated by SIGTERM).

    Output cut short by a closed pipe (``torch-adaptive check example1 | head``) ends quietly with
    status 141.
    """
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    try:
        return _main(argv)
    except BrokenPipeError:
        try:  # no second error when Python flushes stdout at exit
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):  # stdout is not a file descriptor (captured)
            pass
        return EXIT_BROKEN_PIPE


def _main(argv: list[str]) -> int:
    modules = list(COMMAND_MODULES)
    parser = build_parser(modules, commands=_commands_to_build(argv, modules))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help/--version (0) or a usage error (2)
        code = exit_.code
        sys.stdout.flush()
        return code if isinstance(code, int) else (0 if code is None else 2)
    args.command_line = [PROG, *argv]
    try:
        with _sigterm_as_interrupt():
            code = int(args.func(args) or 0)
            if code == 0:
                from .commands import finish_output

                finish_output(args)
        sys.stdout.flush()
        return code
    except ValueError as err:
        from .commands import abandon_output

        abandon_output(args)  # a folder created for this run holds nothing yet: removed
        if args.traceback:
            raise
        message = " ".join(str(err).split())
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    except OSError as err:
        from .design._files import DiskFullError, is_disk_full

        if args.traceback or not is_disk_full(err):
            raise
        if not isinstance(err, DiskFullError):
            folder = os.path.dirname(err.filename) if isinstance(err.filename, str) else "an output folder"
            err = DiskFullError(folder or ".")
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return EXIT_DISK_FULL
    except KeyboardInterrupt as stop:
        if isinstance(stop, Terminated):
            print(f"{PROG}: terminated (SIGTERM); the finished chunks are kept, a rerun reuses them",
                  file=sys.stderr)
            return EXIT_TERMINATED
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
