"""Training speed of sacpipe against Stable-Baselines3 and SBX, side by side (numbers go to docs/BENCHMARKS.md).

    pip install -e ".[bench]"          # stable-baselines3, sbx-rl (JAX): never runtime dependencies
    python benchmarks/speed.py [--steps 3000] [--repeats 3] [--impls sacpipe,sb3,sbx] [--split]

Every implementation trains SAC on the same env with the same settings: UTD 1 (one gradient
update per env step), batch 256, 2×256 ReLU networks, twin Q, auto α (target entropy −dim(A)),
lr 3e-4, γ 0.99, τ 0.005, a 1M buffer, ``--prefill`` uniformly random env steps before training,
then ``--steps`` training steps. Each run is its own subprocess (no shared threads or JIT
caches); runs are interleaved (sacpipe, sb3, sbx, sacpipe, ...) so that machine drift spreads
over all. The figure is env steps/s of the training phase (prefill excluded; for SB3/SBX timed
from their first gradient step by a callback), which with UTD 1 is also updates/s.

``--ref GIT_REF`` adds ``sacpipe@GIT_REF`` to the impls: sacpipe as that commit has it (a detached
worktree under a temporary folder, its package and configs imported first), timed side by side
with the working tree's, so that a change's cost is one command:
``python benchmarks/speed.py --impls sacpipe --ref main~3``.

``--profile`` also profiles sacpipe in each tree (the working tree's and each ``--ref``'s) under
cProfile: the own time of one training step by layer (sacpipe, tensordict, torchrl, torch's
Python, the C calls of torch's kernels and MuJoCo, ...) and the sacpipe functions of most own time,
from two runs of ``--steps`` and a quarter as many training steps, so that setup cancels.

``--loop-parts`` also times the parts of a training step inside the training loop, in each tree
(the update, the collector, the replay buffer's ``extend`` and ``sample``, the loss records, the
rest), each by a wrapper around it: inside the loop each part costs more than alone, since the
update leaves the caches to the others.

``--split`` also prints sacpipe's time per update split into replay sampling, loss forward +
backward, optimizer step and target update, and the collector's time per env step, for
``loss=twin_q`` and ``loss=value_sac`` (add ``--split-overrides`` to try variants).
Extra arguments after ``--`` are Hydra overrides for sacpipe's runs; ``sacpipe-compile`` in
``--impls`` is sacpipe with ``compile=true`` (:data:`VARIANTS`).

CrossQ against SBX's, at a critic width W (the actor stays 2×256): ``--impls
sacpipe-crossq-W,sbx-crossq-W`` (``sacpipe-crossq`` and ``sbx-crossq`` alone: W = 256), both with
the authors' settings (policy delay 3, Adam β1 0.5, lr 1e-3, batch renorm) at UTD 1 and batch 256.
The critic width table of docs/BENCHMARKS.md is
``--impls sacpipe,sacpipe-crossq-256,sacpipe-crossq-512,sacpipe-crossq-1024,sacpipe-crossq-2048``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the tree timed: --root (a ref's worktree) in a child
ENV_ID = "HalfCheetah-v5"


# --------------------------------------------------------------------------- one run each


def run_sacpipe(steps: int, prefill: int, seed: int, overrides: list[str]) -> dict:
    from sacpipe.trainer import train

    cfg = _compose(
        [
            f"prefill.episodes={max(prefill // 500, 0)}",
            "prefill.steps=500",
            "optim.actor_lr=3e-4",  # the peers' (sacpipe's default is 1e-3; the speed is the same)
            "optim.critic_lr=3e-4",
            f"total_steps={prefill + steps}",
            "logger=none",
            "progress=false",
            f"eval.every={10**9}",
            "eval.episodes=1",
            f"checkpoint.every={10**9}",
            f"seed={seed}",
            *overrides,
        ]
    )
    with tempfile.TemporaryDirectory() as run_dir:
        summary = train(cfg, Path(run_dir))
    # the prefill actually taken (whole episodes: it can pass --prefill), as the throughput counts it
    trained = summary["env_steps"] - summary.get("prefill_steps", prefill)
    return {"env_steps_per_s": summary["env_steps_per_s"], "train_steps": trained}


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    try:
        from sacpipe.schemas import register_configs
    except ImportError:  # a tree from before sacpipe.schemas (--ref)
        from sacpipe.config import register_configs
    from sacpipe.validation import validate

    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    validate(cfg)
    return cfg


def crossq_width(impl: str) -> int | None:
    """W of a ``*-crossq[-W]`` impl (256 when not given), ``None`` for any other."""
    name, _, width = impl.partition("-crossq")
    if not _ or name not in ("sacpipe", "sbx"):
        return None
    return int(width.lstrip("-") or 256)


def run_sb3_like(impl: str, steps: int, prefill: int, seed: int) -> dict:
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    width = crossq_width(impl)
    if impl == "sb3":
        from stable_baselines3 import SAC as Algorithm
    elif width is None:
        from sbx import SAC as Algorithm
    else:
        from sbx import CrossQ as Algorithm

    class TrainTimer(BaseCallback):
        """Time from the first training step (num_timesteps == learning_starts) to the end."""

        def __init__(self) -> None:
            super().__init__()
            self.start: float | None = None
            self.start_step = 0

        def _on_step(self) -> bool:
            if self.start is None and self.num_timesteps >= prefill:
                self.start, self.start_step = time.perf_counter(), self.num_timesteps
            return True

    env = gym.make(ENV_ID)
    if width is None:
        kwargs = {"learning_rate": 3e-4, "tau": 0.005, "policy_kwargs": {"net_arch": [256, 256]}}
    else:  # SBX's CrossQ defaults: lr 1e-3, policy delay 3, Adam b1 0.5, batch renorm
        kwargs = {"learning_rate": 1e-3, "policy_kwargs": {"net_arch": {"pi": [256, 256], "qf": [width, width]}}}
    model = Algorithm(
        "MlpPolicy",
        env,
        buffer_size=1_000_000,
        learning_starts=prefill,
        batch_size=256,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto",
        seed=seed,
        verbose=0,
        **kwargs,
    )
    timer = TrainTimer()
    model.learn(total_timesteps=prefill + steps, callback=timer)
    elapsed = time.perf_counter() - timer.start
    trained = model.num_timesteps - timer.start_step
    return {"env_steps_per_s": trained / elapsed, "train_steps": trained}


# --------------------------------------------------------------------------- the update split


def update_split(overrides: list[str], updates: int = 300) -> dict:
    """Mean milliseconds per update of each part, and the collector's per env step."""
    import torch

    from sacpipe.data import make_collector, transitions
    from sacpipe.trainer import Trainer

    cfg = _compose(["logger=none", "progress=false", *overrides])
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(cfg, Path(run_dir))
        env = trainer.collection.env_factory(seed=0)
        trainer.buffer.extend(transitions(env.rollout(2000, break_when_any_done=False)))
        env.close()
        sync = torch.cuda.synchronize if trainer.device.type == "cuda" else (lambda: None)
        parts = {"sample": 0.0, "forward+backward": 0.0, "optimizer": 0.0, "target update": 0.0}
        for i in range(updates + 30):
            t0 = time.perf_counter()
            batch = trainer.buffer.sample()
            sync()
            t1 = time.perf_counter()
            out = trainer.loss(batch)
            objective = sum(v for k, v in out.items() if k.startswith("loss_"))
            trainer.updater.optimizer.zero_grad(set_to_none=True)
            objective.backward()
            sync()
            t2 = time.perf_counter()
            trainer.updater.optimizer.step()
            sync()
            t3 = time.perf_counter()
            if trainer.updater.target_updater is not None:  # CrossQ has no targets
                trainer.updater.target_updater.step()
            sync()
            t4 = time.perf_counter()
            if i >= 30:  # warm-up excluded
                for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                    parts[key] += dt
        split = {key: 1e3 * value / updates for key, value in parts.items()}
        collector = make_collector(
            cfg.collector,
            cfg.env,
            trainer.actor,
            seed=1,
            total_frames=1200,
            time_limit=1000,
            device=trainer.device,
        )
        frames, start = 0, None
        for data in collector:
            if frames == 200:
                start = time.perf_counter()
            frames += data.numel()
        split["collector per env step"] = 1e3 * (time.perf_counter() - start) / (frames - 200)
        collector.shutdown()
        trainer.close()
    return split


