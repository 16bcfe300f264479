"""sacpipe.loggers: what each backend writes where, and what reaches wandb (without starting wandb)."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest
import wandb
from omegaconf import OmegaConf

from sacpipe.loggers import RunLogger

HPARAMS = {"loss": {"gamma": 0.9}, "seed": 3}


def logger_cfg(backends: list[str], mode: str = "offline"):
    return OmegaConf.create(
        {"backends": backends, "every": 1, "project": "proj", "group": "grp", "mode": mode, "system_metrics": False}
    )


def test_csv_and_tensorboard_files(tmp_path: Path):
    run_dir = tmp_path / "run"
    logger = RunLogger(logger_cfg(["csv", "tensorboard"]), run_dir, "name", HPARAMS)
    for step in (0, 5):
        logger.log({"train/loss": 0.5 + step, "eval/return_mean": step / 4}, step=step)
    logger.close()
    assert sorted(p.name for p in run_dir.iterdir()) == ["metrics", "tensorboard"]
    scalars = run_dir / "metrics" / "scalars"
    assert (scalars / "train" / "loss.csv").read_text() == "0,0.5\n5,5.5\n"
    assert (scalars / "eval" / "return_mean.csv").read_text() == "0,0.0\n5,1.25\n"
    assert list((run_dir / "tensorboard").glob("events.out.tfevents.*"))


def test_unknown_backend_is_refused(tmp_path: Path):
    # TorchRL's get_logger would build an MLflow logger for this name.
    with pytest.raises(ValueError, match="unknown logger backend 'mlflow'"):
        RunLogger(logger_cfg(["mlflow"]), tmp_path, "name", HPARAMS)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("mode", ["offline", "online"])
def test_wandb_init_arguments(mode, tmp_path: Path, monkeypatch):
    # A copy of the environment, since WandbLogger sets WANDB_MODE itself for offline runs.
    monkeypatch.setattr(os, "environ", dict(os.environ))
    for name in ("WANDB_SILENT", "WANDB_MODE"):
        os.environ.pop(name, None)
    calls = []
    # No attributes: a logger that touched the run at construction (e.g. to record the installed
    # packages, log_env_packages=True) would fail here.
    monkeypatch.setattr(wandb, "init", lambda **kwargs: calls.append(kwargs) or SimpleNamespace())
    RunLogger(logger_cfg(["wandb"], mode), tmp_path / "run", "seed3", HPARAMS, run_id="abc123")
    assert calls == [
        {
            "name": "seed3",
            "dir": str(tmp_path / "run"),
            "id": "abc123",
            "project": "proj",
            "resume": "allow",
            "group": "grp",
            "mode": mode,
            "config": HPARAMS,
            "settings": {"x_disable_stats": True},  # its system monitor would write under ~/.cache
        }
    ]
    assert os.environ["WANDB_SILENT"] == "true"
    assert (os.environ.get("WANDB_MODE") == "dryrun") == (mode == "offline")


def test_wandb_online_without_a_login_is_refused_and_leaves_no_metrics_folder(tmp_path: Path, monkeypatch):
    from sacpipe.config import ConfigError

    def no_login(**kwargs):
        raise wandb.errors.UsageError("No API key configured. Use `wandb login` to log in.")

    monkeypatch.setattr(os, "environ", dict(os.environ))
    monkeypatch.setattr(wandb, "init", no_login)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with pytest.raises(ConfigError, match=r"logger.mode='online' is not allowed: offline, or online once wandb can"):
        RunLogger(logger_cfg(["csv", "wandb"], "online"), run_dir, "seed3", HPARAMS)
    assert not any(run_dir.iterdir())  # the csv backend's metrics/ made the folder look like a run's


def test_a_csv_write_cut_short_by_a_kill_is_neither_read_nor_kept(tmp_path: Path):
    from sacpipe.loggers import csv_texts, truncate_csv

    episode = tmp_path / "metrics" / "scalars" / "episode"
    episode.mkdir(parents=True)
    (episode / "return.csv").write_text("10,1.0\n20,2.0\n")
    (episode / ".return.partial.csv").write_text("10,1.0\n")  # written_whole's, before its rename
    assert csv_texts(tmp_path) == {"episode/return": "10,1.0\n20,2.0\n"}
    truncate_csv(tmp_path / "metrics" / "scalars", 10)
    assert sorted(p.name for p in episode.iterdir()) == ["return.csv"]
    assert (episode / "return.csv").read_text() == "10,1.0\n"
