"""The command line of the entry points: their argument parser, the runner of an entry point (its exit
status, its output's reader gone), and Hydra's command line, whose refusals of what was typed are
one line each."""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from sacpipe.messages import first_line
from sacpipe.signals import as_command, exit_with, fail, interrupts_kept, loaded
from sacpipe.sweep import (
    RunFolderGuard,
    SweepRefused,
    SweepStop,
    SweepStopped,
    restore_run_folder,
    sweep_again,
    sweep_stopped_line,
    untouched,
)
from sacpipe.terminal import SIGPIPE_STATUS, TerminalStream, quiet_streams, reader_gone


class Parser(argparse.ArgumentParser):
    """argparse, whose refusals are one line that says where the options are listed (not its usage)."""

    def parse_args(self, *args, **kwargs):
        parsed = super().parse_args(*args, **kwargs)
        loaded()  # an entry point's main() parses its arguments first
        return parsed

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message} ({self.prog} --help lists the options)", file=sys.stderr)
        exit_with(2)


def command(main: Callable[[], int | None]) -> NoReturn:
    """Run an entry point (``if __name__ == "__main__"``) and end with the status it chose: what
    ``main`` returns (None: 0), or the status of the exit it took (:func:`fail`, a refusal, a
    Ctrl-C's 130). Either way its work is over: a Ctrl-C while Python then exits (a few tenths of a
    second of finalizers, after torch and MuJoCo) is ignored (:func:`exit_with`); it would end the
    command by SIGINT, status -2 to a parent, as if its work had been cut short."""
    as_command()
    if sys.stderr is not None:  # None: started with descriptor 2 closed
        sys.stderr = TerminalStream.of(sys.stderr)  # its messages are not its work: a closed terminal stops neither
    code = None
    try:
        try:
            code = main()
        except SystemExit as stop:
            code = stop.code
        for stream in (sys.stdout, sys.stderr):  # what it printed reaches its reader now, not as Python exits
            if stream is not None:
                stream.flush()
    except BrokenPipeError:
        if not reader_gone(sys.stdout):  # another pipe's (a subprocess's): not this command's output
            raise
        quiet_streams(sys.stdout)  # its output's reader went away (``--help | head``): nothing more to tell it
        code = SIGPIPE_STATUS if code in (0, None) else code
    if RunFolderGuard.sweep is not None:  # a sweep stopped before its end (a Ctrl-C): what its jobs met so far
        RunFolderGuard.list_noted_jobs("of the sweep's jobs before it stopped")
    exit_with(code)


def _given(key: str, argv: list[str]) -> str:
    """The value ``argv`` gives ``key`` (``key=value`` or ``+key=value``), as typed."""
    for arg in argv:
        name, sep, value = arg.partition("=")
        if sep and name.lstrip("+~") == key:
            return value
    return "?"


def unreadable_config(err: BaseException) -> str | None:
    """One line for a config file that is not YAML sacpipe reads (a syntax error, bytes that are not
    UTF-8, a ``!!python/...`` tag, which is refused and never run), naming the file; None for any other error."""
    import yaml

    if isinstance(err, yaml.YAMLError):
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        where = f"{mark.name}, line {mark.line + 1}" if mark is not None else "a config file"
        problem = " ".join(filter(None, (getattr(err, "context", None), getattr(err, "problem", None))))
        if "python/" in (problem or ""):
            problem = f"{problem} (config files are plain YAML: a tag that would run Python is refused, not run)"
        return f"{where}: not valid YAML: {problem or first_line(err)}"
    if isinstance(err, UnicodeDecodeError):
        tb, path = err.__traceback__, None
        while tb is not None:  # Hydra's file config source holds the file it was reading
            path = tb.tb_frame.f_locals.get("full_path", path)
            tb = tb.tb_next
        return f"{path or 'a config file'}: not UTF-8 text ({err.reason} at byte {err.start})"
    return None


def composition_error(err: BaseException, schema: type, argv: list[str]) -> str | None:
    """One line for an error Hydra raises while composing the config (an unknown key, a value of
    the wrong type, an option a group does not have, an override it cannot parse), with the
    closest key where a key was misspelled; None for any other error."""
    from hydra.errors import HydraException, MissingConfigException, OverrideParseException

    if (line := unreadable_config(err)) is not None:
        return line
    if not isinstance(err, HydraException | OverrideParseException):
        return None
    text, cause = str(err), err.__cause__
    if match := re.search(r"Could not override '([^']+)'", text):
        from sacpipe.validation import unknown_key_error

        key, value = match[1], _given(match[1], argv)
        if key.startswith("env.kwargs."):  # a free-form dict: its keys are added, with +
            return f"{key}={value}: env.kwargs takes new keys with +, as +{key}={value}"
        group = key.partition(".")[0]
        chosen = [arg.partition("=")[2] for arg in argv if arg.partition("=")[0] == group]
        option = chosen[-1] if chosen and "," not in chosen[-1] else None  # (a sweep over options: none chosen)
        return str(unknown_key_error(key, value, schema, option))
    if match := re.search(r"Error merging override (\S+)", text):
        key, _, value = match[1].partition("=")
        reason = str(cause).splitlines()[0] if cause is not None else text.splitlines()[-1]
        return f"{key.lstrip('+~')}={value} is not allowed: {reason}"
    if isinstance(err, MissingConfigException) and (match := re.search(r"Could not find '([^'/]+)/([^']+)'", text)):
        group, option = match[1], match[2]
        options = re.findall(r"^\t(\S+)$", text.split("Config search path")[0], flags=re.M)
        return f"{group}={option} is not an option of {group}; the options: {', '.join(options)}"
    if isinstance(err, OverrideParseException):
        return f"{' '.join(text.split('See https')[0].split())} (Hydra's override syntax: key=value)"
    return " ".join(text.split())