# --------------------------------------------------------------------------- the profile


LAYERS = (  # where a function's own time is counted, by the file it is in (the first match)
    ("sacpipe", "/sacpipe/"),
    ("tensordict", "/tensordict/"),
    ("torchrl", "/torchrl/"),
    ("torch (Python)", "/torch/"),
    ("gymnasium, MuJoCo (Python)", "/gymnasium/"),
    ("numpy (Python)", "/numpy/"),
    ("Hydra, OmegaConf", "conf/"),
    ("other site-packages", "site-packages/"),
    ("Python's library", "/lib/python3"),
)
C_CALLS = "C (torch ops, MuJoCo's step, ...)"


def _profiled(steps: int, prefill: int, seed: int, overrides: list[str]) -> tuple[dict, dict, dict]:
    """Own seconds of a run under cProfile, by layer and by sacpipe function, and calls by layer."""
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    run_sacpipe(steps, prefill, seed, overrides)
    profiler.disable()
    layers: dict[str, float] = {}
    calls: dict[str, float] = {}
    functions: dict[str, float] = {}
    for (filename, _line, name), (_, ncalls, self_time, _, _) in pstats.Stats(profiler).stats.items():
        layer = C_CALLS if filename == "~" else next((k for k, part in LAYERS if part in filename), "other")
        layers[layer] = layers.get(layer, 0.0) + self_time
        calls[layer] = calls.get(layer, 0) + ncalls
        if layer == "sacpipe":
            key = f"{filename.split('/sacpipe/')[-1]}:{name}"
            functions[key] = functions.get(key, 0.0) + self_time
    return layers, functions, calls


