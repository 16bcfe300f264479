"""The SLURM path, rehearsed on submitit's local executor (``hydra/launcher=submitit_local``).

submitit's local controller sends the job SIGUSR2 ``signal_delay_s`` (30 s, fixed for the local
executor) before ``timeout_min`` runs out, as SLURM does before a time limit or a preemption. The
run checkpoints and hands over to submitit's handler, which requeues the job (exit code 144 for
the local controller, ``scontrol requeue`` on SLURM); the requeued job finds its run folder and
resumes from the checkpoint. Nothing may be lost: the job's metrics must equal those of a run that
was never stopped.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sacpipe.loggers import csv_texts

from ..conftest import ROOT, TINY, run_module, train_cli, train_inprocess

SIGNAL_DELAY_S = 30  # the local executor signals 30 s before the limit (not configurable through Hydra)
MIN_WINDOW_S = 20  # training time the job's first attempt must have before its signal
# submitit's local controller starts a job at most 6 times (its own safety cap, whatever
# max_num_timeout says): the budget must fit into a few windows.
OVERRIDES = ["env=inverted_pendulum", *TINY, "eval.every=500", "checkpoint.every=250", "logger.every=100"]

pytestmark = pytest.mark.cluster


def startup_and_speed(tmp_path: Path) -> tuple[float, float]:
    """A new interpreter's seconds before training starts, and env steps/s, on this machine now."""
    start = time.perf_counter()
    summary = train_cli(tmp_path / "probe", [*OVERRIDES, "total_steps=300"])
    return time.perf_counter() - start - summary["wall_time_s"], summary["env_steps"] / summary["wall_time_s"]


def test_submitit_job_is_signalled_requeued_and_loses_nothing(tmp_path: Path):
    # The time limit and the budget from this machine's speed now: the shortest whole-minute
    # limit that leaves the job's first attempt MIN_WINDOW_S of training before its signal (one
    # minute on an idle machine), and 30% more training than that window holds, so that the job
    # is signalled once or twice and then completes.
    startup, speed = startup_and_speed(tmp_path)
    timeout_min = math.ceil((SIGNAL_DELAY_S + MIN_WINDOW_S + startup) / 60)
    window = 60 * timeout_min - SIGNAL_DELAY_S - startup
    total = 100 * math.ceil(1.3 * window * speed / 100)
    overrides = [*OVERRIDES, f"total_steps={total}"]
    print(f"start-up {startup:.0f} s, {speed:.0f} env steps/s: timeout_min={timeout_min}, total_steps={total}")
    sweep = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-m",
        "sacpipe.main",
        "--multirun",
        "hydra/launcher=submitit_local",
        f"hydra.launcher.timeout_min={timeout_min}",
        "+hydra.launcher.max_num_timeout=5",  # requeues allowed before the job is given up
        *overrides,
        "seed=0",
        f"hydra.sweep.dir={sweep}",
    ]
    env = dict(os.environ, HYDRA_FULL_ERROR="1", MUJOCO_GL="egl")
    job = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=6 * 60 * timeout_min + 120)
    assert job.returncode == 0, job.stderr[-4000:]
    straight = tmp_path / "straight"  # the uninterrupted run (after the job: its speed was measured alone)
    train_inprocess(straight, overrides)

    (run_dir,) = sweep.glob("*/seed0")
    summary = json.loads((run_dir / "summary.json").read_text())
    logs = "".join(p.read_text() for p in sweep.glob(".submitit/*/*_log.*"))
    assert "Caught signal SIGUSR2" in logs and "Requeued job" in logs, logs[-3000:]
    assert summary["status"] == "completed" and summary["env_steps"] == total, summary
    assert summary["resumes"] >= 1, f"the job was never resumed: {summary}"
    assert f"resuming {run_dir} from checkpoint-" in logs
    # Every row the job logged (losses, episodes, evaluations; not the wall-clock throughput)
    # equals the uninterrupted run's: none lost or repeated at a requeue.
    assert csv_texts(run_dir) == csv_texts(straight)

    report = run_module("sacpipe.report", [str(sweep)], timeout=120)
    assert report.returncode == 0, report.stderr[-3000:]
    text = (sweep / "report.md").read_text()
    assert "completed" in text and "1/1" in text, text
