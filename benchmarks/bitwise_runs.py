"""Fixed-seed reference runs, recorded before a change that must not alter behaviour and compared after.

    python benchmarks/bitwise_runs.py record outputs/bitwise/before
    ... change the code ...
    python benchmarks/bitwise_runs.py record outputs/bitwise/after
    python benchmarks/bitwise_runs.py compare outputs/bitwise/before outputs/bitwise/after

Each run trains on the CPU with one thread: InvertedPendulum with twin-Q SAC (the
``experiment=inverted_pendulum`` preset, cut to 6k env steps), HalfCheetah with value-SAC
through two short training sessions with an α reset, and every loss (twin-Q SAC, value-SAC,
CrossQ) on HalfCheetah and Hopper with either collector (:data:`MATRIX`). ``compare`` checks every non-timing metric
row (the CSV files, ``time/*`` excluded) and every tensor of every checkpoint (networks, targets,
α, Adam's state, replay buffer, RNG states) for bitwise equality, and prints what differs.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sacpipe.checkpoint import checkpoint_step, checkpoints_in, read_tensors

COMMON = ["threads=1", "device=cpu", "progress=false", "seed=0", "checkpoint.keep_last=10"]
RUNS = {
    "pendulum_twin_q": [
        "experiment=inverted_pendulum",
        "loss=twin_q",
        "total_steps=6000",
        "checkpoint.every=2000",
    ],
    "halfcheetah_value_sac_sessions": [
        "env=halfcheetah",
        "loss=value_sac",
        "alpha=auto",
        "prefill.episodes=2",
        "prefill.steps=500",
        "schedule.sessions=[{episodes:2,max_episode_steps:500,reset_alpha:true},"
        "{episodes:10,max_episode_steps:100,reset_alpha:true}]",
        "total_steps=3000",
        "eval.every=1000",
        "eval.episodes=2",
        "logger.every=500",
        "checkpoint.every=1000",
    ],
}
# Every loss on HalfCheetah and Hopper with either collector (CrossQ's renorm warmup cut to 500 passes,
# so that both of its phases run): short runs, whose checkpoints and metrics hold every tensor a change
# could alter.
MATRIX = {
    "twin_q": ["loss=twin_q"],
    "value_sac": ["loss=value_sac"],
    "crossq": ["loss=crossq", "loss.renorm.warmup_steps=500"],
}
for _env in ("halfcheetah", "hopper"):
    for _loss, _overrides in MATRIX.items():
        for _collector in ("lean", "torchrl"):
            RUNS[f"{_env}_{_loss}_{_collector}"] = [
                f"env={_env}",
                *_overrides,
                f"collector.kind={_collector}",
                "env.max_episode_steps=200",
                "prefill.episodes=2",
                "prefill.steps=200",
                "prefill.min_steps=0",
                "network.hidden_sizes=[64,64]",
                "total_steps=1500",
                "eval.every=500",
                "eval.episodes=1",
                "logger.every=250",
                "checkpoint.every=500",
            ]


def record(out: Path) -> None:
    for name, overrides in RUNS.items():
        run = out / name
        if run.exists():
            sys.exit(f"{run} exists: record into a new folder")
        command = [sys.executable, "-m", "sacpipe.main", *COMMON, *overrides, f"hydra.run.dir={run}"]
        subprocess.run(command, check=True)
        tensors = {}
        for checkpoint in checkpoints_in(run / "checkpoints"):
            flat = {}
            for component, td in read_tensors(checkpoint).items():
                for key, value in td.flatten_keys(".").items(True, True):
                    flat[f"{component}.{key}"] = value.clone()
            tensors[checkpoint_step(checkpoint)] = flat
        torch.save(tensors, run / "tensors.pt")
        print(f"recorded {run}: checkpoints at {sorted(tensors)}")


def same_bits(x: torch.Tensor, y: torch.Tensor) -> bool:
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.is_floating_point():  # NaN == NaN here
        return torch.equal(x.isnan(), y.isnan()) and torch.equal(x.nan_to_num(), y.nan_to_num())
    return torch.equal(x, y)


def metric_rows(run: Path) -> dict[str, list[str]]:
    scalars = run / "metrics" / "scalars"
    return {
        path.relative_to(scalars).as_posix(): path.read_text().splitlines()
        for path in sorted(scalars.rglob("*.csv"))
        if not path.relative_to(scalars).as_posix().startswith("time/")
    }


def compare(a: Path, b: Path) -> int:
    problems = 0
    for name in RUNS:
        ra, rb = a / name, b / name
        ma, mb = metric_rows(ra), metric_rows(rb)
        rows = sum(len(v) for v in ma.values())
        if set(ma) != set(mb):
            print(f"{name}: metric files differ: {sorted(set(ma) ^ set(mb))}")
            problems += 1
        for metric in sorted(set(ma) & set(mb)):
            if ma[metric] != mb[metric]:
                diff = next(i for i, (x, y) in enumerate(zip(ma[metric], mb[metric], strict=False)) if x != y)
                print(f"{name}: {metric} differs from row {diff}")
                problems += 1
        ta, tb = torch.load(ra / "tensors.pt"), torch.load(rb / "tensors.pt")
        count = 0
        if set(ta) != set(tb):
            print(f"{name}: checkpoint steps differ: {sorted(ta)} vs {sorted(tb)}")
            problems += 1
        for step in sorted(set(ta) & set(tb)):
            if set(ta[step]) != set(tb[step]):
                print(f"{name}@{step}: tensor names differ: {sorted(set(ta[step]) ^ set(tb[step]))}")
                problems += 1
            for key in sorted(set(ta[step]) & set(tb[step])):
                x, y = ta[step][key], tb[step][key]
                count += 1
                if not same_bits(x, y):
                    print(f"{name}@{step}: {key} differs")
                    problems += 1
        print(f"{name}: {len(ma)} metric files, {rows} rows; {len(ta)} checkpoints, {count} tensors compared")
    print("bitwise identical" if problems == 0 else f"{problems} differences")
    return 1 if problems else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("record").add_argument("out", type=Path)
    cmp = sub.add_parser("compare")
    cmp.add_argument("a", type=Path)
    cmp.add_argument("b", type=Path)
    args = parser.parse_args()
    if args.command == "record":
        record(args.out)
    else:
        sys.exit(compare(args.a, args.b))


if __name__ == "__main__":
    main()
