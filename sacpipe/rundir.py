"""The run folder: its layout, its lock, and the rule that a refused command leaves it as it was.

A run folder holds ``config.yaml`` (the resolved config), ``summary.json`` (written at every end),
``checkpoints/``, ``metrics/``, ``main.log``, ``.hydra/`` (the command's Hydra record),
``resumes/<time>/`` (the Hydra record of each ``resume=``) and ``.lock``; with the other loggers,
``tensorboard/`` and ``wandb/``; with films, ``videos/``; and in a sweep job started again after its
run stopped before a first checkpoint, ``set-aside/<time>/`` (that run's files). Whoever reads a run
folder to change it (train, resume, a sweep job continuing its run) holds the lock first.
:mod:`sacpipe.runs` reads runs back (report, plot, resume).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import signal
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import ClassVar

from sacpipe.signals import stop_signals

SUMMARY_FILE = "summary.json"
CONFIG_FILE = "config.yaml"
RUN_ID_FILE = "run.json"  # {"run_id": ...}: written once, when the run starts; its checkpoints carry the same id
LOCK_FILE = ".lock"
LOG_FILE = "main.log"  # Hydra's job log (hydra.job.name is "main")
HYDRA_DIR = ".hydra"
CHECKPOINT_DIR = "checkpoints"
CSV_DIR = "metrics"  # the CSV logger's folder: metrics/scalars/<name>.csv
RESUMES_DIR = "resumes"  # RUN/resumes/<time>: Hydra's record of each resume=RUN
TENSORBOARD_DIR = "tensorboard"  # logger=tensorboard's event files
WANDB_DIR = "wandb"  # logger=wandb's offline runs (wandb names it: RUN/wandb/offline-run-<time>-<id>)
VIDEO_DIR = "videos"  # RUN/videos/: the films of eval.video=true and sacpipe.evaluate video=true
ASIDE_DIR = "set-aside"  # RUN/set-aside/<time>: a run's files moved out of a new run's way (set_aside)
# What a run writes in its folder (Hydra's log and record, and the lock, are the command's).
RUN_RECORDS = (SUMMARY_FILE, CONFIG_FILE, RUN_ID_FILE, CHECKPOINT_DIR, CSV_DIR, TENSORBOARD_DIR, WANDB_DIR, VIDEO_DIR)
OVERRIDES_FILE = "overrides.yaml"  # in HYDRA_DIR: the command's own overrides
HYDRA_FILE = "hydra.yaml"  # in HYDRA_DIR: Hydra's config for the command


def run_dir_of(path: str | Path) -> Path:
    """The run directory of ``RUN``, ``RUN/checkpoints`` or ``RUN/checkpoints/checkpoint-N``
    (by the names alone: the path need not exist)."""
    path = Path(path).expanduser()
    if path.parent.name == CHECKPOINT_DIR:
        return path.parent.parent
    return path.parent if path.name == CHECKPOINT_DIR else path


class RunDirError(FileExistsError):
    """The run directory already holds another run, or another process is using it."""


@contextlib.contextmanager
def written_whole(path: Path) -> Iterator[Path]:
    """A file beside ``path`` to write instead (hidden, with ``path``'s suffix, which picks a
    writer's format): it replaces ``path`` when the block ends, and is removed if the block fails,
    so that a full disk or an interrupt leaves ``path`` as it was, never empty or cut short. (A
    link at ``path`` is replaced, not written through; readers of a folder skip hidden files.)"""
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        yield partial
        os.replace(partial, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename == os.fspath(partial):  # the file meant, not one gone
            err.filename = os.fspath(path)
        raise


def write_json(path: Path, data: Mapping) -> None:
    """Write ``data`` as JSON, whole or not at all (:func:`written_whole`)."""
    with written_whole(path) as partial:
        partial.write_text(json.dumps(data, indent=2) + "\n")


class RunLock:
    """An exclusive lock on a run directory (``.lock``, ``flock``): two processes never train in
    the same folder, and a second one is refused before it reads or changes anything there. The
    kernel drops it when the process ends, however it ends. Taking it writes nothing: the holder's
    pid goes into the file once the command is accepted (:meth:`claim`), so that a refused or
    no-op command leaves ``.lock`` as it was."""

    held_here: ClassVar[dict[Path, RunLock]] = {}  # this process's locks, by run directory

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / LOCK_FILE
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        for attempt in range(10):  # a moment's grace for a reader's probe (held())
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if attempt == 9:
                    holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                    os.close(fd)
                    raise RunDirError(
                        f"run directory {self.path.parent} is in use by another sacpipe process (pid {holder}); "
                        "nothing was changed"
                    ) from None
                time.sleep(0.1)
        self._fd = fd
        RunLock.held_here[self.path.parent.resolve()] = self
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # releases the lock
            self._fd = None
            RunLock.held_here.pop(self.path.parent.resolve(), None)

    @classmethod
    def claim(cls, run_dir: Path) -> None:
        """Write this process's pid into the lock it holds on ``run_dir`` (what a second process names)."""
        lock = cls.held_here.get(Path(run_dir).resolve())
        if lock is not None and lock._fd is not None:
            os.ftruncate(lock._fd, 0)
            os.pwrite(lock._fd, str(os.getpid()).encode(), 0)

    @staticmethod
    def held(run_dir: Path) -> bool:
        """Whether a process is training in ``run_dir`` now (its lock is held)."""
        try:
            fd = os.open(Path(run_dir) / LOCK_FILE, os.O_RDONLY | os.O_NOFOLLOW)
        except (FileNotFoundError, OSError):
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # released with the close below
            return False
        except BlockingIOError:
            return True
        finally:
            os.close(fd)


def read_run_id(run_dir: Path) -> str | None:
    """The id of the run in ``run_dir`` (``run.json``); None where it has none (a run of an older
    sacpipe, or no run) or the file is not one sacpipe wrote."""
    try:
        value = json.loads((Path(run_dir) / RUN_ID_FILE).read_text()).get("run_id")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) and value else None


