"""Subcommands of ``torch-adaptive`` and the argument handling they share.

Each command module exposes ``register(subparsers) -> None`` (adds its parser and
``set_defaults(func=run)``) and ``run(args) -> int``; :mod:`torch_adaptive.cli` lists the modules.
This package holds what several commands need: argument types, the common ``--set`` /
``--config`` / run options (``--dt``, ``--T``, ``--record-every``, ``--accuracy``), and
:func:`resolve_run`, which validates them all before any work (every problem is a ``ValueError``
naming the value; the CLI prints it and exits with status 2). :func:`choose_run_step` then runs the
accuracy probe of ``--accuracy REL`` (:mod:`torch_adaptive.studies._accuracy`).

Building a parser imports no torch: the help that lists names read from a registry (variants,
parameters) is completed when it is shown (:func:`complete_help`), and a command imports the rest
inside its ``run``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from ._common import check_count, config_source, given

if TYPE_CHECKING:  # the parser imports no torch: the record is imported where a run is resolved
    from ..design._parameters import RunSettings

EXAMPLE_NAMES = ("example1", "example2")
DEFAULT_RECORD_EVERY = 0.05  # the recording interval is the smallest multiple of dt >= this


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def relative_error(text: str) -> float:
    """argparse type: a relative error REL in (0, 1)."""
    from ..studies._accuracy import check_rel

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a relative error in (0, 1), got {text!r}") from None
    try:
        return check_rel(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a relative error in (0, 1), e.g. 1e-3, got {text!r}") from None


def add_accuracy_argument(parser: argparse.ArgumentParser, *, default: float | None) -> None:
    """``--accuracy REL``: choose the largest grid-compatible step whose metrics change by at most REL."""
    from ..studies._accuracy import NICE_STEPS, PROBE_PLANTS

    ladder = ", ".join(f"{dt:g}" for dt in NICE_STEPS)
    when = (f"default {default:g}; with --dt no probe runs unless --accuracy or --estimate-error is given" if default
            else "default: off, the example's dt; with --dt the error at that step is estimated and reported")
    parser.add_argument("--accuracy", type=relative_error, default=None, metavar="REL",
                        help=f"choose the largest step of {ladder} (those compatible with the run's grid) whose "
                             f"reported metrics change by at most REL between dt and dt/2 (probe: plant 0 and "
                             f"{PROBE_PLANTS} population plants); {when}")
    parser.add_argument("--estimate-error", dest="estimate_error", action="store_true",
                        help="estimate the numerical error of the run's step (the probe at dt and dt/2) even where "
                             "the step is given (--dt); probe runs are cached on disk "
                             "(~/.cache/torch_adaptive, $TORCH_ADAPTIVE_CACHE; 'off' turns the cache off)")


def add_record_argument(parser: argparse.ArgumentParser) -> None:
    """``--record-every DT``: the recording interval (a multiple of dt)."""
    parser.add_argument("--record-every", dest="record_every", type=positive_float, default=None, metavar="DT",
                        help=f"recording interval, a multiple of dt (default: the smallest multiple of dt >= "
                             f"{DEFAULT_RECORD_EVERY:g})")


def add_example_argument(parser: argparse.ArgumentParser) -> None:
    """The positional example (optional when ``--config`` names one)."""
    parser.add_argument("example", nargs="?", default=None, metavar="{" + ",".join(EXAMPLE_NAMES) + "}",
                        help="the paper's example (default: the config file's 'example'), or MODULE:ATTR: an "
                             "ExampleSpec of your own (imported from the working directory or the installed "
                             "packages)")


def complete_help(action: argparse.Action, text: Callable[[], str]) -> argparse.Action:
    """Append ``text()`` to the help of ``action`` when the help is shown, not when the parser is built (the
    registries it reads import torch); the CLI's parser honours it. Returns ``action``."""
    action.help_names = text
    return action


def required_unless(action: argparse.Action, condition: str) -> argparse.Action:
    """Show an option as required (no brackets in the usage, listed under "required options") although
    ``condition`` (e.g. ``"[tune] samples in --config"``) may give its value instead; the command's ``run``
    checks that one of them did. Returns ``action``."""
    action.required_unless = condition
    return action


