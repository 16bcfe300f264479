"""Command-line helpers shared by the entry points."""

from __future__ import annotations

import argparse
import errno
import functools
import os
import re
import select
import shlex
import signal
import sys
import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, NoReturn

from hydra.experimental.callback import Callback

from sacpipe import SWEEP_STOP_ENV


def loaded() -> None:
    """Hand SIGINT back to Python (KeyboardInterrupt) once an entry point's modules have loaded:
    until then a ``python -m sacpipe.X`` ends in one line on Ctrl-C (``sacpipe/__init__.py``).
    SIGTERM and SIGHUP raise it too, so that every phase a run's own handler does not cover (the
    set-up, a sweep between its jobs, an evaluation, a report) ends as a Ctrl-C does there: one
    line, status 130, its folder as it was or set aside, not a silent death by the default action."""
    import sacpipe

    ours = [signum for signum in stop_signals() if signal.getsignal(signum) is sacpipe._interrupted_while_loading]
    for signum in ours:
        signal.signal(signum, signal.default_int_handler)
    if signal.SIGINT in ours:
        sys.unraisablehook = _interrupt_again(sys.unraisablehook)


_RESENT: list = []  # the Ctrl-Cs _interrupt_again will send again: cancelled by a deliberate exit


def _interrupt_again(previous: Callable) -> Callable:
    """An unraisable-exception hook that gives a Ctrl-C back: Python prints and drops an exception
    raised where none can propagate (a finalizer, the callback of an import's lock, as a Ctrl-C
    while torch imports once met), and the command went on as if no Ctrl-C had come. Sent again
    (from a thread, a moment later: a signal raised in the hook itself would be dropped with it), it
    comes out of the code that runs then. Only while Python's own handler has SIGINT: a training's
    handler raises KeyboardInterrupt for a second signal only, when its stop is already under way."""

    def hook(unraisable) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and (
            signal.getsignal(signal.SIGINT) is signal.default_int_handler
        ):
            import threading

            again = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT))
            again.daemon = True  # (not waited for at exit)
            try:
                again.start()
                _RESENT.append(again)
                return
            except RuntimeError:  # no new thread while the interpreter exits: Python's own report
                pass
        previous(unraisable)

    return hook


class Parser(argparse.ArgumentParser):
    """argparse, whose refusals are one line that says where the options are listed (not its usage)."""

    def parse_args(self, *args, **kwargs):
        parsed = super().parse_args(*args, **kwargs)
        loaded()  # an entry point's main() parses its arguments first
        return parsed

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message} ({self.prog} --help lists the options)", file=sys.stderr)
        exit_with(2)


