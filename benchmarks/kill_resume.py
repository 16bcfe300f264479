"""Kill a training run at random moments, resume it each time, and check that nothing was lost.

    python benchmarks/kill_resume.py [--trials 10] [--steps 3000] [--out outputs/kill_resume]

One uninterrupted reference run, then ``--trials`` runs of the same config (same seed), each
killed 1-3 times at a random moment (``kill -9``; every third kill a SIGTERM instead) and
resumed with ``python -m sacpipe.main resume=RUN_DIR`` until it completes. For every kill the
script records the env step the run had reached (the newest metric row), the checkpoint the
resume started from, and so the steps that had to be redone. At the end each run's final
checkpoint (networks, targets, α, optimizer, replay buffer, RNGs, the episode in progress) and
its metrics (all but wall-clock timings) are compared with the reference's: they must be
identical. Exit status 1 if any is not.

Runs on CPU with one torch thread (bitwise repeatability across processes needs it).
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sacpipe.checkpoint import checkpoint_step, checkpoints_in, read_tensors  # noqa: E402
from sacpipe.loggers import csv_texts  # noqa: E402


def config(steps: int) -> list[str]:
    return [
        "env=inverted_pendulum",
        f"total_steps={steps}",
        "prefill.episodes=5",
        "prefill.steps=100",
        "buffer.batch_size=64",
        "network.hidden_sizes=[64,64]",
        "eval.every=500",
        "eval.episodes=2",
        "checkpoint.every=250",
        "logger.every=100",
        "progress=false",
        "threads=1",
        "device=cpu",
    ]


def launch(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sacpipe.main", *args],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def reached(run_dir: Path) -> int:
    """The newest env step in the run's metrics (what it had done when it died, at least)."""
    steps = [0]
    for path in (run_dir / "metrics" / "scalars").rglob("*.csv"):
        lines = [line for line in path.read_text().split("\n")[:-1] if line]
        if lines:
            steps.append(int(lines[-1].split(",")[0]))
    return max(steps)


def identical(a: Path, b: Path) -> tuple[bool, str]:
    sa, sb = (read_tensors(checkpoints_in(run / "checkpoints")[-1]) for run in (a, b))
    if set(sa) != set(sb):
        return False, "components differ"
    for name in sa:
        if not bool((sa[name] == sb[name]).all()):
            return False, f"{name} differs"
    if csv_texts(a) != csv_texts(b):
        return False, "metrics differ"
    return True, "identical"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill schedule")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "kill_resume")
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    cfg = config(args.steps)

    reference = args.out / "reference"
    start = time.perf_counter()
    proc = launch([*cfg, f"hydra.run.dir={reference}"])
    _, err = proc.communicate()
    if proc.returncode != 0:
        print(err[-3000:])
        return 1
    duration = time.perf_counter() - start
    startup = 6.0  # seconds from launch to the first env step here (imports, env and network setup)
    print(f"reference run: {args.steps} env steps in {duration:.1f} s (process start included)")

    rng = random.Random(args.seed)
    rows, failures = [], 0
    for trial in range(args.trials):
        run_dir = args.out / f"trial{trial:02d}"
        kills = []
        command = [*cfg, f"hydra.run.dir={run_dir}"]
        done_before_kill = False
        for _ in range(rng.randint(1, 3)):
            found = checkpoints_in(run_dir / "checkpoints")
            left = 1 - (checkpoint_step(found[-1]) if found else 0) / args.steps
            proc = launch(command)
            # A moment anywhere in what is left of the run (process start included).
            time.sleep(rng.uniform(0.15, 0.85) * (startup + left * (duration - startup)))
            if proc.poll() is not None:  # it finished first
                done_before_kill = True
                break
            sig = signal.SIGTERM if (len(kills) + trial) % 3 == 2 else signal.SIGKILL
            proc.send_signal(sig)
            proc.communicate()
            found = checkpoints_in(run_dir / "checkpoints")
            resumed_at = checkpoint_step(found[-1]) if found else 0
            at = max(reached(run_dir), resumed_at)
            kills.append({"signal": signal.Signals(sig).name, "reached": at, "checkpoint": resumed_at})
            if not found:  # killed before the first checkpoint: nothing to resume, start over
                shutil.rmtree(run_dir)
                command = [*cfg, f"hydra.run.dir={run_dir}"]
            else:
                command = [f"resume={run_dir}"]
        if done_before_kill:
            ok, why = identical(reference, run_dir)
        else:
            proc = launch(command)
            _, err = proc.communicate()
            if proc.returncode != 0:
                ok, why = False, f"exit {proc.returncode}: {err.strip().splitlines()[-1] if err.strip() else ''}"
            else:
                ok, why = identical(reference, run_dir)
        failures += not ok
        summary = json.loads((run_dir / "summary.json").read_text())
        rows.append((trial, kills, summary, ok, why))
        lost = [k["reached"] - k["checkpoint"] for k in kills]
        print(
            f"trial {trial}: "
            + "; ".join(f"{k['signal']} at ~{k['reached']} -> resumed from {k['checkpoint']}" for k in kills)
            + f" | steps redone {lost} | final {summary['env_steps']} steps, eval {summary['final_eval_return']}"
            f" | {why}",
            flush=True,
        )

    print("\n| trial | kills (signal at env step → checkpoint resumed from) | steps redone | resumes | result |")
    print("|---|---|---|---|---|")
    for trial, kills, summary, _, why in rows:
        described = ", ".join(f"{k['signal']} {k['reached']}→{k['checkpoint']}" for k in kills) or "none"
        lost = ", ".join(str(k["reached"] - k["checkpoint"]) for k in kills) or "-"
        print(f"| {trial} | {described} | {lost} | {summary.get('resumes', 0)} | {why} |")
    print(f"\n{args.trials - failures}/{args.trials} runs identical to the uninterrupted reference")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