def profile_run(steps: int, prefill: int, seed: int, overrides: list[str]) -> dict:
    """The own time of one training step (an env step and its update) under cProfile, by layer and the
    12 sacpipe functions of most: two runs, of ``steps`` and a quarter as many training steps after
    the same prefill, their difference over the steps between (setup, prefill and final eval cancel),
    after an unprofiled run that pays for the imports."""
    short = max(steps // 4, 1)
    run_sacpipe(short, prefill, seed, overrides)  # unprofiled: imports and first-call set-up, paid once
    long_layers, long_functions, long_calls = _profiled(steps, prefill, seed, overrides)
    short_layers, short_functions, short_calls = _profiled(short, prefill, seed, overrides)
    n = steps - short

    def per_step(long: dict, short_: dict, scale: float = 1e3) -> dict:
        return {k: scale * (v - short_.get(k, 0.0)) / n for k, v in long.items()}

    functions = per_step(long_functions, short_functions)
    top = dict(sorted(functions.items(), key=lambda kv: -kv[1])[:12])
    return {
        "layers": per_step(long_layers, short_layers),
        "calls": per_step(long_calls, short_calls, scale=1.0),
        "sacpipe_top": top,
    }


# --------------------------------------------------------------------------- the loop's parts


LOOP_PARTS = {  # the trainer's attribute (None: the trainer itself) and method, by the part's name
    "update": (None, "update"),
    "collector": ("collection", "start"),  # its chunks are timed as they are drawn
    "replay extend": ("buffer", "extend"),
    "replay sample": ("buffer", "sample"),
    "loss records": ("losses", "add"),
}


def loop_parts_run(steps: int, prefill: int, seed: int, overrides: list[str]) -> dict:
    """ms per training step of each of :data:`LOOP_PARTS` inside a real training run, and the step
    itself (the run's own training-phase throughput). A tree without a part (an older ``--ref``) has
    no row for it. The prefill's few ``extend`` calls fall into their row too (a few per thousand)."""
    import sacpipe.trainer as trainer_module

    spent: dict[str, float] = {}

    def timed(name, call):
        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - start

        return wrapper

    def timed_chunks(start_collection):
        def wrapper(*args, **kwargs):
            chunks = iter(start_collection(*args, **kwargs))
            draw = timed("collector", lambda: next(chunks))
            return iter(draw, object())  # StopIteration from next() ends it as the chunks end

        return wrapper

    build = trainer_module.Trainer.__init__

    def patched_init(self, *args, **kwargs):
        build(self, *args, **kwargs)
        for name, (owner, method) in LOOP_PARTS.items():
            target = self if owner is None else getattr(self, owner, None)
            if target is None or not hasattr(target, method):
                continue
            call = getattr(target, method)
            setattr(target, method, timed_chunks(call) if name == "collector" else timed(name, call))

    trainer_module.Trainer.__init__ = patched_init
    result = run_sacpipe(steps, prefill, seed, overrides)
    parts = {name: 1e3 * seconds / result["train_steps"] for name, seconds in spent.items()}
    step = 1e3 / result["env_steps_per_s"]
    parts["the rest of the loop"] = step - sum(parts.values())
    parts["a training step"] = step
    return {"parts": parts}


def print_loop_parts(args: argparse.Namespace, trees: dict[str, Path]) -> None:
    names = ["sacpipe", *(f"sacpipe@{ref}" for ref in trees)]
    runs = {}
    for name in names:
        ref = name.partition("@")[2]
        runs[name] = spawn("parts@" + ref if ref else "parts", args, args.overrides, trees)["parts"]
    rows = list(dict.fromkeys(k for run in runs.values() for k in run))
    print(f"\nms per env step inside the training loop ({args.steps} training steps):")
    print("| part | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for row in rows:
        cells = [f"{run[row]:.3f}" if row in run else "" for run in runs.values()]
        print(f"| {row} | " + " | ".join(cells) + " |")


# --------------------------------------------------------------------------- driver


# sacpipe's options, as impls of their own: `--impls sacpipe,sacpipe-compile,...`
VARIANTS = {
    "sacpipe-compile": ["compile=true"],  # torch.compile of the whole update, its compile time included
}


def crossq_overrides(width: int) -> list[str]:
    """sacpipe's CrossQ at the authors' settings (``loss=crossq``'s defaults) with critics of ``width``."""
    return ["loss=crossq", "optim.actor_lr=1e-3", "optim.critic_lr=1e-3", f"loss.critic_hidden_sizes=[{width},{width}]"]


def child(args: argparse.Namespace) -> None:
    width = crossq_width(args.impl)
    if args.impl == "sacpipe":
        result = run_sacpipe(args.steps, args.prefill, args.seed, args.overrides)
    elif width is not None and args.impl.startswith("sacpipe"):
        # after run_sacpipe's own overrides: CrossQ's learning rates, not the SAC peers' 3e-4
        result = run_sacpipe(args.steps, args.prefill, args.seed, [*crossq_overrides(width), *args.overrides])
    elif args.impl in VARIANTS:
        result = run_sacpipe(args.steps, args.prefill, args.seed, [*VARIANTS[args.impl], *args.overrides])
    elif args.impl == "split":
        result = update_split(args.overrides)
    elif args.impl == "profile":
        result = profile_run(args.steps, args.prefill, args.seed, args.overrides)
    elif args.impl == "parts":
        result = loop_parts_run(args.steps, args.prefill, args.seed, args.overrides)
    else:
        result = run_sb3_like(args.impl, args.steps, args.prefill, args.seed)
    if args.impl.startswith("sacpipe") or args.impl in ("split", "profile", "parts"):
        import sacpipe

        result["package"] = str(Path(sacpipe.__file__).parent)  # the tree a --ref run was timed on
    print("RESULT " + json.dumps(result))


def spawn(impl: str, args: argparse.Namespace, overrides: list[str], trees: dict[str, Path] | None = None) -> dict:
    """One run of ``impl`` in its own process; ``sacpipe@REF`` runs from ``trees[REF]``, its worktree."""
    import os

    name, _, ref = impl.partition("@")
    root = (trees or {}).get(ref, ROOT)
    cmd = [sys.executable, __file__, "--child", name, "--steps", str(args.steps), "--prefill", str(args.prefill)]
    cmd += ["--seed", str(args.seed), "--root", str(root), "--", *overrides]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{impl} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def versions() -> str:
    import importlib.metadata as md

    names = ["torch", "torchrl", "tensordict", "gymnasium", "mujoco", "stable-baselines3", "sbx-rl", "jax"]
    found = []
    for name in names:
        with contextlib.suppress(md.PackageNotFoundError):
            found.append(f"{name} {md.version(name)}")
    return ", ".join(found)


def main() -> None:
    global ROOT
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="training env steps per run")
    parser.add_argument("--prefill", type=int, default=2000, help="random env steps before training")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    impls = ", ".join(["sacpipe", *VARIANTS, "sb3", "sbx", "sacpipe-crossq[-W]", "sbx-crossq[-W]"])
    parser.add_argument("--impls", default="sacpipe,sb3,sbx", help=f"comma-separated: {impls}")
    parser.add_argument("--split", action="store_true", help="also print sacpipe's per-update time split")
    parser.add_argument(
        "--profile", action="store_true", help="also profile one sacpipe run per tree (ms per env step, by layer)"
    )
    parser.add_argument(
        "--loop-parts", action="store_true", help="also time each part of a training step inside the loop, per tree"
    )
    parser.add_argument("--split-overrides", nargs="*", default=["loss=twin_q", "loss=value_sac", "loss=crossq"])
    parser.add_argument("--ref", action="append", default=[], help="also time sacpipe at this git ref (repeatable)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--root", type=Path, default=ROOT, help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for sacpipe's runs (after --)")
    args = parser.parse_args()
    if args.child:
        ROOT = args.root.resolve()  # its configs; its package is first on PYTHONPATH
        args.impl = args.child
        child(args)
        return
    with contextlib.ExitStack() as stack:
        trees = {ref: stack.enter_context(worktree(ref)) for ref in args.ref}
        drive(args, trees)


@contextlib.contextmanager
def worktree(ref: str):
    """A detached worktree of ``ref`` in a temporary folder, removed after."""
    with tempfile.TemporaryDirectory(prefix="sacpipe-ref-") as parent:
        path = Path(parent) / "tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(path), ref], cwd=ROOT, check=True, capture_output=True
        )
        try:
            yield path
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=ROOT, capture_output=True)