def holds_run(run_dir: Path) -> list[str]:
    """What in ``run_dir`` shows that a run was trained there (empty: none was)."""
    return [name for name in (SUMMARY_FILE, CHECKPOINT_DIR, CSV_DIR) if (Path(run_dir) / name).exists()]


SET_ASIDE: dict[Path, Path] = {}  # run folder -> where this process set a stopped run's files aside


def time_folder(parent: Path) -> Path:
    """``parent/<local time>``, named as Hydra names its run folders (``2026-12-19_18-26-17``)."""
    return Path(parent) / time.strftime("%Y-%m-%d_%H-%M-%S")


def set_aside(run_dir: Path, names: list[str]) -> Path:
    """Move the run files ``names`` of ``run_dir`` into ``run_dir/set-aside/<time>/`` (renames in
    one file system: nothing is copied, nothing deleted); returns that folder. For a sweep job whose
    run stopped before its first checkpoint, which no resume can continue: the job starts again,
    and what the stopped run wrote is kept, out of the new run's records. A rename that fails puts
    back those done before it: the folder is then as it was."""
    stops = set(stop_signals())  # held back until the renames are done (or undone)
    held = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        aside = time_folder(Path(run_dir) / ASIDE_DIR)
        while aside.exists():  # twice in one second
            aside = aside.with_name(aside.name + "_")
        aside.mkdir(parents=True)
        moved = []
        try:
            for name in names:
                os.rename(Path(run_dir) / name, aside / name)
                moved.append(name)
        except BaseException:  # a Ctrl-C too: the mask holds back only this thread's signals
            for name in reversed(moved):
                os.rename(aside / name, Path(run_dir) / name)
            aside.rmdir()
            with contextlib.suppress(OSError):  # set-aside/ itself, if this made it
                aside.parent.rmdir()
            raise
        SET_ASIDE[Path(run_dir)] = aside
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    return aside


class FolderGuard:
    """What a command's output folder was before Hydra made or wrote into it, so that a command
    refused before training can leave it as it was (:meth:`restore`).

    Hydra creates the output folder (and its ``main.log``) before sacpipe sees the command; the
    guard is taken by a Hydra callback (``on_run_start``, see :mod:`sacpipe.cli`) before that.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder).absolute()
        top = self.folder
        while not top.parent.exists() and top.parent != top:
            top = top.parent
        self.created = None if self.folder.exists() else top  # the topmost folder Hydra will create
        self.existed = {name: self._size(name) for name in (LOG_FILE, LOCK_FILE)}

    def _size(self, name: str) -> int | None:
        path = self.folder / name
        return path.stat().st_size if path.is_file() and not path.is_symlink() else None

    def restore(self) -> None:
        """Undo what this command left in the folder: a folder it created is removed (unless it
        now holds a run, or files it did not make); in a folder that existed, ``main.log`` is cut
        back to its length before, and a ``.lock`` it created is removed."""
        if self.created is not None:
            if self.created.is_dir() and not holds_run(self.folder) and self._only_ours(self.created):
                shutil.rmtree(self.created, ignore_errors=True)
            return
        for name, size in self.existed.items():
            path = self.folder / name
            if size is None:
                if path.is_file() and not path.is_symlink():
                    path.unlink(missing_ok=True)
            elif name == LOG_FILE and path.is_file() and not path.is_symlink() and path.stat().st_size > size:
                os.truncate(path, size)

    @staticmethod
    def _only_ours(folder: Path) -> bool:
        """Whether ``folder`` holds nothing but what a refused command writes."""
        for path in folder.rglob("*"):
            if path.is_dir() and not path.is_symlink():
                continue
            if path.name not in (LOG_FILE, LOCK_FILE, CONFIG_FILE) and HYDRA_DIR not in path.relative_to(folder).parts:
                return False
        return True
