"""The composition root and the training loop.

:class:`Trainer` builds every part from its own config node (env, networks, loss, optimizer,
replay buffer, collector, logger, checkpoints) and runs a short flat loop: prefill the buffer with
a random policy, then collect a batch, store it, do ``updates_per_step`` updates per env step,
record finished episodes, evaluate and checkpoint on schedule.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from functools import partial
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torch import nn
from torchrl.checkpoint import Checkpoint, RunCheckpointer, StopOnSignal
from torchrl.envs import StepCounter
from torchrl.objectives import LossModule, SoftUpdate
from tqdm import tqdm

from sacpipe.collector import StepCollector
from sacpipe.config import AlphaConfig, CheckpointConfig, OptimConfig
from sacpipe.data import collector_episode_limit, make_collector, make_replay_buffer, prefill, transitions
from sacpipe.envs import episode_limit, make_env
from sacpipe.evaluation import evaluate_policy
from sacpipe.loggers import CSV_DIR, RunLogger
from sacpipe.losses import make_loss
from sacpipe.networks import make_actor
from sacpipe.schedule import Schedule

SUMMARY_FILE = "summary.json"
CHECKPOINT_DIR = "checkpoints"


class RunDirError(FileExistsError):
    """The run directory already holds another run."""


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA when available, else CPU; anything else is taken as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def optimizer_groups(loss: LossModule) -> dict[str, list[torch.Tensor]]:
    """Trained tensors by group: ``actor``, ``critic``, ``value`` (when the loss has a value
    network) and ``alpha`` (when α is learned), for sacpipe's losses and TorchRL's ``SACLoss`` alike."""
    groups = {
        "actor": list(loss.actor_network_params.values(True, True)),
        "critic": list(loss.qvalue_network_params.values(True, True)),
    }
    if getattr(loss, "value_network_params", None) is not None:
        groups["value"] = list(loss.value_network_params.values(True, True))
    if isinstance(loss.log_alpha, nn.Parameter):
        groups["alpha"] = [loss.log_alpha]
    return groups


def make_optimizer(cfg: OptimConfig, alpha: AlphaConfig, loss: LossModule) -> torch.optim.Adam:
    """One Adam over the :func:`optimizer_groups`, each with its own learning rate.

    ``optim.fused`` uses PyTorch's fused Adam kernel (one kernel for every tensor of every group,
    the same update rule): 0.2-0.8 ms per step here against ~0.9 ms for the per-tensor loop.
    """
    lrs = {"actor": cfg.actor_lr, "critic": cfg.critic_lr, "value": cfg.critic_lr, "alpha": getattr(alpha, "lr", None)}
    param_groups = [
        {"name": name, "params": params, "lr": lrs[name]} for name, params in optimizer_groups(loss).items()
    ]
    return torch.optim.Adam(param_groups, fused=cfg.fused or None)


def make_checkpointer(cfg: CheckpointConfig, directory: Path, components: Mapping[str, object]) -> RunCheckpointer:
    """TorchRL's rotating, atomic checkpoints (staged in a temporary folder, then renamed)."""
    return RunCheckpointer(Checkpoint(**components), directory=directory, interval=cfg.every, keep_last=cfg.keep_last)


