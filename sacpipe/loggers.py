"""Metric logging through TorchRL's loggers (made by its ``get_logger``), fanned out to the configured backends.

``csv`` writes ``<run_dir>/metrics/scalars/<name>.csv`` (``step,value`` rows), the record that
``sacpipe.plot`` and ``sacpipe.report`` read. ``wandb`` runs offline by default into
``<run_dir>/wandb/`` and never waits on a network; ``tensorboard`` writes ``<run_dir>/tensorboard``.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from torch import Tensor
from torchrl.record.loggers import CSVLogger, Logger, get_logger

from sacpipe.config import LOGGER_BACKENDS, ConfigError, LoggerConfig
from sacpipe.messages import first_line
from sacpipe.rundir import CSV_DIR, TENSORBOARD_DIR, WANDB_DIR, written_whole

log = logging.getLogger(__name__)  # Hydra's job_logging sends it to the terminal and the run's log


def truncate_csv(directory: Path, step: int) -> None:
    """Drop the rows logged after env step ``step`` (and any half-written last line) from every
    ``step,value`` CSV under ``directory``: a resumed run logs those steps again."""
    for path in directory.rglob("*.csv"):
        if path.name.startswith("."):  # a write that a kill -9 cut short (rundir.written_whole)
            path.unlink(missing_ok=True)
            continue
        kept = []
        for line in path.read_text().split("\n")[:-1]:  # the last piece is "" or a half-written line
            head, sep, _ = line.partition(",")
            if sep and head.lstrip("-").isdigit() and int(head) <= step:
                kept.append(line + "\n")
        with written_whole(path) as partial:
            partial.write_text("".join(kept))


def csv_texts(run_dir: Path, skip: tuple[str, ...] = ("time",)) -> dict[str, str]:
    """Each CSV metric file's text by metric name (``episode/return``), but the groups in
    ``skip`` (wall-clock throughput differs run to run): for comparing two runs row for row."""
    scalars = Path(run_dir) / CSV_DIR / "scalars"
    texts = {}
    for path in sorted(scalars.rglob("[!.]*.csv")):
        name = path.relative_to(scalars).with_suffix("").as_posix()
        if name.split("/")[0] not in skip:
            texts[name] = path.read_text()
    return texts


def _make_backend(
    name: str, cfg: LoggerConfig, run_dir: Path, run_name: str, hparams: dict, run_id: str | None
) -> Logger:
    """One backend through TorchRL's ``get_logger``, its files under ``run_dir``.

    ``get_logger(type, log_dir, exp_name)``: for ``csv`` and ``tensorboard`` the experiment name is
    the folder under the run (``metrics/``, ``tensorboard/``); for ``wandb`` it is the run's name,
    and wandb makes its own ``wandb/`` folder there. (``get_logger`` gives the CSV logger
    ``video_format="mp4"``: unused, since :meth:`RunLogger.log_video` skips the CSV record.)
    """
    if name not in LOGGER_BACKENDS:  # get_logger also builds mlflow and trackio loggers
        raise ValueError(f"unknown logger backend {name!r}")
    if name == "wandb":
        os.environ.setdefault("WANDB_SILENT", "true")
        wandb_kwargs = {
            "offline": cfg.mode == "offline",
            "project": cfg.project,
            "group": cfg.group,
            "mode": cfg.mode,
            "config": hparams,
            "id": run_id,  # a resumed run continues the same wandb run
            "log_env_packages": False,
            # wandb's system monitor writes its own debug log under the user's ~/.cache, outside the run
            # (logger.system_metrics=true: its CPU and memory charts, and that log)
            "settings": {"x_disable_stats": not cfg.system_metrics},
        }
        from wandb.errors import UsageError

        try:
            with wandb_logs_in(Path(run_dir) / WANDB_DIR):
                return get_logger("wandb", str(run_dir), run_name, wandb_kwargs=wandb_kwargs)
        except UsageError as err:  # online without a login: "No API key configured"
            if cfg.mode != "online":  # validation checks the settings wandb refuses offline
                raise
            raise ConfigError(
                "logger.mode", cfg.mode, f"offline, or online once wandb can log in (wandb: {first_line(err)})"
            ) from None
    return get_logger(name, str(run_dir), CSV_DIR if name == "csv" else TENSORBOARD_DIR)


@contextmanager
def wandb_logs_in(wandb_dir: Path) -> Iterator[None]:
    """wandb's service (started by the first ``wandb.init`` of a process) writes its debug logs
    (``core-debug-*.log``, ``symon-debug-*.log``) under ``$XDG_CACHE_HOME/wandb/logs``, by default in
    the user's home: while it starts, that is the run's ``wandb/`` folder, so that a run writes
    nothing outside it. The variable is this process's own again afterwards."""
    before = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(wandb_dir.resolve())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = before