def interrupt_behind(err: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C behind ``err``, if one is: an extension module that is loading when it comes
    turns it into its own error, raised from it (pybind11's ``ImportError: initialization failed``,
    as MuJoCo's ``mujoco._specs`` raises while gymnasium or TorchRL import it)."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def reraise_interrupt(err: BaseException) -> None:
    """Raise the Ctrl-C behind ``err`` as a KeyboardInterrupt (:func:`interrupt_behind`), so that
    a handler of some other error neither reports it as that error nor swallows it."""
    if interrupt_behind(err) is not None:
        raise KeyboardInterrupt from err


@contextmanager
def interrupts_kept() -> Iterator[None]:
    """Whatever error its block raises with a Ctrl-C behind it leaves it as a KeyboardInterrupt."""
    try:
        yield
    except Exception as err:
        reraise_interrupt(err)
        raise


_COMMAND = False  # set by command(): this process is an entry point, and an exit it chooses ends it


def exit_with(code: int | str | None) -> NoReturn:
    """``sys.exit(code)``, with ``code`` the status the parent process sees, after a Ctrl-C too.
    In an entry point (:func:`command`), a Ctrl-C from here on is ignored: while the exit unwinds
    (``finally`` blocks, Hydra's own) it would replace it with a traceback and a SIGINT's status.

    CPython (3.10 to 3.13 here) marks a KeyboardInterrupt raised inside an ``exec`` or ``eval`` of a
    string as unhandled even when the program catches it (dataclasses and namedtuple exec their
    generated code, so a Ctrl-C while torch imports lands there), and ``python -m`` then ends by
    SIGINT, status -2 to a parent, instead of with ``code``. An ``exec`` that completes clears
    the mark."""
    if _COMMAND:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for signum in (signal.SIGTERM, signal.SIGHUP):  # still end an exit that hangs (a logger's teardown)
            if signal.getsignal(signum) is signal.default_int_handler:
                signal.signal(signum, signal.SIG_DFL)
    exec("pass")  # a constant string: only the interpreter's mark is wanted
    for again in _RESENT:  # the command is ending as it chose: no Ctrl-C sent again into its exit
        again.cancel()
    sys.exit(code)


SIGPIPE_STATUS = 128 + signal.SIGPIPE  # 141: what a shell reports for a command a closed pipe stopped
# SIGHUP as the process found it when sacpipe was imported: ignored under nohup, whose runs outlive their terminal.
HANGUP_IGNORED = signal.getsignal(signal.SIGHUP) is signal.SIG_IGN


def stop_signals() -> tuple[int, ...]:
    """The signals that stop a run with a checkpoint, and that a stopping process holds off: Ctrl-C,
    SIGTERM (a scheduler's preemption) and SIGHUP (its terminal closed), unless it started with
    SIGHUP ignored (nohup)."""
    return (signal.SIGINT, signal.SIGTERM) + (() if HANGUP_IGNORED else (signal.SIGHUP,))


# Write errors that say the stream's reader is gone for good: a pipe's reader exited, a terminal closed.
READER_GONE = (errno.EPIPE, errno.EIO, errno.ENXIO)


class TerminalStream:
    """stderr as an entry point and the progress bar write to it. Once its reader is gone (a pipe's
    reader exited, ``| head``; a terminal closed, EIO), it goes quiet and the run trains on: messages
    and a bar are not run files, and losing them must not stop a run (tqdm itself only survives EIO;
    the log file, ``main.log``, still gets every line). Another write error (a full disk under
    ``2> file``) loses that write only. It compares equal to the stream it wraps, as tqdm and
    logging compare streams (a bar is cleared before a log line on the same stream)."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream.stream if isinstance(stream, TerminalStream) else stream  # one level, always
        self.gone = False

    @classmethod
    def of(cls, stream: Any) -> TerminalStream:
        """``stream`` itself if it is one already (a wrapper is never wrapped again), else one around it."""
        return stream if isinstance(stream, cls) else cls(stream)

    def write(self, text: str) -> int:
        if not self.gone:
            try:
                return self.stream.write(text)
            except OSError as err:
                self._failed(err)
        return len(text)

    def flush(self) -> None:
        if not self.gone:
            try:
                self.stream.flush()
            except OSError as err:
                self._failed(err)

    def _failed(self, err: OSError) -> None:
        """A reader gone: from now on the stream's descriptor writes to /dev/null, so that what its
        buffer still holds, and every later line, goes there instead of failing again at exit."""
        if err.errno in READER_GONE:
            self.gone = True
            quiet_streams(self.stream)

    def __eq__(self, other: object) -> bool:
        return self.stream is (other.stream if isinstance(other, TerminalStream) else other)

    def __hash__(self) -> int:
        return hash(self.stream)

    def __getattr__(self, name: str) -> Any:  # fileno, isatty, encoding: the stream's own
        return getattr(self.stream, name)


def reader_gone(stream: Any) -> bool:
    """Whether the reader of ``stream``'s pipe or terminal is gone (poll says so at once)."""
    try:
        poll = select.poll()
        poll.register(stream.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # None, or no descriptor
        return False


def quiet_streams(*streams: Any) -> None:
    """Point ``streams`` (stdout and stderr by default) at /dev/null: their reader went away, and
    Python's flush of them at exit would fail too (and turn the exit status into 120)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in streams or (sys.stdout, sys.stderr):
        with suppress(AttributeError, OSError, ValueError):  # None, or a stream without a descriptor
            os.dup2(devnull, stream.fileno())
    os.close(devnull)


def command(main: Callable[[], int | None]) -> NoReturn:
    """Run an entry point (``if __name__ == "__main__"``) and end with the status it chose: what
    ``main`` returns (None: 0), or the status of the exit it took (:func:`fail`, a refusal, a
    Ctrl-C's 130). Either way its work is over: a Ctrl-C while Python then exits (a few tenths of a
    second of finalizers, after torch and MuJoCo) is ignored (:func:`exit_with`); it would end the
    command by SIGINT, status -2 to a parent, as if its work had been cut short."""
    global _COMMAND
    _COMMAND = True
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


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one clear line to stderr and exit (no traceback): status 2 for what the user asked
    (a bad value, a bad path), 1 for a run that failed (divergence, a checkpoint not written),
    130 for a Ctrl-C."""
    print(f"sacpipe: {message}", file=sys.stderr)
    exit_with(code)


def _given(key: str, argv: list[str]) -> str:
    """The value ``argv`` gives ``key`` (``key=value`` or ``+key=value``), as typed."""
    for arg in argv:
        name, sep, value = arg.partition("=")
        if sep and name.lstrip("+~") == key:
            return value
    return "?"


def composition_error(err: BaseException, schema: type, argv: list[str]) -> str | None:
    """One line for an error Hydra raises while composing the config (an unknown key, a value of
    the wrong type, an option a group does not have, an override it cannot parse), with the
    closest key where a key was misspelled; None for any other error."""
    from hydra.errors import HydraException, MissingConfigException, OverrideParseException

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

    _, unknown = get_args_parser().parse_known_args(argv[1:])
    if unknown:
        fail(f"unknown option {unknown[0]}: {command} takes key=value settings, e.g. {example} (--help lists them)")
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
        line = composition_error(err, schema, argv[1:])  # first: a missing config option is an OSError too
        if line is not None:
            fail(f"invalid config: {line}")
        if isinstance(err, OSError):  # Hydra making an output folder (a sweep's) that cannot be made
            fail(f"cannot make {err.filename or 'the output folder'}: {err.strerror or err}; give another folder")
        raise
    finally:  # whatever ended the sweep (a worker that died: joblib's own error), its handlers go
        SweepStop.end()


def sweep_stopped_line() -> NoReturn:
    """End a parallel sweep that a stop ended: its jobs that the stop ended, then one line, 130."""
    SweepStop.end()
    again = sweep_again(RunFolderGuard.sweep)
    RunFolderGuard.list_noted_jobs("as the sweep stopped")
    fail(f"the sweep stopped; to go on, {again}", code=130)


def sweep_again(sweep_dir: str | Path) -> str:
    """How a sweep goes on: its jobs that hold a run continue it, the finished ones are skipped."""
    return "run the sweep's command again with " + shlex.quote(f"hydra.sweep.dir={sweep_dir}")


PATH_KEYS = ("resume", "checkpoint")


def quote_path_overrides(argv: list[str], keys: tuple[str, ...] = PATH_KEYS) -> list[str]:
    """Quote the value of ``resume=PATH`` / ``checkpoint=PATH`` for Hydra's override parser.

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


def parallel_jobs(hydra_cfg: Any) -> int:
    """How many jobs the launcher runs at once: 1 unless it is joblib's, whose count of the cores
    (``n_jobs=-1``: all of them) is that of the cores this process may use (its CPU affinity)."""
    launcher = hydra_cfg.launcher
    if "n_jobs" not in launcher:
        return 1
    from joblib import effective_n_jobs

    return max(1, effective_n_jobs(launcher.n_jobs))


class SweepStopped(Exception):
    """Raised by a parallel sweep's job that a stop ended or kept from starting, under a sweeper
    that launches jobs again and again with what they returned (Optuna's): Hydra hands it to the
    sweeper, which launches no more, and :func:`hydra_cli` ends the sweep in one line. Under
    Hydra's basic sweeper, which launches every job at once, a job returns: the sweep's end
    (``on_multirun_end``) says it stopped, without Hydra's "Error executing job" line."""


class SweepStop:
    """The stop signals of a sweep whose jobs train in joblib's worker processes, for the sweep's
    own process (which only waits for them). Python's KeyboardInterrupt there makes joblib kill its
    workers at once, and every running job would lose what it trained since its last checkpoint;
    a SIGTERM to that process alone (``kill PID``) would end it and leave its workers training on
    unseen. Instead the first signal writes the sweep's stop file: each running job stops as a
    signal stops it (a checkpoint, ``"interrupted"``), a job not yet begun does not start, and the
    sweep ends once they have, in one line, status 130. A second signal (not a SIGHUP behind
    another, as systemd sends them) is Python's Ctrl-C: joblib ends its workers at once, without
    a final checkpoint."""

    active: SweepStop | None = None  # this process's, while its parallel sweep runs

    def __init__(self, stop_file: Path) -> None:
        self.stop_file = stop_file
        self.signals: list[int] = []
        self.killed = False  # the workers ended at once (a second signal, or a stop file not written)
        self.stopped = False  # set by end(): a signal came, or a job's own stop wrote the stop file
        self._previous: dict[int, Any] = {}
        self._loky: Any = None

    def start(self) -> None:
        from joblib import register_parallel_backend
        from joblib.parallel import BACKENDS

        self.stop_file.parent.mkdir(parents=True, exist_ok=True)  # Hydra makes it at the first launch
        os.environ[SWEEP_STOP_ENV] = f"{os.getpid()}:{self.stop_file}"  # the workers are started after this
        # Each worker takes the signals as it starts (a worker that gets no job never loads sacpipe):
        # Hydra's launcher names the "loky" backend and takes no initializer of its own.
        self._loky = BACKENDS["loky"]
        register_parallel_backend("loky", functools.partial(self._loky, initializer=hold_sweep_signals))
        for signum in stop_signals():
            self._previous[signum] = signal.signal(signum, self)
        SweepStop.active = self

    def __call__(self, signum: int, frame: Any) -> None:
        if self.signals and signum == signal.SIGHUP:
            return  # a hangup behind another stop asks for no more haste
        self.signals.append(signum)
        if len(self.signals) > 1:
            self.killed = True
            raise KeyboardInterrupt
        try:
            self.stop_file.write_bytes(b"")
        except OSError as err:  # the jobs cannot be told: they are ended at once, as by a second signal
            say(f"sacpipe: cannot write {self.stop_file} ({err.strerror or err}): the sweep's jobs end at once")
            self.killed = True
            raise KeyboardInterrupt from None
        say(
            f"sacpipe: {signal.Signals(signum).name}: the sweep stops; its running jobs write a checkpoint "
            "and stop, no other job starts (a second signal ends them at once)"
        )

    @classmethod
    def end(cls) -> SweepStop | None:
        """Put back the signals' handlers and joblib's backend, and remove the stop file; the
        sweep's SweepStop (None if it had none, or it has ended already)."""
        from joblib import register_parallel_backend

        self = cls.active
        if self is None:
            return None
        self.stopped = bool(self.signals) or self.stop_file.exists()
        register_parallel_backend("loky", self._loky)
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
        os.environ.pop(SWEEP_STOP_ENV, None)
        with suppress(OSError):
            self.stop_file.unlink(missing_ok=True)
        SweepStop.active = None
        return self


def first_line(err: BaseException) -> str:
    """A library's error in one line: its type and the first line of its message."""
    lines = str(err).splitlines()
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__


def say(line: str) -> None:
    """A line to stderr from a signal handler: one ``write`` to the descriptor, never the buffered
    stream that the interrupted code may be writing to (a reentrant write raises)."""
    with suppress(OSError):
        os.write(2, (line + "\n").encode())


@functools.cache
def parallel_sweep() -> tuple[int, Path] | None:
    """``(pid of the sweep's process, its stop file)`` for a process that runs a parallel sweep's
    jobs (a joblib worker; :class:`SweepStop`), None for any other (the sweep's own included).
    Read once: a worker gets it with its environment, when the sweep starts it."""
    pid, _, path = os.environ.get(SWEEP_STOP_ENV, "").partition(":")
    if not (pid.isdigit() and path) or int(pid) != os.getppid():  # not a worker of that sweep's process
        return None
    return int(pid), Path(path)


def sweep_stopped() -> bool:
    """For a job of a parallel sweep: whether the sweep has stopped, its process having taken a
    stop signal (the stop file is there) or having gone (killed: nothing is left to wait for the
    job). False for any other run. Asked wherever a run asks whether a stop signal has come: a
    ``stat`` and a ``getppid``, a few microseconds."""
    sweep = parallel_sweep()
    if sweep is None:
        return False
    if os.getppid() != sweep[0]:
        return True
    try:
        os.stat(sweep[1])
    except OSError:  # none yet (an unreadable folder, too, is no stop)
        return False
    return True


def stop_sweep(*_: Any) -> None:
    """From a parallel sweep's worker: stop the sweep (its other jobs write a checkpoint and stop),
    as one stopped job stops a sweep whose jobs run one after another. Also the worker's handler of
    the stop signals outside a run (:func:`hold_sweep_signals`)."""
    sweep = parallel_sweep()
    if sweep is not None:
        with suppress(OSError):
            sweep[1].write_bytes(b"")


def hold_sweep_signals() -> None:
    """In a parallel sweep's worker, outside a run (before its first job, between jobs, while one is
    set up): a stop signal stops the sweep. Python's Ctrl-C, or SIGTERM's default action, would end
    the worker, and joblib would then kill the others, their jobs mid-run. A run takes the signals
    from its start and gives them back after (:class:`sacpipe.trainer.RunStop`)."""
    if parallel_sweep() is not None and threading.current_thread() is threading.main_thread():
        for signum in stop_signals():
            signal.signal(signum, stop_sweep)


class RunFolderGuard(Callback):
    """Hydra callback (``hydra.callbacks`` in conf/config.yaml): notes what the run's output
    folder was before Hydra creates it or writes ``main.log`` into it, so that a command refused
    before training leaves nothing behind (:class:`sacpipe.rundir.FolderGuard`)."""

    guard = None  # the FolderGuard of this process's run (single-run mode only)
    sweep: Path | None = None  # this process's sweep folder (multirun mode only)

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        """Name the file (in the sweep folder) where this sweep's jobs note refusals and failures;
        jobs inherit it through the environment (joblib's workers, submitit's jobs)."""
        sweep_dir = RunFolderGuard.sweep = Path(str(config.hydra.sweep.dir))
        name = f".sacpipe-jobs-{uuid.uuid4().hex[:12]}"
        os.environ[JOBS_ENV] = str(sweep_dir / name)
        if parallel_jobs(config.hydra) > 1 and threading.current_thread() is threading.main_thread():
            SweepStop(sweep_dir / f"{name}.stop").start()

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        """After the last job: list the jobs that were refused or failed, and exit 1 if any were;
        for a parallel sweep that was stopped, the jobs the stop ended, and exit 130."""
        stop = SweepStop.end()
        if stop is not None and stop.stopped:
            RunFolderGuard.list_noted_jobs("as the sweep stopped")
            fail(f"the sweep stopped; to go on, {sweep_again(config.hydra.sweep.dir)}", code=130)
        if RunFolderGuard.list_noted_jobs("sweep done"):
            exit_with(1)

    @staticmethod
    def list_noted_jobs(heading: str) -> bool:
        """List the sweep's jobs that were refused or failed under ``heading`` (nothing if none
        were), remove its notes, and forget the sweep; whether any were."""
        notes = Path(os.environ.pop(JOBS_ENV, "") or os.devnull)
        try:
            lines = notes.read_text().splitlines() if notes.is_file() else []
            notes.unlink(missing_ok=True)
        except OSError:
            lines = []
        if lines:
            kinds = [line.split("\t")[0] for line in lines]
            said = ", ".join(f"{kinds.count(kind)} {kind}" for kind in dict.fromkeys(kinds))  # in the order met
            print(f"sacpipe: {heading}, {said} (each job's line above says why):", file=sys.stderr)
            for line in lines:
                kind, run_dir, _ = [*line.split("\t"), "", ""][:3]
                print(f"sacpipe:   {kind}: {run_dir}", file=sys.stderr)
        RunFolderGuard.sweep = None
        return bool(lines)

    def on_run_start(self, config: Any, **kwargs: Any) -> None:
        from sacpipe.rundir import FolderGuard

        folder = Path(str(config.hydra.run.dir))
        try:  # Hydra's own attempt fails with a traceback
            RunFolderGuard.guard = FolderGuard(folder)
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            fail(f"hydra.run.dir={folder}: cannot make this folder ({err.strerror or err}); give another hydra.run.dir")


JOBS_ENV = "SACPIPE_SWEEP_NOTES"  # the file where a sweep's jobs note refusals and failures


def note_job(kind: str, run_dir: Path, reason: str) -> None:
    """Note a sweep job that was ``refused``, ``failed``, ``interrupted`` or ``not started`` for
    the sweep's end (one appended line)."""
    notes = os.environ.get(JOBS_ENV)
    if not notes:
        return
    line = "\t".join((kind, str(run_dir), " ".join(reason.split()))) + "\n"
    try:
        fd = os.open(notes, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)
    except OSError:  # the job's own line on stderr has said it
        pass


def restore_run_folder() -> bool:
    """Leave the run's output folder as it was before this command (see :class:`RunFolderGuard`);
    False where that cannot be done (a folder made read-only since): one line says so, and the
    reason the command stops is still the one it then tells."""
    guard = RunFolderGuard.guard
    if guard is None:
        return True
    try:
        guard.restore()
        return True
    except OSError as err:
        print(
            f"sacpipe: could not leave {guard.folder} as it was ({err.filename or guard.folder}: "
            f"{err.strerror or err})",
            file=sys.stderr,
        )
        return False


def untouched(restored: bool) -> str:
    """What an interrupted command says of the run folder it was to use."""
    return "nothing of a run was changed" if restored else "no run was started there"
