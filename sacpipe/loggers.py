"""Metric logging through TorchRL's loggers, fanned out to the configured backends.

``csv`` writes ``<run_dir>/metrics/scalars/<name>.csv`` (``step,value`` rows), the record that
``sacpipe.plot`` and ``sacpipe.report`` read. ``wandb`` runs offline by default into
``<run_dir>/wandb/`` and never waits on a network; ``tensorboard`` writes ``<run_dir>/tensorboard``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from torchrl.record.loggers import Logger

from sacpipe.config import LoggerConfig

CSV_DIR = "metrics"


def _make_backend(name: str, cfg: LoggerConfig, run_dir: Path, run_name: str, hparams: dict) -> Logger:
    if name == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name=CSV_DIR, log_dir=str(run_dir))
    if name == "tensorboard":
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir))
    if name == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        os.environ.setdefault("WANDB_SILENT", "true")
        return WandbLogger(
            exp_name=run_name,
            offline=cfg.mode == "offline",
            save_dir=str(run_dir),
            project=cfg.project,
            group=cfg.group,
            mode=cfg.mode,
            config=hparams,
            log_env_packages=False,
        )
    raise ValueError(f"unknown logger backend {name!r}")


class RunLogger:
    """Writes scalar metrics to every backend of ``cfg.backends``.

    Args:
        cfg: the ``logger`` config node.
        run_dir: the run directory.
        run_name: the run's label (wandb run name).
        hparams: the resolved config, recorded by dashboards that take one.
    """

    def __init__(self, cfg: LoggerConfig, run_dir: Path, run_name: str, hparams: dict) -> None:
        self.backends = [_make_backend(b, cfg, run_dir, run_name, hparams) for b in cfg.backends]

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Record ``metrics`` (name -> number) at env step ``step``."""
        for backend in self.backends:
            backend.log_metrics(dict(metrics), step=step)

    def summarize(self, summary: Mapping[str, object]) -> None:
        """Put the run's ``summary.json`` into the dashboards that keep a run summary (wandb)."""
        for backend in self.backends:
            experiment = getattr(backend, "experiment", None)
            if hasattr(experiment, "summary") and hasattr(experiment, "finish"):  # a wandb run
                experiment.summary.update({f"summary/{key}": value for key, value in summary.items()})

    def close(self) -> None:
        for backend in self.backends:
            experiment = getattr(backend, "experiment", None)
            if hasattr(experiment, "finish"):  # wandb
                experiment.finish()
            elif hasattr(experiment, "close"):  # tensorboard's SummaryWriter
                experiment.close()
