"""Training speed by torch thread count, alone and beside other CPU-bound work.

    python benchmarks/threads_load.py                  # HalfCheetah, 1 and 2 threads, 0-2 busy processes
    python benchmarks/threads_load.py --steps 400 --busy 0,1

Each case trains the default HalfCheetah SAC for ``--steps`` env steps after a short random
prefill, in a fresh process, while ``busy`` other processes each spin one core (a Python loop, as
any CPU-bound neighbour would), and reports the training env steps/s from the run's summary. A
case that has not finished within ``--limit`` seconds is stopped and reported from its last
logged rate. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def spin() -> None:
    while True:
        pass


def rate_from_logs(run_dir: Path) -> float | None:
    rows = run_dir / "metrics" / "scalars" / "time" / "env_steps_per_s.csv"
    if not rows.exists():
        return None
    values = [float(line.split(",")[1]) for line in rows.read_text().splitlines() if line]
    return values[-1] if values else None


def case(threads: str, busy: int, steps: int, limit: float, env_extra: dict) -> tuple[float | None, bool]:
    workers = [mp.Process(target=spin, daemon=True) for _ in range(busy)]
    for worker in workers:
        worker.start()
    try:
        with tempfile.TemporaryDirectory(prefix="sacpipe-threads-") as tmp:
            run_dir = Path(tmp) / "run"
            prefill = 500
            args = [
                sys.executable, "-m", "sacpipe.main", "env=halfcheetah", f"total_steps={prefill + steps}",
                "prefill.episodes=1", f"prefill.steps={prefill}", "eval.every=1000000", "eval.episodes=1",
                "checkpoint.every=1000000", "logger.every=100", "progress=false", f"threads={threads}",
                f"hydra.run.dir={run_dir}",
            ]  # fmt: skip
            env = dict(os.environ, **env_extra)
            proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                proc.wait(timeout=limit)
                summary = json.loads((run_dir / "summary.json").read_text())
                return summary["env_steps_per_s"], True
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                return rate_from_logs(run_dir), False
    finally:
        for worker in workers:
            worker.terminate()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--busy", default="0,1,2", help="comma-separated numbers of busy neighbours")
    parser.add_argument("--steps", type=int, default=600, help="training env steps per case")
    parser.add_argument("--limit", type=float, default=90.0, help="seconds before a case is stopped")
    parser.add_argument("--passive", action="store_true", help="also 2 threads with OMP_WAIT_POLICY=PASSIVE")
    args = parser.parse_args()
    variants = [(t, {}) for t in args.threads.split(",")]
    if args.passive:
        variants.append(("2", {"OMP_WAIT_POLICY": "PASSIVE"}))
    print(f"{time.strftime('%Y-%m-%d %H:%M')}  HalfCheetah-v5, default SAC, {args.steps} training env steps per case")
    print("| threads | busy neighbours | env steps/s |")
    print("|---|---|---|")
    for busy in (int(b) for b in args.busy.split(",")):
        for threads, extra in variants:
            rate, finished = case(threads, busy, args.steps, args.limit, extra)
            label = threads + (" (OMP_WAIT_POLICY=PASSIVE)" if extra else "")
            stopped = "" if finished else f" (stopped after {args.limit:.0f} s)"
            shown = "-" if rate is None else f"{rate:.1f}{stopped}"
            print(f"| {label} | {busy} | {shown} |", flush=True)


if __name__ == "__main__":
    main()