def variant_names() -> str:
    """The valid ``--variant`` names, from the registry (:data:`~torch_adaptive.design._variants.DESIGNS`: the
    variants of spec §8, then the extensions)."""
    from ..design._variants import DESIGNS

    return "one of: " + ", ".join(DESIGNS)


def parameter_names() -> str:
    """The valid ``--set`` names of the examples (their parameter tables): the shared ones, then each
    example's own (plant parameters)."""
    from ..design._examples import get_example

    tables = {name: list(get_example(name).defaults()) for name in EXAMPLE_NAMES}
    shared = [name for name in tables[EXAMPLE_NAMES[0]] if all(name in table for table in tables.values())]
    parts = ["names: " + " ".join(shared)]
    for example, table in tables.items():
        parts.append(f"{example} also: " + " ".join(name for name in table if name not in shared))
    return "; ".join(parts)


def add_parameter_arguments(parser: argparse.ArgumentParser) -> None:
    """``--set NAME=VALUE ...`` and ``--config FILE``."""
    complete_help(parser.add_argument("--set", dest="sets", action="extend", nargs="+", default=[],
                                      metavar="NAME=VALUE", help="override a parameter by its spec name, e.g. "
                                                                 "--set K=5 sigma=0.5 (repeatable)"),
                  parameter_names)
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="TOML file: example, variant, [run] (T, dt, record_every, plants), [parameters]")


def add_run_arguments(parser: argparse.ArgumentParser, *, plants: bool = True) -> None:
    """``--variant``, ``--dt``, ``--T``, ``--record-every``, ``--accuracy`` (and ``--plants``)."""
    complete_help(parser.add_argument("--variant", default=None,
                                      help="variant of spec §8, or MODULE:ATTR: a Design of your own (default: "
                                           "the config's, else 'proposed')"),
                  variant_names)
    parser.add_argument("--dt", type=positive_float, default=None,
                        help="RK4 step (default: the example's, or the one --accuracy chooses)")
    parser.add_argument("--T", dest="T", type=positive_float, default=None,
                        help="horizon (default: the example's, 20 s / 40 min)")
    add_record_argument(parser)
    add_accuracy_argument(parser, default=None)
    if plants:
        parser.add_argument("--plants", type=positive_int, default=None, metavar="N",
                            help="run N copies of the nominal plant in one batch (default 1)")
    add_allow_large_argument(parser)


def add_allow_large_argument(parser: argparse.ArgumentParser) -> None:
    """``--allow-large``: run although the estimate of the memory needed exceeds what is available
    (:mod:`torch_adaptive.sim._budget`; checked before any work)."""
    parser.add_argument("--allow-large", dest="allow_large", action="store_true",
                        help="run even where the memory estimate (checked before any work) exceeds what this "
                             "machine has available")