def write_json(path: Path, data: Mapping) -> None:
    """Write ``data`` as JSON through a temporary file and an atomic rename."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


class Trainer:
    """SAC training of one config in one run directory.

    Args:
        cfg: the composed, validated experiment config.
        run_dir: where metrics, checkpoints and ``summary.json`` go.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.device = resolve_device(cfg.device)
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)

        # Separate envs for prefill, collection and evaluation, each with its own seed. The
        # evaluation env hands its tensors to the actor's device; the others step on the CPU.
        self.env_factory = partial(make_env, cfg.env, device="cpu")
        self.eval_env = make_env(cfg.env, seed=cfg.seed + 1_000_003, device=str(self.device))
        obs_spec, action_spec = self.eval_env.observation_spec, self.eval_env.action_spec
        self.max_episode_steps = episode_limit(cfg.env)  # evaluation episodes: the env's length
        self.schedule = Schedule(cfg.schedule, self.max_episode_steps)

        self.actor = make_actor(cfg.network, obs_spec, action_spec).to(self.device)
        self.loss = make_loss(cfg.loss, cfg.alpha, cfg.network, obs_spec, action_spec, self.actor).to(self.device)
        self.optimizer = make_optimizer(cfg.optim, cfg.alpha, self.loss)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.loss.tau)
        self.buffer = make_replay_buffer(cfg.buffer, self.device)

        self.run_name = f"{cfg.env.name}_{cfg.loss.name}_{cfg.alpha.mode}_seed{cfg.seed}"
        resolved = OmegaConf.to_container(cfg, resolve=True)
        self.logger = RunLogger(cfg.logger, self.run_dir, self.run_name, resolved)
        self.state = {
            "env_steps": 0,
            "episodes": 0,
            "updates": 0,
            "prefill_steps": 0,
            "prefill_episodes": 0,
            "final_eval_return": None,
            "best_eval_return": None,
        }
        self.checkpointer = make_checkpointer(
            cfg.checkpoint,
            self.run_dir / CHECKPOINT_DIR,
            {
                "loss": self.loss,
                "actor": self.actor,
                "optimizer": self.optimizer,
                "run_state": self.state,
                "schedule": self.schedule,
                "config": resolved,
            },
        )
        self._timers = {"train": 0.0, "eval": 0.0, "prefill": 0.0}
        self._loss_sums: TensorDictBase | None = None
        self._loss_count = 0
        self._last_entropy: torch.Tensor | None = None
        self._episode_limit: StepCounter | StepCollector | None = None  # the collector's; sessions set max_steps

    # ------------------------------------------------------------------ the update

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on every network and α, then the soft target update."""
        out = self.loss(batch)
        objective = sum(value for key, value in out.items() if key.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        objective.backward()
        self.optimizer.step()
        self.target_updater.step()
        return out.detach()

    # ------------------------------------------------------------------ bookkeeping

    def _record_losses(self, out: TensorDictBase) -> None:
        self._last_entropy = out["entropy"]
        if self._loss_sums is None:
            self._loss_sums = out.clone()
        else:
            self._loss_sums.add_(out)  # in place: no new TensorDict per update
        self._loss_count += 1

    def _flush_losses(self, step: int, sps: float, ups: float) -> None:
        metrics = {"time/env_steps_per_s": sps, "time/updates_per_s": ups}
        if self._loss_count:
            means = (self._loss_sums / self._loss_count).to("cpu")
            metrics.update({f"train/{key}": value.item() for key, value in means.items()})
            self._loss_sums, self._loss_count = None, 0
        self.logger.log(metrics, step)

    def _record_episodes(self, data: TensorDictBase) -> float | None:
        """Log each episode that ended in ``data``, advance the schedule; return the last return."""
        done = data["next", "done"].squeeze(-1)
        if not done.any():
            return None
        returns = data["next", "episode_reward"][done].squeeze(-1).tolist()
        lengths = data["next", "step_count"][done].squeeze(-1).tolist()
        alpha = self.loss.log_alpha.detach().exp().item()
        entropy = math.nan if self._last_entropy is None else self._last_entropy.item()
        for ret, length in zip(returns, lengths, strict=True):
            if self.schedule.finished:
                break
            self.state["episodes"] += 1
            self.logger.log(
                {
                    "episode/index": self.state["episodes"],
                    "episode/session": self.schedule.index,
                    "episode/return": ret,
                    "episode/length": length,
                    "episode/reward_per_step": ret / max(length, 1),
                    "episode/alpha": alpha,
                    "episode/entropy": entropy,  # the policy's, on the last update's batch
                },
                self.state["env_steps"],
            )
            if self.schedule.end_episode() and not self.schedule.finished:
                self._start_session()
        return returns[-1]

    def _start_session(self) -> None:
        """Apply the current session: its episode length, and α back to ``alpha.init`` if asked."""
        session = self.schedule.current
        self._episode_limit.max_steps = session.episode_length
        if session.reset_alpha and self.cfg.alpha.mode == "auto":
            with torch.no_grad():
                self.loss.log_alpha.fill_(math.log(self.cfg.alpha.init))
            self.optimizer.state.pop(self.loss.log_alpha, None)  # fresh Adam moments for α

    def evaluate(self) -> float:
        """Deterministic evaluation on the dedicated env; logs and remembers the mean return."""
        start = time.perf_counter()
        returns = torch.tensor(
            evaluate_policy(self.eval_env, self.actor, self.cfg.eval.episodes, self.max_episode_steps)
        )
        mean, std = returns.mean().item(), returns.std(unbiased=False).item()
        self.state["final_eval_return"] = mean
        best = self.state["best_eval_return"]
        self.state["best_eval_return"] = mean if best is None else max(best, mean)
        self.logger.log({"eval/return_mean": mean, "eval/return_std": std}, self.state["env_steps"])
        self._timers["eval"] += time.perf_counter() - start
        return mean

    def summary(self, status: str, wall_time: float, error: str | None = None) -> dict:
        train_time = max(self._timers["train"], 1e-9)
        trained_steps = self.state["env_steps"] - self.state["prefill_steps"]
        summary = {
            "status": status,
            "run_name": self.run_name,
            "env_id": self.cfg.env.id,
            "env_steps": self.state["env_steps"],
            "prefill_steps": self.state["prefill_steps"],
            "prefill_episodes": self.state["prefill_episodes"],
            "episodes": self.state["episodes"],
            "updates": self.state["updates"],
            "session": min(self.schedule.index, len(self.schedule.sessions) - 1),  # the last one reached
            "sessions": len(self.schedule.sessions),
            "final_eval_return": self.state["final_eval_return"],
            "best_eval_return": self.state["best_eval_return"],
            "wall_time_s": round(wall_time, 3),
            "train_time_s": round(self._timers["train"], 3),
            "eval_time_s": round(self._timers["eval"], 3),
            "prefill_time_s": round(self._timers["prefill"], 3),
            "env_steps_per_s": round(trained_steps / train_time, 2) if trained_steps else 0.0,
            "updates_per_s": round(self.state["updates"] / train_time, 2) if self.state["updates"] else 0.0,
            "device": str(self.device),
            "seed": self.cfg.seed,
        }
        if error is not None:
            summary["error"] = error
        return summary

    # ------------------------------------------------------------------ the loop

    def run(self) -> dict:
        """Train to ``total_steps`` env steps; returns (and writes) ``summary.json``'s content.

        SIGINT (Ctrl-C) and SIGTERM stop the loop at the next batch boundary: the current update
        finishes, a checkpoint is written and the summary says ``"interrupted"``.
        """
        start = time.perf_counter()
        status, error = "failed", None
        try:
            with StopOnSignal() as stop:
                status = self._train(stop)
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            summary = self.summary(status, time.perf_counter() - start, error)
            write_json(self.run_dir / SUMMARY_FILE, summary)
            self.logger.summarize(summary)
            self.close()
        return summary

    def _train(self, stop: StopOnSignal) -> str:
        cfg, state = self.cfg, self.state
        t0 = time.perf_counter()
        prefill_env = self.env_factory(seed=cfg.seed)
        state["prefill_steps"], state["prefill_episodes"] = prefill(
            self.buffer, prefill_env, cfg.prefill, cfg.total_steps
        )
        prefill_env.close()
        state["env_steps"] = state["prefill_steps"]
        self._timers["prefill"] = time.perf_counter() - t0

        remaining = cfg.total_steps - state["env_steps"]
        next_eval = (state["env_steps"] // cfg.eval.every + 1) * cfg.eval.every
        next_log = state["env_steps"] + cfg.logger.every
        bar = tqdm(
            total=cfg.total_steps,
            initial=state["env_steps"],
            disable=not cfg.progress,
            unit="step",
            dynamic_ncols=True,
            mininterval=0.5 if sys.stderr.isatty() else 30,  # a log file gets a line every 30 s
        )
        postfix = {"ret": math.nan, "eval": math.nan}
        updates_per_batch = cfg.optim.updates_per_step * cfg.collector.frames_per_batch
        batch_size = cfg.buffer.batch_size
        if remaining > 0:
            collector = make_collector(
                cfg.collector,
                cfg.env,
                self.actor,
                seed=cfg.seed + 1,
                total_frames=remaining,
                time_limit=self.schedule.longest_episode,  # admits every session's episodes
                device=self.device,
            )
            self._episode_limit = collector_episode_limit(collector)
            self._start_session()  # the first session's episode length (and α)
            # Throughput windows count training time only (as the summary does): no eval, no I/O.
            window = (self._timers["train"], state["env_steps"], state["updates"])
            tick = time.perf_counter()
            try:
                for data in collector:
                    self.buffer.extend(transitions(data))
                    frames = data.numel()
                    state["env_steps"] += frames
                    if len(self.buffer) >= batch_size:
                        for _ in range(updates_per_batch):
                            self._record_losses(self.update(self.buffer.sample()))
                        state["updates"] += updates_per_batch
                    last_return = self._record_episodes(data)
                    self._timers["train"] += time.perf_counter() - tick
                    bar.update(frames)
                    if last_return is not None:
                        postfix["ret"] = round(last_return, 1)
                        bar.set_postfix(postfix, refresh=False)
                    if state["env_steps"] >= next_log:
                        elapsed = max(self._timers["train"] - window[0], 1e-9)
                        sps = (state["env_steps"] - window[1]) / elapsed
                        self._flush_losses(state["env_steps"], sps, (state["updates"] - window[2]) / elapsed)
                        window = (self._timers["train"], state["env_steps"], state["updates"])
                        next_log += cfg.logger.every
                    if state["env_steps"] >= next_eval and state["env_steps"] < cfg.total_steps:
                        postfix["eval"] = round(self.evaluate(), 1)
                        bar.set_postfix(postfix, refresh=False)
                        next_eval += cfg.eval.every
                    self.checkpointer.save(state["env_steps"])
                    if stop.requested or self.schedule.finished:
                        break
                    tick = time.perf_counter()
            finally:
                collector.shutdown()
        if not stop.requested:  # a preempted job must exit within seconds: no final eval
            postfix["eval"] = round(self.evaluate(), 1)
            bar.set_postfix(postfix)
        bar.close()
        self.checkpointer.save(state["env_steps"], force=True)
        return "interrupted" if stop.requested else "completed"

    def close(self) -> None:
        self.eval_env.close()
        self.logger.close()


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Build a :class:`Trainer` for ``cfg`` in ``run_dir`` and run it to the end.

    Raises:
        RunDirError: if ``run_dir`` already holds a run (its metrics would be mixed).
    """
    run_dir = Path(run_dir)
    taken = [name for name in (SUMMARY_FILE, CHECKPOINT_DIR, CSV_DIR) if (run_dir / name).exists()]
    if taken:
        raise RunDirError(
            f"run directory {run_dir} already holds a run ({', '.join(taken)}); "
            "give a new hydra.run.dir (or remove the old run)"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    return Trainer(cfg, run_dir).run()
