"""The Ray path (``hydra/launcher=ray_cluster``), rehearsed on this machine: a sweep of 2 settings
x 1 seed on a Ray instance that the launcher starts, and on a standing head node that
``ray start --head`` started with its authentication token (Ray 2.61 refuses to start without one).

hydra-ray-launcher lives in its own environment (``bash benchmarks/ray_env.sh`` builds
``.venv-ray``; ``SACPIPE_RAY_VENV`` names another): these tests run sacpipe with that
environment's Python and are skipped where it does not exist.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from sacpipe.loggers import csv_texts
from sacpipe.trainer import RunLock

from ..conftest import ROOT, TINY, train_inprocess

VENV = Path(os.environ.get("SACPIPE_RAY_VENV", ROOT / ".venv-ray"))
PYTHON, RAY = VENV / "bin" / "python", VENV / "bin" / "ray"

pytestmark = [
    pytest.mark.cluster,
    pytest.mark.skipif(not RAY.exists(), reason=f"no Ray environment at {VENV} (bash benchmarks/ray_env.sh)"),
]

SETTINGS = "alpha=fixed,auto"
OVERRIDES = ["env=inverted_pendulum", *TINY, "total_steps=1000", "checkpoint.every=50", "eval.every=500"]


def ray_env(tmp_path: Path) -> dict[str, str]:
    """The environment of every Ray command here: its own HOME, so that the token that
    ``ray get-auth-token --generate`` writes (``~/.ray/auth_token``) stays in the test's folder."""
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    return dict(os.environ, HOME=str(home), MUJOCO_GL="egl", RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1")


def sweep_command(sweep: Path, *extra: str) -> list[str]:
    return [
        str(PYTHON),
        "-m",
        "sacpipe.main",
        "--multirun",
        "hydra/launcher=ray_cluster",
        "hydra.launcher.ray.remote.num_cpus=1",  # both jobs at once on 2 cores
        "+hydra.launcher.ray.init.include_dashboard=false",  # one process less (Ray gives its node 30 s to start)
        SETTINGS,
        *OVERRIDES,
        "seed=0",
        f"hydra.sweep.dir={sweep}",
        *extra,
    ]


def training_process(job: Path) -> int | None:
    """The pid of the process training in ``job`` now (its run lock's), once it has a checkpoint."""
    lock = RunLock(job).path  # the lock file holds the pid of the process that trains in the folder
    if not lock.exists() or not list((job / "checkpoints").glob("checkpoint-*")):
        return None
    text = lock.read_text().strip()
    return int(text) if text.isdigit() else None


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def run_sweep(cmd: list[str], sweep: Path, env: dict[str, str], *, kill_one: bool = False, timeout: float = 900):
    """Run the sweep; note the command line of each job's training process as it runs, and with
    ``kill_one`` SIGKILL the first job's process once it has written a checkpoint.

    Returns ``(the sweep's output, {job folder: [command lines seen]}, the killed job or None)``."""
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: dict[Path, list[str]] = {}
    killed = None
    deadline = time.time() + timeout
    try:
        while proc.poll() is None and time.time() < deadline:
            for job in sweep.glob("*/seed0"):
                pid = training_process(job)
                if pid is None or pid == os.getpid():
                    continue
                line = command_line(pid)
                if line and line not in seen.setdefault(job, []):
                    seen[job].append(line)
                if kill_one and killed is None and line.startswith("ray::"):
                    os.kill(pid, signal.SIGKILL)  # the worker dies mid-run, as on a lost node
                    killed = job
            time.sleep(0.2)
        output, _ = proc.communicate(timeout=max(1.0, deadline - time.time()))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return output, seen, killed


def check_completed_in_workers(sweep: Path, output: str, seen: dict[Path, list[str]]) -> dict[Path, dict]:
    jobs = sorted(sweep.glob("*/seed0"))
    assert len(jobs) == 2, output[-3000:]
    summaries = {job: json.loads((job / "summary.json").read_text()) for job in jobs}
    for job, summary in summaries.items():
        assert summary["status"] == "completed" and summary["env_steps"] == 1000, (summary, output[-3000:])
        # Ray names a worker process after the task it runs: hydra-ray-launcher's _run_job.
        assert seen.get(job) and all(line.startswith("ray::") for line in seen[job]), seen
    return summaries


def test_ray_sweep_on_the_launchers_own_instance_survives_a_killed_worker(tmp_path: Path):
    sweep = tmp_path / "sweep"
    start = time.perf_counter()
    output, seen, killed = run_sweep(
        sweep_command(sweep, "hydra.launcher.ray.remote.max_retries=1"), sweep, ray_env(tmp_path), kill_one=True
    )
    elapsed = time.perf_counter() - start
    summaries = check_completed_in_workers(sweep, output, seen)
    assert killed is not None, "no job was caught running"
    # Ray retried the killed task (max_retries) and the retried job resumed from its checkpoint:
    # its rows equal an uninterrupted run's (those logged after the checkpoint were dropped).
    assert summaries[killed]["resumes"] == 1, summaries[killed]
    assert "resuming" in output and str(killed) in output, output[-3000:]
    setting = [o for o in killed.parent.name.split(",") if o.startswith("alpha=")]
    straight = tmp_path / "straight"
    train_inprocess(straight, [*OVERRIDES, *setting])
    assert csv_texts(killed) == csv_texts(straight)
    print(f"Ray, launcher-started instance, one worker killed: {elapsed:.0f} s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ray_sweep_on_a_standing_head_node_with_its_token(tmp_path: Path):
    env = ray_env(tmp_path)
    token = subprocess.run([str(RAY), "get-auth-token", "--generate"], env=env, capture_output=True, text=True)
    assert token.returncode == 0 and (tmp_path / "home" / ".ray" / "auth_token").exists(), token.stderr[-2000:]
    port = free_port()
    temp_dir = Path(f"/tmp/ray-{os.getpid()}")  # short: Ray's socket paths must fit in 107 bytes
    head = subprocess.Popen(
        [
            *(str(RAY), "start", "--head", f"--port={port}", "--num-cpus=2", f"--temp-dir={temp_dir}"),
            *("--include-dashboard=false", "--disable-usage-stats", "--block"),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        status = None
        for _ in range(60):  # the head is up once `ray status` answers
            status = subprocess.run(
                [str(RAY), "status", f"--address=127.0.0.1:{port}"], env=env, capture_output=True, text=True
            )
            if status.returncode == 0 or head.poll() is not None:
                break
            time.sleep(2)
        assert status is not None and status.returncode == 0, (status and status.stderr[-2000:], head.poll())
        sweep = tmp_path / "sweep"
        start = time.perf_counter()
        address = f"hydra.launcher.ray.init.address=127.0.0.1:{port}"
        output, seen, _ = run_sweep(sweep_command(sweep, address), sweep, env)
        elapsed = time.perf_counter() - start
        check_completed_in_workers(sweep, output, seen)
        assert f"127.0.0.1:{port}" in output  # it joined the standing cluster, not an instance of its own
        print(f"Ray, standing head node with token: {elapsed:.0f} s")
    finally:
        head.send_signal(signal.SIGTERM)  # --block: the head stops its processes when it exits
        try:
            head.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.communicate()
        shutil.rmtree(temp_dir, ignore_errors=True)
