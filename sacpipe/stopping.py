"""How a run stops: TorchRL's ``StopOnSignal`` kept in place while the run winds down (:class:`RunStop`),
and the one line of a run file that could not be written (:class:`RunWriteError`)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any

from torchrl.checkpoint import StopOnSignal

from sacpipe.signals import stop_signals
from sacpipe.sweep import sweep_stopped


class RunStop(StopOnSignal):
    """TorchRL's ``StopOnSignal`` (a first signal asks for a stop with a checkpoint, a second
    raises ``KeyboardInterrupt``), kept in place while the run winds down: later signals of a
    storm are noted and ignored until :meth:`restore`, instead of killing the process (the
    previous handler, often the default) while it writes its summary."""

    @classmethod
    def for_run(cls) -> tuple[RunStop, Any]:
        """A run's: the stop signals, and SIGUSR2 where submitit's handler has it (its preemption and
        timeout signal: the run stops as for the others, then calls that handler, returned here)."""
        usr2 = signal.getsignal(signal.SIGUSR2)
        usr2 = usr2 if callable(usr2) else None
        return cls(stop_signals() + ((signal.SIGUSR2,) if usr2 is not None else ())), usr2

    def __init__(self, signals) -> None:
        super().__init__(signals)
        self._kept: dict[int, Any] = {}
        self._interrupted = False

    @property
    def requested(self) -> bool:
        """Whether a stop signal has come, or the parallel sweep this run is a job of has stopped
        (:func:`sacpipe.sweep.sweep_stopped`)."""
        return self.signal_name is not None or sweep_stopped()

    def __call__(self, signal_number: int, frame: Any) -> None:
        if self._interrupted:  # a third signal or more: the run is already stopping at once
            return
        if signal_number == signal.SIGHUP and self.signal_name is not None:
            return  # a hangup behind another stop (systemd: SIGTERM, then SIGHUP) asks for no more haste
        if self.signal_name is not None:
            self._interrupted = True
        super().__call__(signal_number, frame)

    def __exit__(self, *exc) -> None:
        self._kept = dict(self._previous_handlers)
        self._previous_handlers.clear()  # handlers stay until wind_down()/restore()

    def wind_down(self) -> None:
        """Ignore the handled signals while the run writes its summary and closes."""
        if threading.current_thread() is threading.main_thread():
            for signal_number in self._kept:
                signal.signal(signal_number, lambda *_: None)

    def restore(self) -> None:
        """Put back the handlers that were there before the run."""
        if threading.current_thread() is threading.main_thread():
            for signal_number, handler in self._kept.items():
                signal.signal(signal_number, signal.SIG_DFL if handler is None else handler)
        self._kept.clear()


class RunWriteError(OSError):
    """A run file (metrics, event files, a video, the summary) could not be written: a full disk,
    a quota, a folder made read-only. The run stops; its last complete checkpoint is intact."""

    def __str__(self) -> str:
        return self.strerror or super().__str__()


def diverged(what: str, env_step: int, updates: int, latest: Path | None) -> str:
    """One line for a divergence: what became NaN or infinite, where, and the checkpoint kept."""
    kept = f"the last good checkpoint, {latest}, is kept" if latest else "no checkpoint had been written yet"
    return f"training diverged: {what} at env step {env_step} (update {updates + 1}); the run stopped and {kept}"


def write_failure(err: OSError, run_dir: Path, checkpoint: Path | None) -> RunWriteError:
    """One line for a failed write: what could not be written, why, and how to go on."""
    what = f"{err.filename}" if err.filename else f"the run's files in {run_dir}"
    reason = err.strerror or str(err).splitlines()[0] or type(err).__name__
    kept = (
        f"the last checkpoint {checkpoint} is intact (resume={run_dir} once there is space)"
        if checkpoint
        else "no checkpoint had been written yet"
    )
    return RunWriteError(err.errno, f"cannot write {what}: {reason}; {kept}")
