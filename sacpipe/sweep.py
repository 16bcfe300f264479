"""A sweep's stop and its guard of job folders: a parallel sweep's stop file and the signals of its
process and workers, the Hydra callback that keeps a refused command's output folder as it was, the
notes a sweep's jobs leave for its closing lines, and how a stopped sweep goes on."""

from __future__ import annotations

import functools
import os
import shlex
import signal
import sys
import threading
import uuid
from contextlib import suppress
from pathlib import Path
from typing import Any, ClassVar, NoReturn

from hydra.experimental.callback import Callback

from sacpipe.messages import say
from sacpipe.signals import SWEEP_STOP_ENV, exit_with, fail, stop_signals


class SweepRefused(ValueError):
    """A sweep refused whole before its first job ran (:func:`sacpipe.sweep_plan.plan_sweep`): the
    one line names the job and what is wrong; :func:`sacpipe.cli.hydra_cli` tells it, status 2."""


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
        try:  # the sweep's folder is made as its first job launches: a refused sweep leaves none
            self.stop_file.parent.mkdir(parents=True, exist_ok=True)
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


def parallel_jobs(hydra_cfg: Any) -> int:
    """How many jobs the launcher runs at once: 1 unless it is joblib's, whose count of the cores
    (``n_jobs=-1``: all of them) is that of the cores this process may use (its CPU affinity)."""
    launcher = hydra_cfg.launcher
    if "n_jobs" not in launcher:
        return 1
    from joblib import effective_n_jobs

    return max(1, effective_n_jobs(launcher.n_jobs))


def sweep_again(sweep_dir: str | Path) -> str:
    """How a sweep goes on: its jobs that hold a run continue it, the finished ones are skipped."""
    return "run the sweep's command again with " + shlex.quote(f"hydra.sweep.dir={sweep_dir}")


def sweep_stopped_line() -> NoReturn:
    """End a parallel sweep that a stop ended: its jobs that the stop ended, then one line, 130."""
    SweepStop.end()
    again = sweep_again(RunFolderGuard.sweep)
    RunFolderGuard.list_noted_jobs("as the sweep stopped")
    fail(f"the sweep stopped; to go on, {again}", code=130)


class RunFolderGuard(Callback):
    """Hydra callback (``hydra.callbacks`` in conf/config.yaml): notes what the run's output
    folder was before Hydra creates it or writes ``main.log`` into it, so that a command refused
    before training leaves nothing behind (:class:`sacpipe.rundir.FolderGuard`)."""

    guard = None  # the FolderGuard of this process's run (single-run mode only)
    finished: ClassVar[dict[str, int]] = {}  # the sweep's jobs that ended well, by how (read with its notes)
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
        sweep_dir = config.hydra.sweep.dir
        if config.hydra.sweeper.get("dry_run"):  # it has listed its jobs, and run none
            RunFolderGuard.sweep = None
            return
        if RunFolderGuard.list_noted_jobs("sweep done"):
            exit_with(1)
        done = ", ".join(f"{count} {kind}" for kind, count in RunFolderGuard.finished.items()) or "no job ran"
        say(
            f"sacpipe: sweep done, {done}: python -m sacpipe.report {shlex.quote(str(sweep_dir))} compares its settings"
        )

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
        kinds = [line.split("\t")[0] for line in lines]
        RunFolderGuard.finished = {kind: kinds.count(kind) for kind in FINISHED if kind in kinds}
        lines = [line for line in lines if line.split("\t")[0] not in FINISHED]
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


JOBS_ENV = "SACPIPE_SWEEP_NOTES"  # the file where a sweep's jobs note how they ended
FINISHED = ("completed", "already completed")  # the notes of jobs that ended well, counted in the closing line


def note_job(kind: str, run_dir: Path, reason: str) -> None:
    """Note how a sweep job ended for the sweep's closing lines (one appended line): ``refused``,
    ``failed``, ``interrupted`` or ``not started``, each listed, or one of :data:`FINISHED`, counted."""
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


def basic_sweeper(target: str) -> bool:
    """Whether the sweeper is Hydra's basic one or a subclass (sacpipe's own), which launches each
    batch of jobs once: a stopped job then returns, where another sweeper would launch it again."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.utils import get_class

    return issubclass(get_class(target), BasicSweeper)
