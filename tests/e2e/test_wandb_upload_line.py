"""A run that logs to wandb offline ends by saying where its offline record is and the one
command that uploads it; the installed wandb's ``sync`` finds the run there (``--dry-run``: no
network is needed to check that)."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
from pathlib import Path

from omegaconf import OmegaConf

from sacpipe.loggers import RunLogger


def test_an_offline_wandb_run_ends_with_the_command_that_uploads_it(tmp_path: Path, caplog, monkeypatch):
    monkeypatch.setattr(os, "environ", dict(os.environ))  # WandbLogger sets WANDB_MODE for offline runs
    run_dir = tmp_path / "run"
    cfg = OmegaConf.create(
        {"backends": ["wandb"], "every": 1, "project": "p", "group": "g", "mode": "offline", "system_metrics": False}
    )
    logger = RunLogger(cfg, run_dir, "seed0", {"seed": 0})
    logger.log({"eval/return_mean": 1.0}, step=10)
    with caplog.at_level(logging.INFO, logger="sacpipe"):
        logger.close()
    (line,) = [r.getMessage() for r in caplog.records if r.name.startswith("sacpipe")]
    wandb_dir = run_dir / "wandb"
    assert line == f"wandb: offline run in {wandb_dir}; upload it with: wandb sync {wandb_dir}"
    # What that command would upload: this run (the same for the command written above).
    env = dict(os.environ, WANDB_SILENT="false")
    dry = subprocess.run(
        [sys.executable, "-m", "wandb", "sync", "--dry-run", str(wandb_dir)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    listed = dry.stdout + dry.stderr
    assert dry.returncode == 0 and "Would sync 1 run(s)" in listed, listed
    assert re.search(r"run-\w+\.wandb", listed) and len(list(wandb_dir.glob("offline-run-*/run-*.wandb"))) == 1
