"""Ctrl-C, the stop signals and how a command exits: the handler that ends a command in one line while
its modules load, the hand-over to Python's own once they have, Ctrl-Cs hidden behind other errors,
the signals that stop a run, and the exit that keeps the status a command chose.

It imports nothing of sacpipe and nothing heavy: ``sacpipe/__init__.py`` takes its handler from here
before anything else loads.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn

# "<pid of a parallel sweep's process>:<its stop file>": its job processes (joblib's workers)
# inherit it from the sweep's process (sacpipe.sweep.SweepStop) and load sacpipe as they start: from
# then on, a stop signal stops the sweep instead of ending the worker (sacpipe.sweep.hold_sweep_signals).
SWEEP_STOP_ENV = "SACPIPE_SWEEP_STOP"


def interrupted_while_loading(signum, frame) -> None:
    """``python -m sacpipe.X``'s handler of the stop signals until its modules have loaded (:func:`loaded`)."""
    print("sacpipe: interrupted while starting; nothing was run", file=sys.stderr, flush=True)
    os._exit(130)  # nothing has run yet; an exception raised here could surface in whatever import it hits


class EvaluationStopped(Exception):
    """A stop asked for during an evaluation or a film: it ends at once, and is not recorded."""


def loaded() -> None:
    """Hand SIGINT back to Python (KeyboardInterrupt) once an entry point's modules have loaded:
    until then a ``python -m sacpipe.X`` ends in one line on Ctrl-C (``sacpipe/__init__.py``).
    SIGTERM and SIGHUP raise it too, so that every phase a run's own handler does not cover (the
    set-up, a sweep between its jobs, an evaluation, a report) ends as a Ctrl-C does there: one
    line, status 130, its folder as it was or set aside, not a silent death by the default action."""
    ours = [signum for signum in stop_signals() if signal.getsignal(signum) is interrupted_while_loading]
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


_COMMAND = False  # set by as_command(): this process is an entry point, and an exit it chooses ends it


def as_command() -> None:
    """Mark this process as an entry point (:func:`sacpipe.cli.command`): see :func:`exit_with`."""
    global _COMMAND
    _COMMAND = True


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


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one clear line to stderr and exit (no traceback): status 2 for what the user asked
    (a bad value, a bad path), 1 for a run that failed (divergence, a checkpoint not written),
    130 for a Ctrl-C."""
    print(f"sacpipe: {message}", file=sys.stderr)
    exit_with(code)


# SIGHUP as the process found it when sacpipe was imported: ignored under nohup, whose runs outlive their terminal.
HANGUP_IGNORED = signal.getsignal(signal.SIGHUP) is signal.SIG_IGN


def stop_signals() -> tuple[int, ...]:
    """The signals that stop a run with a checkpoint, and that a stopping process holds off: Ctrl-C,
    SIGTERM (a scheduler's preemption) and SIGHUP (its terminal closed), unless it started with
    SIGHUP ignored (nohup)."""
    return (signal.SIGINT, signal.SIGTERM) + (() if HANGUP_IGNORED else (signal.SIGHUP,))