@dataclass
class RunSetup:
    """Everything a command needs, validated: what to run, with which parameters, how long.

    Attributes:
        example, variant: names. params: the validated parameter records
            (:class:`~torch_adaptive.design._parameters.Parameters`, built once by
            :func:`~torch_adaptive.design._examples.resolve_config`; passed on as they are).
        run: the run's settings (:class:`~torch_adaptive.design._parameters.RunSettings`: T, dt, T_tr,
            record_every, B; the step is provisional until :meth:`with_step` applied a probe's choice).
            ``T``, ``dt``, ``record_every``, ``steps``, ``plants``, ``transient`` read it.
        config: the loaded file ({} if none). sets: parsed --set.
        accuracy: REL of ``--accuracy`` (or ``[accuracy] rel`` of the config); None: no probe.
        dt_given: whether dt came from ``--dt`` or the config (else the example's, or the probe's choice).
        record_every_given: a recording interval from ``--record-every`` or the config (None: derived from dt).
        step: the probe's :class:`~torch_adaptive.studies._accuracy.StepChoice` once :meth:`with_step` applied it.
    """

    example: str
    variant: str
    params: object  # design._parameters.Parameters (not imported here: the parser imports no torch)
    run: RunSettings
    config: dict
    sets: dict
    accuracy: float | None = None
    dt_given: bool = False
    record_every_given: float | None = None
    step: object = None

    # the run's settings by their former names (the fields live once, in ``run``)
    T = property(lambda self: self.run.T, doc="T: the horizon.")
    dt = property(lambda self: self.run.dt, doc="dt: the RK4 step.")
    record_every = property(lambda self: self.run.record_every, doc="The recording interval.")
    steps = property(lambda self: self.run.steps, doc="T / dt.")
    plants = property(lambda self: self.run.plants, doc="B: the plants.")
    transient = property(lambda self: self.run.transient, doc="T_tr of the metrics.")

    def with_run(self, **changes) -> RunSetup:
        """This setup with some run settings changed (checked as :class:`RunSettings` checks them)."""
        return replace(self, run=replace(self.run, **changes))

    def with_step(self, step) -> RunSetup:
        """This setup at the step a :class:`~torch_adaptive.studies._accuracy.StepChoice` gives (record_every derived
        from it unless given)."""
        from ..base._grid import default_record_every

        record_every = self.record_every_given or default_record_every(step.dt, DEFAULT_RECORD_EVERY)
        return replace(self.with_run(dt=step.dt, record_every=record_every), step=step)

    def check_step(self) -> None:
        """Validate an accuracy request before any work (a given dt grid compatible, else some candidate);
        nothing without one."""
        if self.accuracy is None:
            return
        _check_accuracy(self.example, self.params, self.T, self.transient, self.accuracy,
                        self.dt if self.dt_given else None, self.record_every_given)

    def spec_values(self) -> dict:
        """The parameters by spec name, in the order of the example's table (the manifests' ``[parameters]``)."""
        return _spec_values(self.example, self.params)

    def layout(self) -> dict:
        """The resolved configuration in the TOML layout (for :func:`~torch_adaptive.design._config.write_manifest`);
        with a probe, its ``[accuracy]`` record (``rel`` makes a replay estimate the error again)."""
        from ..design._registry import config_text

        layout = {"example": config_text("example", self.example), "variant": config_text("design", self.variant),
                  "run": {"T": self.T, "dt": self.dt, "record_every": self.record_every, "plants": self.plants},
                  "parameters": self.spec_values()}
        if self.step is not None:
            layout["accuracy"] = self.step.config_table()
        return layout


def _spec_values(example: str, params) -> dict:
    """``params`` by spec name, in the order of the example's table."""
    from ..design._examples import get_example

    values = params.to_spec()
    return {name: values[name] for name in get_example(example).defaults()}


def _check_accuracy(example: str, params, T: float, transient: float, accuracy: float, dt: float | None,
                    record_every: float | None) -> None:
    """The accuracy request's step rules (a given dt grid compatible, else some candidate), before any work."""
    from ..studies._accuracy import check_request

    check_request(example, _spec_values(example, params), T, transient, accuracy, dt=dt, record_every=record_every)


def _provisional_step(T: float, dt: float, record_every: float | None) -> float:
    """The step a run holds until an accuracy probe chooses one (the dt not given): the example's dt where T is a
    whole number of its steps and a given recording interval a multiple of it, else the largest candidate of the
    probe's ladder that is (:func:`_check_accuracy` found one); the probe's choice does not depend on it."""
    from ..base._grid import is_multiple
    from ..studies._accuracy import NICE_STEPS

    for step in (dt, *NICE_STEPS):
        if is_multiple(T, step) and (record_every is None or is_multiple(record_every, step)):
            return step
    return dt  # none (an unusual ladder): RunSettings names the problem


