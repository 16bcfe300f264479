"""What the terminal shows, and what becomes of a command whose reader went away: stderr wrapped so that
a closed pipe or terminal silences messages without stopping a run, and the descriptors pointed at
/dev/null once nobody reads them."""

from __future__ import annotations

import errno
import math
import os
import select
import signal
import sys
from contextlib import suppress
from typing import Any

SIGPIPE_STATUS = 128 + signal.SIGPIPE  # 141: what a shell reports for a command a closed pipe stopped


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


class RunProgress:
    """A run's tqdm bar on stderr (through :class:`TerminalStream`, the log lines' stream too: the bar is
    cleared before each), with the last episode's and the last evaluation's return beside it. Drawn on
    a terminal only: into a file or a pipe (``2> log``, a cluster's job log) each redraw would be one
    more ``\r``-joined piece of a single endless line, and the eval lines mark progress there."""

    def __init__(self, total: int, initial: int, last_eval: float | None, *, enabled: bool) -> None:
        from tqdm import tqdm

        stream = sys.stderr
        self.bar = tqdm(
            total=total,
            initial=initial,
            disable=not (enabled and stream is not None and stream.isatty()),
            file=TerminalStream.of(stream),
            unit="step",
            dynamic_ncols=True,
            mininterval=0.5,
        )
        self.postfix = {"ret": math.nan, "eval": math.nan if last_eval is None else round(last_eval, 1)}
        self.bar.set_postfix(self.postfix)

    def advance(self, steps: int) -> None:
        self.bar.update(steps)

    def episode(self, last_return: float | None) -> None:
        if last_return is not None:
            self.postfix["ret"] = round(last_return, 1)
            self.bar.set_postfix(self.postfix, refresh=False)

    def evaluated(self, mean: float | None, *, refresh: bool = False) -> None:
        if mean is not None:
            self.postfix["eval"] = round(mean, 1)
            self.bar.set_postfix(self.postfix, refresh=refresh)

    def close(self) -> None:
        self.bar.close()