class RunLogger:
    """Writes scalar metrics to every backend of ``cfg.backends``.

    Args:
        cfg: the ``logger`` config node.
        run_dir: the run directory.
        run_name: the run's label (wandb run name).
        hparams: the resolved config, recorded by dashboards that take one.
        run_id: the wandb run id (kept in the checkpoints, so that a resume continues the run).
        resume_step: for a resumed run, the checkpoint's env step: CSV rows after it are dropped,
            since the run logs those steps again (TensorBoard event files are appended to as they are).
    """

    def __init__(
        self,
        cfg: LoggerConfig,
        run_dir: Path,
        run_name: str,
        hparams: dict,
        *,
        run_id: str | None = None,
        resume_step: int | None = None,
    ) -> None:
        scalars = Path(run_dir) / CSV_DIR / "scalars"
        if resume_step is not None and scalars.is_dir():
            truncate_csv(scalars, resume_step)
        new = [Path(run_dir) / name for name in (CSV_DIR, TENSORBOARD_DIR, WANDB_DIR)]
        new = [path for path in new if not path.exists()]
        try:
            self.backends = [_make_backend(b, cfg, run_dir, run_name, hparams, run_id) for b in cfg.backends]
        except BaseException:  # a backend that fails (wandb online without a login) after another made its
            for path in new:  # folders: left there, metrics/ alone made the folder look like a run's
                if path.is_dir() and not any(p.is_file() or p.is_symlink() for p in path.rglob("*")):
                    shutil.rmtree(path, ignore_errors=True)
            raise

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Record ``metrics`` (name -> number) at env step ``step``."""
        for backend in self.backends:
            backend.log_metrics(dict(metrics), step=step)

    def log_video(self, name: str, frames: Tensor, step: int, fps: int) -> None:
        """Show a video (T×3×H×W uint8 frames) at env step ``step`` in the dashboards (wandb,
        TensorBoard) through TorchRL's ``log_video``. The CSV record has none: the run keeps its
        videos as files (``RUN/videos/``)."""
        for backend in self.backends:
            if not isinstance(backend, CSVLogger):
                backend.log_video(name, frames.unsqueeze(0), step=step, fps=fps)  # TorchRL's (N, T, C, H, W)

    def summarize(self, summary: Mapping[str, object]) -> None:
        """Put the run's ``summary.json`` into the dashboards that keep a run summary (wandb)."""
        for backend in self.backends:
            experiment = getattr(backend, "experiment", None)
            if hasattr(experiment, "summary") and hasattr(experiment, "finish"):  # a wandb run
                experiment.summary.update({f"summary/{key}": value for key, value in summary.items()})

    def close(self) -> None:
        """Close every backend, even when one fails (a full disk); then raise the first failure.
        An offline wandb run then says where it is and the command that uploads it (with
        WANDB_SILENT, which sacpipe sets, wandb's own hint is not printed)."""
        first: OSError | None = None
        for backend in self.backends:
            experiment = getattr(backend, "experiment", None)
            try:
                if hasattr(experiment, "finish"):  # wandb
                    # RUN/wandb, not this process's offline-run-* folder: a resume adds another there,
                    # and `wandb sync` on the wandb folder uploads them all, in order, as one run.
                    wandb_dir = Path(experiment.sync_dir).parent if getattr(experiment, "offline", False) else None
                    experiment.finish()
                    if wandb_dir is not None:
                        log.info(f"wandb: offline run in {wandb_dir}; upload it with: wandb sync {wandb_dir}")
                elif hasattr(experiment, "close"):  # tensorboard's SummaryWriter
                    experiment.close()
                elif isinstance(backend, CSVLogger):  # its open files, closed here, not in __del__
                    files, experiment.files = experiment.files, {}
                    for file in files.values():
                        try:
                            file.close()
                        except OSError as err:
                            first = first or err
            except OSError as err:
                first = first or err
        self.backends = []
        if first is not None:
            raise first