def resolve_example(args: argparse.Namespace, config: dict, examples=EXAMPLE_NAMES) -> str:
    """The example's registry name: the positional one, else the config's ``example`` (the same where both are
    given); a built-in or registered name, an entry point, or ``MODULE:ATTR`` (an ExampleSpec of the user's).

    Raises:
        ValueError: naming ``example``: none given, an unknown name (``""`` included), a ``MODULE:ATTR`` that does
            not import or is no ExampleSpec, or two that differ.
    """
    from ..design._registry import resolve_example as registry_example

    example = given((args.example, "example"), (config.get("example"), "example"))[0]
    if example is None:
        raise ValueError(f"example: expected one of {list(examples)} or MODULE:ATTR (positional or 'example' in "
                         "--config)")
    name = registry_example(example).name  # a built-in or registered name, or MODULE:ATTR (an ExampleSpec)
    if args.example is not None and config.get("example") is not None and config["example"] != args.example:
        raise ValueError(f"example: {args.example!r} on the command line but {config['example']!r} in "
                         f"--config {args.config}")
    return name


def resolve_run(args: argparse.Namespace) -> RunSetup:
    """Validate and resolve example, variant, parameters and run settings (flags > config > defaults).

    Reads ``args.example``, ``args.config``, ``args.sets`` and, where present, ``args.variant``,
    ``args.T``, ``args.dt``, ``args.plants``, ``args.record_every``, ``args.transient``, ``args.accuracy``.
    The recording interval defaults to the smallest multiple of dt >= 0.05. With an accuracy request the
    step rules are checked here (a given dt must be grid compatible, else some candidate must be); the
    probe itself runs later (:func:`choose_run_step`).

    Raises:
        ValueError: naming the offending value (unknown example or variant, unreadable config, malformed
            or unknown --set, bad horizon/step/plant count/recording interval/accuracy).
    """
    from ..base._grid import check_whole_steps
    from ..design._config import load_config, parse_set
    from ..design._examples import resolve_config as resolve
    from ._common import design_argument

    config = load_config(args.config) if getattr(args, "config", None) else {}
    sets = parse_set(getattr(args, "sets", None) or [])
    example = resolve_example(args, config, EXAMPLE_NAMES)
    cfg = config_source(args)
    variant, where = given((getattr(args, "variant", None), "--variant"), (config.get("variant"), f"{cfg}variant"),
                           ("proposed", "variant"))
    variant = design_argument(variant, where)  # a registered name, or MODULE:ATTR (a Design)
    params = resolve(example, config, sets)
    from ..design._examples import get_example

    spec = get_example(example)
    run_table = config.get("run", {})
    dt_given = getattr(args, "dt", None) is not None or "dt" in run_table
    values = {}
    for key, flag, default in (("dt", "--dt", spec.dt), ("T", "--T", spec.t_end),
                               ("record_every", "--record-every", None), ("plants", "--plants", 1)):
        values[key] = given((getattr(args, key, None), flag), (run_table.get(key), f"{cfg}[run] {key}"),
                            (default, key))
    for key in ("dt", "T", "record_every"):
        value, where = values[key]
        if value is not None and not (float(value) > 0 and math.isfinite(float(value))):
            raise ValueError(f"{where} = {value!r}: expected a finite number > 0")
    plants = check_count(values["plants"][0], values["plants"][1])
    dt, T, record_every = float(values["dt"][0]), float(values["T"][0]), values["record_every"][0]
    record_given = None if record_every is None else float(record_every)
    transient = getattr(args, "transient", None)
    transient = spec.transient if transient is None else float(transient)
    accuracy = accuracy_request(args, config)
    from ..sim._budget import step_count

    step_count(T, dt, "T")  # T / dt; a ratio that overflows is an error naming T and dt
    if accuracy is not None:  # the step rules of the request, before any work
        _check_accuracy(example, params, T, transient, accuracy, dt if dt_given else None, record_given)
    if accuracy is None or dt_given:
        check_whole_steps(T, dt, "T")
    if accuracy is not None and not dt_given:  # checked against the candidates; derived again from the choice
        from ..base._grid import default_record_every

        dt = _provisional_step(T, dt, record_given)
        record_every = record_given or default_record_every(dt, DEFAULT_RECORD_EVERY)
    else:
        record_every = _record_interval(record_given, dt)
    from ..design._parameters import RunSettings

    run = RunSettings(T=T, dt=dt, transient=transient, record_every=record_every, plants=plants)
    return RunSetup(example, variant, params, run, config, sets, accuracy=accuracy, dt_given=dt_given,
                    record_every_given=record_given)


