"""Size and write/read time of a checkpoint holding a full 1M-transition HalfCheetah replay buffer.

    python benchmarks/checkpoint_size.py [--transitions 1000000] [--repeats 3] [--out outputs/ckpt_bench]

Builds the default HalfCheetah trainer (2×256 networks, buffer.size=1M), fills its replay
buffer with ``--transitions`` transitions of HalfCheetah-v5's shapes (random values: the size
and the time do not depend on them), then times ``Trainer.save_checkpoint`` (everything a
resume needs: networks, targets, α, optimizer, buffer, RNGs, counters; staged, CRC-32 recorded,
renamed into place) and a full restore into a fresh trainer, and prints the checkpoint's size.
The training loop stalls for the save time once per ``checkpoint.every`` env steps.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402

from sacpipe.checkpoint import checkpoints_in  # noqa: E402
from sacpipe.schemas import register_configs  # noqa: E402
from sacpipe.trainer import Trainer  # noqa: E402


def fake_transitions(n: int, obs_dim: int, act_dim: int) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim) * 2 - 1,
            "next": {
                "observation": torch.randn(n, obs_dim),
                "reward": torch.randn(n, 1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "ckpt_bench")
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        overrides = ["env=halfcheetah", "logger=none", "device=cpu", "progress=false"]
        cfg = compose(config_name="config", overrides=overrides)
    trainer = Trainer(cfg, args.out)
    obs_dim = trainer.evaluator.env.observation_spec["observation"].shape[-1]
    act_dim = trainer.evaluator.env.action_spec.shape[-1]
    for start in range(0, args.transitions, 100_000):
        trainer.buffer.extend(fake_transitions(min(100_000, args.transitions - start), obs_dim, act_dim))
    trainer.state["env_steps"] = args.transitions
    trainer._start, trainer._wall_before = time.perf_counter(), 0.0

    saves = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        trainer.save_checkpoint(force=True)
        saves.append(time.perf_counter() - t0)
    newest = checkpoints_in(args.out / "checkpoints")[-1]
    size = du(newest)
    buffer_size = du(next((newest / "components").glob("*-replay_buffer")))

    loads = []
    for _ in range(args.repeats):
        fresh = Trainer(cfg, args.out / "restore")
        t0 = time.perf_counter()
        fresh.checkpoints.restore_from(newest)
        loads.append(time.perf_counter() - t0)
        assert len(fresh.buffer) == args.transitions
        fresh.close()
    trainer.close()
    print(f"buffer: {len(trainer.buffer):,} transitions of HalfCheetah-v5 (obs {obs_dim}, action {act_dim})")
    print(f"checkpoint size: {size / 1e6:.1f} MB (replay buffer {buffer_size / 1e6:.1f} MB)")
    print(f"save: median {statistics.median(saves):.2f} s ({', '.join(f'{t:.2f}' for t in saves)})")
    print(f"restore: median {statistics.median(loads):.2f} s ({', '.join(f'{t:.2f}' for t in loads)})")
    shutil.rmtree(args.out, ignore_errors=True)


if __name__ == "__main__":
    main()
