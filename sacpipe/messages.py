"""Small helpers every module may use, at the bottom of the import graph: a library's error in one
line, and a line written from a signal handler."""

from __future__ import annotations

import os
from contextlib import suppress


def first_line(err: BaseException) -> str:
    """A library's error in one line: its type and the first line of its message."""
    lines = str(err).splitlines()
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__


def say(line: str) -> None:
    """A line to stderr from a signal handler: one ``write`` to the descriptor, never the buffered
    stream that the interrupted code may be writing to (a reentrant write raises)."""
    with suppress(OSError):
        os.write(2, (line + "\n").encode())
