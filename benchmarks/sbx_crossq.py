"""SBX's CrossQ trained as sacpipe's ``loss=crossq`` suite runs are, as the implementation check.

    pip install -e ".[bench]"
    python benchmarks/sbx_crossq.py --env Hopper-v5 --seed 0 --out outputs/crossq/sbx/hopper/seed0

The same settings as ``experiment=<env> loss=crossq``: critics of ``--critic-width`` (2 layers), the
actor 2×256, lr 1e-3 for actor, critics and α (SBX's one ``learning_rate``), Adam β1 0.5, policy
delay 3, batch renorm (momentum 0.99 in Flax's convention, warmup 100k), batch 256, UTD 1, a 1M
buffer, 10k uniformly random env steps before the first update (``learning_starts``), and every
5,000 env steps an evaluation of 5 deterministic episodes on an env of its own, as sacpipe evaluates.

Writes ``OUT/evals.csv`` (env step, mean return, std) and ``OUT/summary.json`` (the last eval, env
steps/s of the training phase). Every 10k env steps it saves the model and its replay buffer;
run again, the same command goes on from the last save (the RNG streams then differ from an
unbroken run's: SBX does not checkpoint them, so a resumed run is not step-for-step the same).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", required=True, help="gymnasium id, e.g. Hopper-v5")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=100_000, help="env steps in all, random ones included")
    parser.add_argument("--critic-width", type=int, default=256)
    parser.add_argument("--learning-starts", type=int, default=10_000)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--save-every", type=int, default=10_000)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import gymnasium as gym
    from sbx import CrossQ
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    model_file, buffer_file, evals_file = out / "model.zip", out / "buffer.pkl", out / "evals.csv"
    eval_env = gym.make(args.env)
    eval_env.reset(seed=args.seed + 10_000)
    timing = {"train_seconds": 0.0, "train_steps": 0}
    timing_file = out / "timing.json"

    if model_file.exists() and buffer_file.exists():
        model = CrossQ.load(model_file, env=gym.make(args.env))
        model.load_replay_buffer(buffer_file)
        if timing_file.exists():
            timing = json.loads(timing_file.read_text())
        evals = [line for line in evals_file.read_text().splitlines() if line] if evals_file.exists() else []
        evals = [line for line in evals if int(line.split(",")[0]) <= model.num_timesteps]  # rows past the save
        evals_file.write_text("".join(f"{line}\n" for line in evals))
        print(f"continuing {out} from env step {model.num_timesteps}", flush=True)
    else:
        model = CrossQ(
            "MlpPolicy",
            gym.make(args.env),
            learning_rate=1e-3,
            buffer_size=1_000_000,
            learning_starts=args.learning_starts,
            batch_size=256,
            gamma=0.99,
            train_freq=1,
            gradient_steps=1,
            policy_delay=3,
            ent_coef="auto",
            policy_kwargs={"net_arch": {"pi": [256, 256], "qf": [args.critic_width, args.critic_width]}},
            seed=args.seed,
            verbose=0,
        )
        evals_file.write_text("")

    class Progress(BaseCallback):
        """Evaluations, saves and the training phase's time (the random steps excluded)."""

        def __init__(self) -> None:
            super().__init__()
            self.tick: float | None = None

        def _on_step(self) -> bool:
            step = self.num_timesteps
            now = time.perf_counter()
            if step > args.learning_starts and self.tick is not None:
                timing["train_seconds"] += now - self.tick
                timing["train_steps"] += 1
            self.tick = now
            if step % args.eval_every == 0:
                episodes = args.eval_episodes
                mean, std = evaluate_policy(self.model, eval_env, n_eval_episodes=episodes, deterministic=True)
                with evals_file.open("a") as f:
                    f.write(f"{step},{mean},{std}\n")
                print(f"env step {step}: eval return {mean:.1f} ± {std:.1f}", flush=True)
                self.tick = time.perf_counter()  # evaluation is not training time
            if step % args.save_every == 0:
                self.model.save(model_file)
                self.model.save_replay_buffer(buffer_file)
                timing_file.write_text(json.dumps(timing))
                self.tick = time.perf_counter()
            return True

    remaining = args.steps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Progress(), reset_num_timesteps=False)
    rows = [line.split(",") for line in evals_file.read_text().splitlines() if line]
    summary = {
        "env": args.env,
        "seed": args.seed,
        "critic_width": args.critic_width,
        "env_steps": model.num_timesteps,
        "final_eval_return": float(rows[-1][1]) if rows else None,
        "env_steps_per_s": timing["train_steps"] / timing["train_seconds"] if timing["train_seconds"] else None,
        "status": "completed" if model.num_timesteps >= args.steps else "interrupted",
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    timing_file.write_text(json.dumps(timing))
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