def drive(args: argparse.Namespace, trees: dict[str, Path]) -> None:
    """The side-by-side runs, interleaved, and their table."""

    import torch

    print(
        f"{time.strftime('%Y-%m-%d %H:%M')}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} torch threads"
    )
    print(versions())
    print(
        f"{ENV_ID}, {args.prefill} random steps, then {args.steps} training steps; sacpipe overrides: {args.overrides}"
    )
    impls = args.impls.split(",") + [f"sacpipe@{ref}" for ref in trees]
    results: dict[str, list[float]] = {impl: [] for impl in impls}
    for r in range(args.repeats):
        for impl in impls:
            ours = impl.startswith("sacpipe") and crossq_width(impl) is None
            out = spawn(impl, args, args.overrides if ours else [], trees)
            results[impl].append(out["env_steps_per_s"])
            tree = f", {out['package']}" if "@" in impl and r == 0 else ""
            print(
                f"repeat {r} {impl:8s} {out['env_steps_per_s']:7.1f} env steps/s ({out['train_steps']} steps{tree})",
                flush=True,
            )
    print("\n| impl | env steps/s (= updates/s) per repeat | median |")
    print("|---|---|---|")
    medians = {impl: statistics.median(v) for impl, v in results.items()}
    for impl, values in results.items():
        print(f"| {impl} | {', '.join(f'{v:.1f}' for v in values)} | {medians[impl]:.1f} |")
    if "sacpipe" in medians:
        for impl in impls:
            if impl != "sacpipe":
                ratios = [a / b for a, b in zip(results["sacpipe"], results[impl], strict=True)]
                print(
                    f"sacpipe / {impl}: {medians['sacpipe'] / medians[impl]:.2f} (medians); "
                    f"per repeat {', '.join(f'{x:.2f}' for x in ratios)}"
                )
    for impl in impls:  # CrossQ against SBX's at the same width
        ours = impl.replace("sbx-", "sacpipe-", 1)
        if impl.startswith("sbx-crossq") and ours in results:
            ratios = [a / b for a, b in zip(results[ours], results[impl], strict=True)]
            print(
                f"{ours} / {impl}: {medians[ours] / medians[impl]:.2f} (medians); "
                f"per repeat {', '.join(f'{x:.2f}' for x in ratios)}"
            )
    if args.profile:
        print_profiles(args, trees)
    if args.loop_parts:
        print_loop_parts(args, trees)
    if args.split:
        print("\nsacpipe time per update (ms) and collector time per env step (ms):")
        for override in args.split_overrides:
            split = spawn("split", args, [*override.split(), *args.overrides], trees)
            print(f"  {override}: " + ", ".join(f"{k} {v:.2f}" for k, v in split.items()), flush=True)


