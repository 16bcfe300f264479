"""SIGTERM latency in every phase of a run: how long a stopped run takes to exit.

    python benchmarks/signal_latency.py [--phases prefill,collection,...] [--out /tmp/signal_latency]
                                        [--root DIR] [--limit 120]

For each phase one ``python -m sacpipe.main`` run of HalfCheetah-v5 (one thread) is made long in
that phase by its config (a 40k-step prefill, a 100k-frame batch, a 5000-update batch, a
30-episode evaluation, a 10k-transition checkpoint). A hook in the child writes a marker when the
phase begins; SIGTERM is sent 1 s later (during a checkpoint write the child sends it to itself at
the start of the write) and the time until the process has exited is printed, with its exit
status, the summary's status and whether a checkpoint to resume from exists. ``--root`` runs
another checkout of sacpipe (e.g. an older commit) the same way; a run still going ``--limit``
seconds after the signal is killed and reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMMON = ["env=halfcheetah", "threads=1", "progress=false", "device=cpu", "buffer.size=200000", "logger.every=1000"]
PHASES = {
    # phase: (config, the function whose first call marks the phase)
    "prefill": (["prefill.episodes=40", "total_steps=100000"], "data.transitions"),
    "collection": (
        ["prefill.episodes=1", "collector.frames_per_batch=100000", "total_steps=200000"],
        "trainer.transitions",
    ),
    "collection-torchrl": (
        ["prefill.episodes=1", "collector.kind=torchrl", "collector.frames_per_batch=100000", "total_steps=200000"],
        "trainer.transitions",
    ),
    "updates": (["prefill.episodes=1", "collector.frames_per_batch=5000", "total_steps=100000"], "trainer.update"),
    "evaluation": (["prefill.episodes=1", "eval.every=1100", "eval.episodes=30", "total_steps=100000"], "trainer.eval"),
    "between steps": (["prefill.episodes=1", "total_steps=100000"], "trainer.update"),
    "checkpoint write": (["prefill.episodes=10", "checkpoint.every=10100", "total_steps=100000"], "checkpoint.save"),
}

# Runs sacpipe.main with a hook that marks the phase's start (written to the marker file as a time).
CHILD = r"""
import os, signal, sys, time
marker, hook = sys.argv[1], sys.argv[2]
sys.argv = ["sacpipe.main", *sys.argv[3:]]
import sacpipe.data, sacpipe.evaluation, sacpipe.trainer, sacpipe.checkpoint

def mark(self_signal=False):
    if not os.path.exists(marker):
        with open(marker, "w") as f:
            f.write(repr(time.time()))
        if self_signal:
            os.kill(os.getpid(), signal.SIGTERM)

def wrap(owner, name, self_signal=False):
    original = getattr(owner, name)
    def hooked(*args, **kwargs):
        mark(self_signal)
        return original(*args, **kwargs)
    setattr(owner, name, hooked)

if hook == "data.transitions":
    wrap(sacpipe.data, "transitions")
elif hook == "trainer.transitions":
    wrap(sacpipe.trainer, "transitions")
elif hook == "trainer.update":
    wrap(sacpipe.trainer.Trainer, "update")
elif hook == "trainer.eval":
    wrap(sacpipe.evaluation, "evaluate_policy")
elif hook == "checkpoint.save":
    wrap(sacpipe.checkpoint.RunCheckpoints, "save", self_signal=True)
import runpy
runpy.run_module("sacpipe.main", run_name="__main__", alter_sys=True)  # as python -m sacpipe.main (Hydra's conf/)
"""


def measure(phase: str, root: Path, out: Path, limit: float) -> dict:
    overrides, hook = PHASES[phase]
    run_dir = out / phase.replace(" ", "_")
    shutil.rmtree(run_dir, ignore_errors=True)
    marker = out / f"{run_dir.name}.marker"
    marker.unlink(missing_ok=True)
    args = [*COMMON, *overrides, f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(marker), hook, *args],
        cwd=root,
        env=dict(os.environ, PYTHONPATH=str(root)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    while not marker.exists() and proc.poll() is None:
        time.sleep(0.05)
    if hook != "checkpoint.save":
        time.sleep(1.0)
        sent = time.time()
        proc.send_signal(signal.SIGTERM)
    else:
        while proc.poll() is None and not marker.read_text():
            time.sleep(0.01)
        sent = float(marker.read_text())
    try:
        _, err = proc.communicate(timeout=limit)
        latency = f"{time.time() - sent:.2f}"
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        latency = f"> {limit:.0f} (killed)"
    summary_file = run_dir / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
    checkpoints = sorted(p.name for p in (run_dir / "checkpoints").glob("checkpoint-*") if p.name[11:].isdigit())
    return {
        "phase": phase,
        "latency_s": latency,
        "exit": proc.returncode,
        "status": summary.get("status", "-"),
        "env_steps": summary.get("env_steps", "-"),
        "checkpoint": checkpoints[-1] if checkpoints else "none",
        "stderr": err.strip().splitlines()[-1] if err.strip() else "",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--phases", default=",".join(PHASES), help="comma-separated, from: " + ", ".join(PHASES))
    parser.add_argument("--out", type=Path, default=Path("/tmp/signal_latency"))
    parser.add_argument("--root", type=Path, default=ROOT, help="the sacpipe checkout to run")
    parser.add_argument("--limit", type=float, default=120.0, help="seconds after the signal before a kill -9")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [measure(phase, args.root.resolve(), args.out, args.limit) for phase in args.phases.split(",")]
    print(f"sacpipe at {args.root.resolve()}")
    print("| phase | SIGTERM to exit (s) | exit status | summary | env steps | newest checkpoint |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['phase']} | {row['latency_s']} | {row['exit']} | {row['status']} | {row['env_steps']} "
            f"| {row['checkpoint']} |"
        )
    for row in rows:
        if row["stderr"]:
            print(f"{row['phase']}: {row['stderr']}")


if __name__ == "__main__":
    main()
