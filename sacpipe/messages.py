"""Small helpers every module may use, at the bottom of the import graph: a library's error in one
line, and a line written from a signal handler."""

from __future__ import annotations

import os
from contextlib import suppress


def first_line(err: BaseException) -> str:
    """A library's error in one line: its type and the first line of its message."""
    lines = str(err).splitlines()
    return f"{type(err).__name__}: {lines[0]}" if lines else type(err).__name__


def mujoco_gl_error(err: BaseException) -> str | None:
    """One line for MuJoCo's refusal of ``MUJOCO_GL`` (raised as TorchRL or gymnasium first import it), else None."""
    if isinstance(err, RuntimeError) and "MUJOCO_GL" in str(err):
        return f"{first_line(err).partition(': ')[2]}: unset it (sacpipe then uses egl), or set egl, osmesa or glfw"
    return None


def told_mujoco_gl(previous):
    """An excepthook for ``python -m sacpipe.X``: MuJoCo's refusal of ``MUJOCO_GL``, raised wherever an
    entry point first imports TorchRL or gymnasium's MuJoCo envs, as one line and status 2; any
    other error as ``previous`` tells it."""

    def hook(kind, err, tb) -> None:
        line = mujoco_gl_error(err)
        if line is None:
            previous(kind, err, tb)
            return
        with suppress(OSError):
            os.write(2, f"sacpipe: {line}\n".encode())
        os._exit(2)

    return hook


def say(line: str) -> None:
    """A line to stderr from a signal handler: one ``write`` to the descriptor, never the buffered
    stream that the interrupted code may be writing to (a reentrant write raises)."""
    with suppress(OSError):
        os.write(2, (line + "\n").encode())


def plural(count: int, noun: str) -> str:
    """``1 episode``, ``2 episodes``, ``0 jobs``."""
    return f"{count} {noun}{'s' if count != 1 else ''}"