def print_profiles(args: argparse.Namespace, trees: dict[str, Path]) -> None:
    """A profile per tree (the working tree's, then each ref's, :func:`profile_run`): own time by layer,
    ms per training step, then each tree's sacpipe functions of most own time."""
    names = ["sacpipe", *(f"sacpipe@{ref}" for ref in trees)]
    profiles = {}
    for name in names:
        ref = name.partition("@")[2]
        profiles[name] = spawn("profile@" + ref if ref else "profile", args, args.overrides, trees)
    layers = list(dict.fromkeys(k for p in profiles.values() for k in p["layers"]))
    print(f"\nown time per training step under cProfile (ms; runs of {args.steps} and {args.steps // 4} steps):")
    print("| layer | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for layer in layers:
        print(f"| {layer} | " + " | ".join(f"{p['layers'].get(layer, 0.0):.3f}" for p in profiles.values()) + " |")
    totals = [sum(p["layers"].values()) for p in profiles.values()]
    print("| all | " + " | ".join(f"{t:.3f}" for t in totals) + " |")
    print("\nfunction calls per training step (counted, so not noisy):")
    print("| layer | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for layer in layers:
        print(f"| {layer} | " + " | ".join(f"{p['calls'].get(layer, 0.0):.0f}" for p in profiles.values()) + " |")
    print("| all | " + " | ".join(f"{sum(p['calls'].values()):.0f}" for p in profiles.values()) + " |")
    for name, profile in profiles.items():
        print(f"\n{name}: sacpipe functions of most own time (ms per training step)")
        for function, ms in profile["sacpipe_top"].items():
            print(f"  {ms:.3f}  {function}")


if __name__ == "__main__":
    main()