def hydra_cli(
    main: Callable[[], Any], argv: list[str], schema: type, command: str, example: str, work: str = "training"
) -> None:
    """Run a ``@hydra.main`` function as ``python -m MODULE ARGV`` would, every refusal of what
    was typed in one line and exit status 2: an unknown ``--flag``, and what Hydra refuses while
    composing the config (:func:`composition_error`). ``HYDRA_FULL_ERROR=1`` keeps Hydra's own text.
    Ctrl-C before ``main`` starts its ``work`` ends in one line too, with status 130."""
    from hydra._internal.utils import get_args_parser  # the flags hydra.main accepts

    parsed, unknown = get_args_parser().parse_known_args(argv[1:])
    if unknown:
        fail(f"unknown option {unknown[0]}: {command} takes key=value settings, e.g. {example} (--help lists them)")
    resumes = [arg for arg in parsed.overrides if arg.partition("=")[0].lstrip("+~") == "resume"]
    if parsed.multirun and resumes:  # a sweep would train new runs and leave the named ones as they were
        fail(
            f"{resumes[0]} with --multirun: resume= continues one run, without --multirun (one command per "
            "run); a sweep goes on by running its own command again with its hydra.sweep.dir"
        )
    sys.argv = quote_path_overrides(argv)
    if os.environ.get("HYDRA_FULL_ERROR") == "1":
        loaded()
        try:
            main()
        except SweepStopped:
            sweep_stopped_line()
        finally:
            SweepStop.end()
        return
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises its errors here, to be told in one line
    try:
        loaded()
        with interrupts_kept():
            main()
    except SweepStopped:  # a parallel sweep's jobs, stopped: each has said how it ended
        sweep_stopped_line()
    except KeyboardInterrupt:  # while Hydra composed the config, before a run began (or a sweep's next job)
        stop = SweepStop.end()
        if stop is not None and stop.killed:  # joblib has ended its workers
            why = "by a second signal" if len(stop.signals) > 1 else "(its jobs could not be told to stop)"
            again = sweep_again(RunFolderGuard.sweep)
            fail(
                f"stopped at once {why}: the sweep's running jobs ended without a final checkpoint "
                f"(a job continues from its last one); to go on, {again}",
                code=130,
            )
        if RunFolderGuard.sweep is not None:
            again = sweep_again(RunFolderGuard.sweep)
            fail(f"interrupted between the sweep's jobs: the sweep stopped; to go on, {again}", code=130)
        fail(f"interrupted before {work} started; {untouched(restore_run_folder())}", code=130)
    except Exception as err:
        if isinstance(err, BrokenPipeError):  # its output's reader went away: no folder to blame (command())
            raise
        if isinstance(err, SweepRefused):
            fail(f"invalid config: {err}")
        line = composition_error(err, schema, argv[1:])  # first: a missing config option is an OSError too
        if line is not None:
            fail(f"invalid config: {line}")
        if isinstance(err, OSError):  # Hydra making an output folder (a sweep's) that cannot be made
            fail(f"cannot make {err.filename or 'the output folder'}: {err.strerror or err}; give another folder")
        raise
    finally:  # whatever ended the sweep (a worker that died: joblib's own error), its handlers go
        SweepStop.end()


PATH_KEYS = ("resume", "checkpoint", "out", "video_path")  # main's resume=, evaluate's paths


def quote_path_overrides(argv: list[str], keys: tuple[str, ...] = PATH_KEYS) -> list[str]:
    """Quote the value of a path key (``resume=PATH``, ``checkpoint=PATH``, ...) for Hydra's override parser.

    A sweep job's folder is named after its overrides (``.../alpha=fixed,schedule=single/seed0``),
    and ``=`` or ``,`` in an unquoted value is a Hydra syntax error (or, for ``,``, a sweep over
    paths); a folder named like a number (``1e3``, ``1_0``) would be read as one and rewritten. A
    path is never meant as any of these, so an unquoted one is wrapped in single quotes here (a
    ``'`` in it escaped); a value the user already quoted, and ``null``, are left as they are.
    """
    quoted = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key.lstrip("+") in keys and value and value[0] not in "'\"" and value != "null":
            # Hydra's quoted strings: a quote is escaped, and so are backslashes before a quote or the end.
            value = "'" + re.sub(r"(\\*)('|$)", lambda m: m[1] * 2 + ("\\'" if m[2] else ""), value) + "'"
            arg = f"{key}={value}"
        quoted.append(arg)
    return quoted