def _record_interval(given: float | None, dt: float) -> float:
    """A given recording interval (checked: a multiple of dt), else the smallest multiple of dt >= 0.05."""
    from ..base._grid import default_record_every, is_multiple

    if given is None:
        return default_record_every(dt, DEFAULT_RECORD_EVERY)
    if not is_multiple(given, dt):
        raise ValueError(f"--record-every {given:g}: expected a positive multiple of dt={dt:g}")
    return given


def accuracy_request(args: argparse.Namespace, config: dict, default: float | None = None) -> float | None:
    """REL: ``--accuracy``, else ``[accuracy] rel`` of the config, else ``default`` (checked)."""
    from ..studies._accuracy import check_rel

    rel = getattr(args, "accuracy", None)
    if rel is None:
        rel = config.get("accuracy", {}).get("rel")
        if rel is not None:
            return check_rel(rel, f"--config {getattr(args, 'config', '')}: [accuracy] rel")
        rel = default
    return None if rel is None else check_rel(rel)


def choose_run_step(setup: RunSetup, *, log=print) -> RunSetup:
    """Run the probe of an accuracy request (``setup.accuracy``) and return the setup at its step.

    Without a request the setup is returned as it is. A given dt is kept and its error estimated; else
    the largest compatible step meeting REL is chosen, falling back to the example's dt.
    """
    if setup.accuracy is None:
        return setup
    from ..design._examples import get_example
    from ..studies._accuracy import choose_step

    choice = choose_step(setup.example, setup.variant, setup.spec_values(), setup.T, setup.transient, setup.accuracy,
                         dt=setup.dt if setup.dt_given else None, record_every=setup.record_every_given,
                         fallback_dt=get_example(setup.example).dt, log=log)
    return setup.with_step(choice)


def check_study_args(tasks, args: argparse.Namespace, **rows) -> None:
    """Sizes before work (:mod:`torch_adaptive.studies._sizes`), ``--allow-large`` the override: with ``tasks``, a
    study's chunks in memory (a chunk times the chunks ``--executor``/``--workers`` run at once) and on disk under
    ``--out``; with ``tasks`` None, before planning, its ``rows=``, ``variants=`` and ``rows_flag=``."""
    from ..studies._sizes import check_study, check_study_rows, concurrent_chunks

    workers = concurrent_chunks(getattr(args, "executor", "process"), getattr(args, "workers", None))
    if tasks is None:
        check_study_rows(workers=workers, chunk_size=getattr(args, "chunk_size", None), out_dir=args.out,
                         allow_large=getattr(args, "allow_large", False), **rows)
        return
    check_study(tasks, workers=workers, out_dir=args.out, allow_large=getattr(args, "allow_large", False))


def ready_study(plans: list, args: argparse.Namespace) -> list:
    """The final plans of a study (at the chosen step): sizes checked again, chunks marked ``--allow-large``."""
    from ..studies._sizes import allow_large

    check_study_args([task for plan in plans for task in getattr(plan, "all_tasks", plan.tasks)], args)
    return [allow_large(plan) for plan in plans] if getattr(args, "allow_large", False) else plans


def check_output_dir(path, flag: str = "--out"):
    """Check, before any work, that ``path`` can be (or is) a writable folder; create nothing.

    The nearest existing ancestor must be a folder we can write into (a probe file is created and
    removed there), and ``path`` itself, if it exists, must be a folder.

    Returns:
        ``path`` as a :class:`pathlib.Path`.

    Raises:
        ValueError: naming ``flag`` and the reason (exists as a file, a parent is a file, not writable).
    """
    import os
    import tempfile
    from pathlib import Path

    path = Path(path)
    if str(path) == "":
        raise ValueError(f"{flag}: expected a folder, got an empty path")
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path}: exists and is not a folder")
    ancestor = path
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if ancestor.exists() and not ancestor.is_dir():
        raise ValueError(f"{flag} {path}: {ancestor} is a file, so the folder cannot be created")
    try:
        handle, probe = tempfile.mkstemp(prefix=".ta-write-check-", dir=ancestor)
        os.close(handle)
        os.remove(probe)
    except OSError as err:
        raise ValueError(f"{flag} {path}: cannot write into {ancestor} ({err.strerror or err})") from None
    return path


# ----------------------------------------------------------------------------------- one folder, one run
# the arguments that say how and where a run is computed, not what: left out of its settings
RUN_SETTINGS_IGNORED = ("func", "command_line", "out", "overwrite", "traceback", "executor", "workers",
                        "chunk_size", "progress", "figures", "no_figures", "claimed_output")


def add_overwrite_argument(parser: argparse.ArgumentParser) -> None:
    """``--overwrite``: replace the results of another run in ``--out`` (refused without it)."""
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results of another run in --out whole (without it such a folder is "
                             "refused, naming the settings that differ; the same run resumes)")


def run_settings(args: argparse.Namespace) -> dict:
    """What defines a command's run, for its manifest: the command and its arguments (not those of
    :data:`RUN_SETTINGS_IGNORED`), with ``--config`` as the file's contents rather than its path."""
    from ..design._config import load_config

    settings = {key: value for key, value in sorted(vars(args).items()) if key not in RUN_SETTINGS_IGNORED}
    if settings.get("config"):
        settings["config"] = load_config(settings["config"])
    return settings


def study_settings(command: str, tasks, run) -> dict:
    """What defines a study's run: the command, T, dt and T_tr, and a digest of its chunk keys without the code
    identity (:func:`~torch_adaptive.studies._sweep.run_identity`: rows, variants, parameters, seeds, settings),
    so that a replay through the written config.toml resumes the run, while a code change alone does not make
    it another run (its chunks are recomputed)."""
    from ..studies._sweep import run_identity

    return {"command": command, "T": run.t_end, "dt": run.dt, "transient": run.transient,
            "record_every": run.record_every, "chunks": run_identity(tasks)}


def check_output(args: argparse.Namespace, folder=None, *, figures: bool = True, subfolders=()) -> None:
    """Before any work: check what could fail late in the output folder (``folder``, default ``--out``): the figure
    backend, the writability of every subfolder, the free space; change nothing (the claim comes later:
    :func:`claim_output`)."""
    from ..design._files import claim_folder

    claim_folder(args.out if folder is None else folder, None, figures=figures, subfolders=subfolders)


def claim_output(args: argparse.Namespace, folder=None, *, figures: bool = True, subfolders=(),
                 settings: dict | None = None) -> None:
    """Claim the output folder (``folder``, default ``--out``) for this run, before its work
    (:func:`~torch_adaptive.design._files.claim_folder`: another run's folder is refused unless ``--overwrite``;
    figure backend, writable subfolders and free space checked; marked incomplete until the run's manifest).

    Args:
        settings: what defines the run (a study's: :func:`study_settings`); default :func:`run_settings`.
    """
    from pathlib import Path

    from ..design._files import claim_folder, plain_settings

    folder = Path(args.out if folder is None else folder)
    settings = plain_settings(run_settings(args) if settings is None else settings)
    created = not folder.exists()
    claim_folder(folder, settings, overwrite=getattr(args, "overwrite", False), figures=figures,
                 subfolders=subfolders, command=getattr(args, "command_line", None))
    args.claimed_output = (folder, settings, created)


def finish_output(args: argparse.Namespace) -> None:
    """After a successful command: mark its claimed folder's manifest complete where the command wrote none
    there (``ablate --seeds``: the manifests are in the seed folders)."""
    claimed = getattr(args, "claimed_output", None)
    if claimed is not None:
        from ..design._files import mark_complete

        mark_complete(*claimed[:2])


def abandon_output(args: argparse.Namespace) -> None:
    """After a command refused its arguments late (a ``ValueError`` after the claim): remove the folder the claim
    created if nothing but its manifest is in it, so that an error leaves no empty run folder behind."""
    claimed = getattr(args, "claimed_output", None)
    if claimed is not None and claimed[2]:
        folder = claimed[0]
        if folder.is_dir() and {p.name for p in folder.iterdir()} <= {"manifest.json"}:
            import shutil

            shutil.rmtree(folder)
