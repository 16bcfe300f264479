"""The composition root and the training loop.

:class:`Trainer` builds every part from its own config node (env, networks, loss, optimizer,
replay buffer, collector, logger, checkpoints) and runs a short flat loop: prefill the buffer with
a random policy, then collect a batch, store it, do ``updates_per_step`` updates per env step,
record finished episodes, evaluate and checkpoint on schedule.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import random
import signal
import sys
import time
import uuid
from collections.abc import Callable
from contextlib import nullcontext
from functools import partial
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule
from torch import nn
from torchrl.checkpoint import GlobalRNGState, StopOnSignal
from torchrl.envs import StepCounter
from torchrl.objectives import LossModule, SoftUpdate
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from sacpipe.checkpoint import (
    CHECKPOINT_DIR,
    RunCheckpoints,
    StateHolder,
    checkpoint_step,
    checkpoints_in,
    remove_stale,
)
from sacpipe.collector import StepCollector
from sacpipe.config import AlphaConfig, ConfigError, OptimConfig
from sacpipe.data import (
    collector_episode_limit,
    ended_episodes,
    make_collector,
    make_replay_buffer,
    prefill,
    prefill_complete,
    transitions,
)
from sacpipe.envs import episode_limit, make_env, rng_state, set_rng_state
from sacpipe.evaluation import EvaluationStopped, evaluate_policy, reached_target
from sacpipe.loggers import RunLogger
from sacpipe.losses import make_loss
from sacpipe.networks import make_actor
from sacpipe.rundir import CONFIG_FILE, SUMMARY_FILE, RunDirError, RunLock, holds_run, write_json
from sacpipe.schedule import Schedule
from sacpipe.video import FPS, VIDEO_DIR, EpisodeFilm, write_video

log = logging.getLogger(__name__)  # Hydra's job_logging sends it to the terminal and main.log

CUDAGRAPH_WARMUP = 5  # eager updates before CudaGraphModule records one (TorchRL's sota SAC script)
OBJECTIVE_KEY = "_objective"  # the update's summed loss, inside the TensorDict a CUDA graph returns

class DeviceRNGState(GlobalRNGState):
    """TorchRL's process-wide RNG state, restorable where the checkpoint's GPUs are not: a run
    trained on CUDA resumes on the CPU (``device=cpu``, an allowed override) without its CUDA
    generators, and on fewer visible GPUs with the first ones; such a run is then not
    step-for-step the one that would have gone on, as after any change of device."""

    def load_state_dict(self, state_dict: dict) -> None:
        cuda = state_dict.get("torch_cuda")
        if cuda is None:
            super().load_state_dict(state_dict)
            return
        visible = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if len(cuda) > visible:
            print(
                f"sacpipe: the checkpoint holds the RNG state of {len(cuda)} CUDA device(s), {visible} visible "
                "here: the others are dropped, so the resumed run is not step-for-step identical",
                file=sys.stderr,
            )
        kept = {key: value for key, value in state_dict.items() if key != "torch_cuda"}
        if visible and len(cuda):
            kept["torch_cuda"] = list(cuda)[:visible]
        super().load_state_dict(kept)


class DivergenceError(FloatingPointError):
    """A loss, a parameter or α became NaN or infinite; the run stops before saving it."""


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA when available, else CPU; anything else is taken as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def memory_bytes(device: torch.device) -> int:
    """The device's whole memory: the GPU's for CUDA, else the machine's RAM."""
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def check_memory(cfg: DictConfig, obs_dim: int, act_dim: int, device: torch.device) -> None:
    """Refuse network sizes or a replay buffer that cannot fit in the device's memory, before
    anything is allocated: torch would otherwise fail with an allocator error, or (memory being
    overcommitted on Linux) the kernel kill the process hours later as the buffer fills.

    Raises:
        ConfigError: naming ``network.hidden_sizes`` or ``buffer.size``.
    """
    total, gb = memory_bytes(device), 1024**3
    where = f"{total / gb:.1f} GB of {'GPU memory' if device.type == 'cuda' else 'memory'} here"

    def mlp(inputs: int, outputs: int) -> int:
        sizes = [inputs, *cfg.network.hidden_sizes, outputs]
        return sum((a + 1) * b for a, b in itertools.pairwise(sizes))

    critics = cfg.loss.get("num_qvalue_nets", 2) * mlp(obs_dim + act_dim, 1)
    value = mlp(obs_dim, 1) if cfg.loss.name == "value_sac" else 0
    trained = mlp(obs_dim, 2 * act_dim) + critics + value
    needed = 4 * (4 * trained + critics + value)  # fp32 parameters, gradients, Adam's two moments; targets
    if needed > total:
        raise ConfigError(
            "network.hidden_sizes",
            list(cfg.network.hidden_sizes),
            f"networks that fit in memory: these need {needed / gb:,.1f} GB to train, with {where}",
        )
    transition = 4 * (2 * obs_dim + act_dim + 1) + 3  # observation, action, next observation, reward, 3 flags
    if cfg.buffer.size * transition > total:
        raise ConfigError(
            "buffer.size",
            cfg.buffer.size,
            f"at most {total // transition:,} transitions of {cfg.env.id} ({transition} bytes each) in the {where}",
        )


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


def make_optimizer(
    cfg: OptimConfig, alpha: AlphaConfig, loss: LossModule, *, capturable: bool = False
) -> torch.optim.Adam:
    """One Adam over the :func:`optimizer_groups`, each with its own learning rate.

    ``optim.fused`` uses PyTorch's fused Adam kernel (one kernel for every tensor of every group,
    the same update rule): 0.2-0.8 ms per step here against ~0.9 ms for the per-tensor loop.
    ``capturable`` keeps Adam's step counts on the parameters' device, as CUDA graphs need.
    """
    lrs = {"actor": cfg.actor_lr, "critic": cfg.critic_lr, "value": cfg.critic_lr, "alpha": getattr(alpha, "lr", None)}
    param_groups = [
        {"name": name, "params": params, "lr": lrs[name]} for name, params in optimizer_groups(loss).items()
    ]
    return torch.optim.Adam(param_groups, fused=cfg.fused or None, capturable=capturable)


def reset_adam_state(optimizer: torch.optim.Optimizer, param: torch.Tensor) -> None:
    """Fresh Adam moments and step count for ``param``, written in place: the same numbers as a new
    state, in the same tensors (which a recorded CUDA graph keeps using)."""
    with torch.no_grad():
        for value in optimizer.state.get(param, {}).values():
            if isinstance(value, torch.Tensor):
                value.zero_()


def compile_mode(mode: str | None, device: torch.device, cudagraphs: bool) -> str:
    """``torch.compile``'s mode for ``compile_mode``: as given, else TorchRL's sota rule on CUDA
    (``reduce-overhead``, or ``default`` when ``CudaGraphModule`` records the graph), ``default`` on CPU."""
    if mode is not None:
        return mode
    return "reduce-overhead" if device.type == "cuda" and not cudagraphs else "default"


def clock(seconds: float) -> str:
    """``h:mm:ss``."""
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


def crosses(start: int, end: int, every: int) -> bool:
    """Whether a multiple of ``every`` lies in ``(start, end]``: a batch ending at ``end`` passed
    an evaluation or loss record that falls due every ``every`` steps (the same after a resume)."""
    return end // every > start // every


class Trainer:
    """SAC training of one config in one run directory.

    Args:
        cfg: the composed, validated experiment config.
        run_dir: where metrics, checkpoints and ``summary.json`` go.
        resume_from: a checkpoint of this run to continue from (``resume=RUN_DIR``).

    Everything the run depends on is checkpointed, so that a resumed run continues exactly as
    an uninterrupted one would on the same machine: the networks, targets, α and the optimizer
    (``loss``, ``optimizer``), the replay buffer's contents and cursor, every RNG (torch, numpy,
    Python; the collector's and the evaluator's envs), the episode in progress (the env's
    physics), the schedule, the counters and timers, and the running loss sums of the current
    logging window.
    """

    def __init__(self, cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.device = resolve_device(cfg.device)
        if self.device.type == "cuda":  # device=cuda:N: CUDA graphs record on the current device's streams
            torch.cuda.set_device(self.device)
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)  # unused by sacpipe itself; seeded (and checkpointed) for any env that draws from it
        random.seed(cfg.seed)

        # Separate envs for prefill, collection and evaluation, each with its own seed. The
        # evaluation env hands its tensors to the actor's device; the others step on the CPU.
        self.env_factory = partial(make_env, cfg.env, device="cpu")
        self.eval_env = make_env(cfg.env, seed=cfg.seed + 1_000_003, device=str(self.device))
        obs_spec, action_spec = self.eval_env.observation_spec, self.eval_env.action_spec
        check_memory(cfg, obs_spec["observation"].shape[-1], action_spec.shape[-1], self.device)
        self.max_episode_steps = episode_limit(cfg.env)  # evaluation episodes: the env's length
        self.schedule = Schedule(cfg.schedule, self.max_episode_steps)
        self.film = None  # eval.video: a render env of its own, made (and checked to render) before training
        if cfg.eval.video:
            self.film = EpisodeFilm(
                cfg.env, seed=cfg.seed + 2_000_003, device=str(self.device), max_steps=self.max_episode_steps
            )
        self._filmed_at: int | None = None  # the env step of the last video

        self.actor = make_actor(cfg.network, obs_spec, action_spec).to(self.device)
        self.loss = make_loss(cfg.loss, cfg.alpha, cfg.network, obs_spec, action_spec, self.actor).to(self.device)
        self.optimizer = make_optimizer(cfg.optim, cfg.alpha, self.loss, capturable=cfg.cudagraphs)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.loss.tau)
        self._grad_norms = cfg.loss.diagnostics  # each network's gradient norm, logged with the losses
        self._update_step = self._make_update_step()
        self.buffer = make_replay_buffer(cfg.buffer, self.device)

        self.run_name = f"{cfg.env.name}_{cfg.loss.name}_{cfg.alpha.mode}_seed{cfg.seed}"
        resolved = OmegaConf.to_container(cfg, resolve=True)
        self.state = {
            "env_steps": 0,
            "episodes": 0,
            "updates": 0,
            "prefill_steps": 0,
            "prefill_episodes": 0,
            "final_eval_return": None,
            "best_eval_return": None,
            "timers": {"train": 0.0, "eval": 0.0, "prefill": 0.0, "wall": 0.0},
            "resumes": 0,
            "wandb_id": None,
            "target_reached_at": None,  # env step of the first eval reaching eval.target_return
            "prefill_rng": None,  # the prefill env's RNG while a stop has left the prefill unfinished
            "batch": None,  # the batch in progress when a stop came (see _train)
        }
        self._loss_sums: TensorDictBase | None = None
        self._loss_count = 0
        self._last_entropy: torch.Tensor | None = None
        self._collector: StepCollector | None = None
        self._collector_state: dict = {}  # restored, applied once the collector exists
        self._episode_limit: StepCounter | StepCollector | None = None  # the collector's; sessions set max_steps
        self._stop: StopOnSignal | None = None  # run()'s, while it runs
        self.checkpoints = RunCheckpoints(
            {
                "loss": self.loss,
                "actor": self.actor,
                "optimizer": self.optimizer,
                "run_state": self.state,
                "schedule": self.schedule,
                "config": resolved,
                "replay_buffer": self.buffer,
                "collector": StateHolder(self._get_collector_state, self._set_collector_state),
                "eval_env": StateHolder(
                    lambda: {"rng": rng_state(self.eval_env.base_env._env)},
                    lambda state: set_rng_state(self.eval_env.base_env._env, state["rng"]),
                ),
                "loss_window": StateHolder(self._get_window_state, self._set_window_state),
                "rng": DeviceRNGState(),
            },
            self.run_dir / CHECKPOINT_DIR,
            every=cfg.checkpoint.every,
            keep_last=cfg.checkpoint.keep_last,
        )
        self.resumed_from = resume_from
        if resume_from is not None:
            self.checkpoints.restore_from(resume_from, map_location=self.device)
            self.state["resumes"] += 1
            if not reached_target(cfg, self.state["best_eval_return"]):  # a new (higher) target: train on
                self.state["target_reached_at"] = None
        if "wandb" in cfg.logger.backends and self.state["wandb_id"] is None:
            self.state["wandb_id"] = uuid.uuid4().hex[:12]
        self.logger = RunLogger(
            cfg.logger,
            self.run_dir,
            self.run_name,
            resolved,
            run_id=self.state["wandb_id"],
            resume_step=None if resume_from is None else checkpoint_step(resume_from),
        )

    @property
    def _timers(self) -> dict[str, float]:
        return self.state["timers"]

    # ------------------------------------------------------------------ checkpointed state

    def _get_collector_state(self) -> dict:
        """The live collector's episode in progress; once it is shut down (the final checkpoint),
        or before it exists (a resume), the state kept from then."""
        return self._collector.state_dict() if isinstance(self._collector, StepCollector) else self._collector_state

    def _set_collector_state(self, state: dict) -> None:
        self._collector_state = dict(state)

    def _get_window_state(self) -> dict:
        return {
            "sums": {} if self._loss_sums is None else self._loss_sums.to_dict(),
            "count": self._loss_count,
            "last_entropy": self._last_entropy,
        }

    def _set_window_state(self, state: dict) -> None:
        sums = state["sums"]
        self._loss_sums = TensorDict(sums, batch_size=[], device=self.device) if sums else None
        self._loss_count, self._last_entropy = int(state["count"]), state["last_entropy"]

    # ------------------------------------------------------------------ the update

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on every network and α, then the soft target update.

        Raises:
            DivergenceError: if the objective is NaN or infinite. The check follows the step (the
                same in eager, compiled and CUDA-graph mode), so the parameters in memory are then
                spoiled, but they are never saved: the run stops with its last good checkpoint.
        """
        out, objective = self._update_step(batch)
        if not torch.isfinite(objective):
            raise DivergenceError(self._divergence_message(out))
        return out

    def _step(self, batch: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
        """The whole update, as one function for ``torch.compile`` and CUDA graphs: the losses,
        their gradients, Adam's step and the target update; returns the losses and their sum."""
        out = self.loss(batch)
        objective = sum(value for key, value in out.items() if key.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        objective.backward()
        if self._grad_norms:
            out = out.detach()
            for group in self.optimizer.param_groups:
                grads = [p.grad for p in group["params"] if p.grad is not None]
                if grads:
                    out[f"grad_norm_{group['name']}"] = torch.nn.utils.get_total_norm(grads)
        self.optimizer.step()
        self.target_updater.step()
        return out.detach(), objective.detach()

    def _make_update_step(self) -> Callable[[TensorDictBase], tuple[TensorDictBase, torch.Tensor]]:
        """``_step`` as configured: eager (default), ``compile=true`` (``torch.compile``),
        ``cudagraphs=true`` (tensordict's ``CudaGraphModule``: warm-up calls, then one recorded
        graph replayed per update), as in TorchRL's sota SAC script. Unlike that script, the
        compiled update runs from the first update on (no eager update first): a resumed run then
        runs the same compiled code at the same update as an uninterrupted one, which keeps resume
        exact. Under ``reduce-overhead`` on CUDA (inductor's own CUDA graphs) each call marks a new
        step and clones the outputs, whose buffers the next replay reuses."""
        cfg = self.cfg
        step = self._step
        if cfg.compile:
            mode = compile_mode(cfg.compile_mode, self.device, cfg.cudagraphs)
            step = torch.compile(step, mode=mode)
            if self.device.type == "cuda" and mode == "reduce-overhead":
                compiled = step

                def step(batch: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
                    torch.compiler.cudagraph_mark_step_begin()
                    out, objective = compiled(batch)
                    return out.clone(), objective.clone()

        if cfg.cudagraphs:
            # CudaGraphModule records only functions that return a TensorDict (a tuple is refused
            # when it captures): the objective rides in the losses' TensorDict and is taken out again.
            unpacked = step

            def packed(batch: TensorDictBase) -> TensorDictBase:
                out, objective = unpacked(batch)
                return out.set(OBJECTIVE_KEY, objective)

            graph = CudaGraphModule(packed, in_keys=[], out_keys=[], warmup=CUDAGRAPH_WARMUP, device=self.device)

            def step(batch: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
                out = graph(batch)
                return out.exclude(OBJECTIVE_KEY), out[OBJECTIVE_KEY]

        return step

    def _divergence_message(self, out: TensorDictBase) -> str:
        bad = [f"{key} = {value.item()}" for key, value in out.items() if not torch.isfinite(value).all()]
        if not torch.isfinite(self.loss.log_alpha).all():
            bad.append(f"alpha = {self.loss.log_alpha.detach().exp().item()}")
        return self._diverged(", ".join(bad) or "the objective is not finite")

    def _diverged(self, what: str) -> str:
        latest = self.checkpoints.latest()
        kept = f"the last good checkpoint, {latest}, is kept" if latest else "no checkpoint had been written yet"
        return (
            f"training diverged: {what} at env step {self.state['env_steps']} "
            f"(update {self.state['updates'] + 1}); the run stopped and {kept}"
        )

    def _check_parameters(self) -> None:
        """Every tensor of the loss module (networks, targets, α) must be finite before it is saved."""
        for name, tensor in self.loss.state_dict().items():
            if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                raise DivergenceError(self._diverged(f"parameter {name} holds NaN or inf"))

    def save_checkpoint(self, *, force: bool = False) -> None:
        """A checkpoint at the current env step: every ``checkpoint.every`` steps, or now (``force``)."""
        step = self.state["env_steps"]
        if not force and not self.checkpoints.due(step):
            return
        self._check_parameters()
        self._timers["wall"] = self._wall_before + time.perf_counter() - self._start
        self.checkpoints.save(step)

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

    def _record_episodes(self, episodes: list[list]) -> float | None:
        """Log each ``[return, length]`` of :func:`ended_episodes`, advance the schedule; return the last return."""
        if not episodes:
            return None
        alpha = self.loss.log_alpha.detach().exp().item()
        entropy = math.nan if self._last_entropy is None else self._last_entropy.item()
        for ret, length in episodes:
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
        return episodes[-1][0]

    def _start_session(self, *, resumed: bool = False) -> None:
        """Apply the current session: its episode length, and α back to ``alpha.init`` if asked
        (not when a run resumes inside the session: α then continues where it was)."""
        session = self.schedule.current
        if self._episode_limit is not None:  # None: the run's last steps are collected
            self._episode_limit.max_steps = session.episode_length
        if session.reset_alpha and self.cfg.alpha.mode == "auto" and not resumed:
            with torch.no_grad():
                self.loss.log_alpha.fill_(math.log(self.cfg.alpha.init))
            reset_adam_state(self.optimizer, self.loss.log_alpha)

    def evaluate(self) -> float:
        """Deterministic evaluation on the dedicated env; logs and remembers the mean return."""
        start = time.perf_counter()
        returns = torch.tensor(
            evaluate_policy(
                self.eval_env, self.actor, self.cfg.eval.episodes, self.max_episode_steps, should_stop=self._stopping
            )
        )
        mean, std = returns.mean().item(), returns.std(unbiased=False).item()
        self.state["final_eval_return"] = mean
        best = self.state["best_eval_return"]
        self.state["best_eval_return"] = mean if best is None else max(best, mean)
        self.logger.log({"eval/return_mean": mean, "eval/return_std": std}, self.state["env_steps"])
        self._timers["eval"] += time.perf_counter() - start
        if reached_target(self.cfg, mean) and self.state["target_reached_at"] is None:
            self.state["target_reached_at"] = self.state["env_steps"]
        log.info(self._eval_line(mean, std))
        if self.film is not None and (self.state["env_steps"] // self.cfg.eval.every) % self.cfg.eval.video_every == 0:
            self._film()
        return mean

    def _film(self) -> None:
        """One deterministic episode on film: ``RUN/videos/eval-<env step>.mp4`` and the dashboards'
        ``eval/video``. A stop signal cuts it short, and it is then not recorded."""
        step, start = self.state["env_steps"], time.perf_counter()
        try:
            frames, episode_return = self.film.record(self.actor, should_stop=self._stopping)
        except EvaluationStopped:
            return
        path = self.run_dir / VIDEO_DIR / f"eval-{step:012d}.mp4"
        write_video(frames.numpy(), path, FPS)
        self.logger.log_video("eval/video", frames.permute(0, 3, 1, 2), step, FPS)
        self._filmed_at = step
        self._timers["eval"] += time.perf_counter() - start
        log.info(f"video: {path} ({len(frames) - 1} steps, return {episode_return:.1f})")

    def _eval_line(self, mean: float, std: float) -> str:
        """``env step 12000/300000: eval return 5330.2 ± 20.1, α 0.213, 152 env steps/s, 0:31:36 left``:
        the throughput as the summary counts it (training time only), the time left at the rate
        of training and evaluation together."""
        state, timers = self.state, self._timers
        trained = state["env_steps"] - state["prefill_steps"]
        sps = f"{trained / timers['train']:.0f} env steps/s" if trained and timers["train"] > 0 else "no training yet"
        left = ""
        if trained and timers["train"] > 0:
            seconds = (self.cfg.total_steps - state["env_steps"]) * (timers["train"] + timers["eval"]) / trained
            left = f", {clock(seconds)} left"
        alpha = self.loss.log_alpha.detach().exp().item()
        return (
            f"env step {state['env_steps']}/{self.cfg.total_steps}: eval return {mean:.1f} ± {std:.1f}, "
            f"α {alpha:.3g}, {sps}{left}"
        )

    def closing_line(self, summary: dict) -> str:
        """The run's last line: status, final and best eval return, wall time, folder."""

        def value(x: float | None) -> str:
            return "none" if x is None else f"{x:.1f}"

        return (
            f"{summary['status']} at env step {summary['env_steps']}/{self.cfg.total_steps}: "
            f"final eval return {value(summary['final_eval_return'])}, best {value(summary['best_eval_return'])}, "
            f"wall {clock(summary['wall_time_s'])}, {self.run_dir}"
        )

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
            "resumes": self.state["resumes"],
            "target_reached_at": self.state["target_reached_at"],
            "last_checkpoint": str(self.checkpoints.latest() or "") or None,
        }
        if error is not None:
            summary["error"] = error
        return summary

    # ------------------------------------------------------------------ the loop

    def run(self) -> dict:
        """Train to ``total_steps`` env steps; returns (and writes) ``summary.json``'s content.

        SIGINT (Ctrl-C) and SIGTERM (SLURM preemption) stop the run within seconds in every phase
        (see :meth:`_train`): a checkpoint is written that ``resume=`` continues exactly, and the
        summary says ``"interrupted"``; a second signal stops at once, without a checkpoint. Under submitit
        (whose handler owns SIGUSR2, its preemption/timeout signal), SIGUSR2 does the same and
        then hands over to submitit's handler, which requeues the job; the requeued job resumes.
        A divergence (:class:`DivergenceError`) or a failed checkpoint write stops the run with
        status ``"failed"`` and the last complete checkpoint kept.
        """
        self._start = time.perf_counter()
        self._wall_before = self._timers["wall"]
        status, error = "failed", None
        usr2 = signal.getsignal(signal.SIGUSR2)
        signals = (signal.SIGINT, signal.SIGTERM) + ((signal.SIGUSR2,) if callable(usr2) else ())
        stop = self._stop = StopOnSignal(signals)
        if self.resumed_from is None:
            log.info(f"training {self.run_name} for {self.cfg.total_steps} env steps in {self.run_dir}")
        else:
            step, total = self.state["env_steps"], self.cfg.total_steps
            log.info(f"continuing {self.run_name} from env step {step} to {total} in {self.run_dir}")
        # log lines printed above the progress bar, not through it
        quiet_bar = logging_redirect_tqdm([logging.getLogger("sacpipe")]) if self.cfg.progress else nullcontext()
        try:
            with stop, quiet_bar:
                status = self._train(stop)
                if status == "completed" and self.film is not None and self._filmed_at != self.state["env_steps"]:
                    self._film()  # the policy as it ends
        except KeyboardInterrupt:
            status, error = "interrupted", "a second signal stopped the run without a final checkpoint"
            raise
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            summary = self.summary(status, self._wall_before + time.perf_counter() - self._start, error)
            try:
                write_json(self.run_dir / SUMMARY_FILE, summary)
            except OSError as err:  # a full disk must not hide the error that stopped the run
                print(f"sacpipe: could not write {SUMMARY_FILE}: {err}", file=sys.stderr)
            self.logger.summarize(summary)
            self.close()
            log.info(self.closing_line(summary))
        if stop.signal_name == "SIGUSR2" and callable(usr2):
            usr2(signal.SIGUSR2, None)  # submitit: requeue this job (it resumes from the checkpoint)
        return summary

    def _stopping(self) -> bool:
        """Whether a stop signal has come (asked inside long phases: evaluation)."""
        return self._stop is not None and self._stop.requested

    def _prefill(self, stop: StopOnSignal) -> bool:
        """Fill the buffer with random-policy episodes, or go on with a prefill that a stop cut
        short; returns whether the prefill is complete. A stop is honoured between episodes. While
        the prefill is unfinished, its env's RNG is kept in the run state (``prefill_rng``), so
        that a resumed prefill draws the episodes an uninterrupted one would have."""
        cfg, state = self.cfg, self.state
        t0 = time.perf_counter()
        rng = state.get("prefill_rng")
        env = self.env_factory(seed=cfg.seed if rng is None else None)
        if rng is not None:
            set_rng_state(env.base_env._env, rng)
        steps, episodes = prefill(
            self.buffer,
            env,
            cfg.prefill,
            cfg.total_steps,
            done=(state["prefill_steps"], state["prefill_episodes"]),
            should_stop=lambda: stop.requested,
        )
        complete = prefill_complete(cfg.prefill, steps, episodes, cfg.total_steps)
        state["prefill_rng"] = None if complete else rng_state(env.base_env._env)
        env.close()
        state["prefill_steps"], state["prefill_episodes"], state["env_steps"] = steps, episodes, steps
        self._timers["prefill"] += time.perf_counter() - t0
        return complete

    def _evaluate_unless_stopped(self) -> float | None:
        """:meth:`evaluate`, or None when a stop cut it short: nothing of it is then recorded, and
        the eval env's RNG is put back so that the resumed run evaluates as this one would have."""
        env = self.eval_env.base_env._env
        rng = rng_state(env)
        try:
            return self.evaluate()
        except EvaluationStopped:
            set_rng_state(env, rng)
            return None

    def _make_collector(self, remaining: int):
        collector = make_collector(
            self.cfg.collector,
            self.cfg.env,
            self.actor,
            seed=self.cfg.seed + 1,
            total_frames=remaining,
            time_limit=self.schedule.longest_episode,  # admits every session's episodes
            device=self.device,
        )
        self._collector = collector
        self._episode_limit = collector_episode_limit(collector)
        if self._collector_state:
            if isinstance(collector, StepCollector):
                collector.load_state_dict(self._collector_state)
            restarted = not isinstance(collector, StepCollector) or self._collector_state.get("env") is None
            if restarted and self._collector_state.get("observation") is not None:
                print(
                    "sacpipe: the episode in progress at the checkpoint restarts (this env or collector "
                    "cannot restore it), so the resumed run is not step-for-step identical",
                    file=sys.stderr,
                )
        self._start_session(resumed=self.resumed_from is not None)  # the session's episode length (and α)
        return collector

    def _train(self, stop: StopOnSignal) -> str:
        """Prefill, then batch after batch: collect ``collector.frames_per_batch`` env steps with
        the current policy, do ``optim.updates_per_step`` updates per step collected, record the
        batch's episodes and losses, evaluate and checkpoint on schedule.

        A stop signal is honoured within seconds in every phase: between prefill episodes,
        between collector chunks (:func:`~sacpipe.data.collection_chunk`), between updates, and
        inside an evaluation, which is then not recorded. A batch a stop leaves unfinished is
        kept in the run state (``batch``: the frames collected, the episodes they ended, the
        updates left), so the resumed run finishes it as the uninterrupted run did.
        """
        cfg, state = self.cfg, self.state
        prefilling = self.resumed_from is None or state.get("prefill_rng") is not None
        if prefilling and not self._prefill(stop):  # stopped during the prefill: resume= goes on with it
            self.save_checkpoint(force=True)
            return "interrupted"
        prefill_steps = state["prefill_steps"]
        bar = tqdm(
            total=cfg.total_steps,
            initial=state["env_steps"],
            disable=not cfg.progress,
            unit="step",
            dynamic_ncols=True,
            mininterval=0.5 if sys.stderr.isatty() else 30,  # a log file gets a line every 30 s
        )
        last_eval = state["final_eval_return"]  # after a resume: the last eval before the stop
        postfix = {"ret": math.nan, "eval": math.nan if last_eval is None else round(last_eval, 1)}
        bar.set_postfix(postfix)
        remaining = cfg.total_steps - state["env_steps"]
        collector = self._make_collector(remaining) if remaining > 0 else None
        chunks = iter(collector) if collector is not None else iter(())
        # Throughput windows count training time only (as the summary does): no eval, no I/O.
        window = (self._timers["train"], state["env_steps"], state["updates"])
        try:
            while True:
                batch = state.get("batch")
                if batch is None:
                    if stop.requested or state["env_steps"] >= cfg.total_steps:
                        break
                    target = min(cfg.collector.frames_per_batch, cfg.total_steps - state["env_steps"])
                    batch = state["batch"] = {
                        "start": state["env_steps"],
                        "target": target,
                        "frames": 0,
                        "episodes": [],
                        "updates_left": None,  # known once the batch is collected
                        "recorded": False,
                    }
                tick = time.perf_counter()
                while batch["frames"] < batch["target"] and not stop.requested:
                    data = next(chunks)
                    if data.numel() > batch["target"] - batch["frames"]:  # torchrl's last chunk may be longer
                        data = data[: batch["target"] - batch["frames"]]
                    self.buffer.extend(transitions(data))
                    frames = data.numel()
                    state["env_steps"] += frames
                    batch["frames"] += frames
                    batch["episodes"] += ended_episodes(data)
                    bar.update(frames)
                if batch["updates_left"] is None and batch["frames"] == batch["target"]:
                    # Updates follow the frames collected (a short last batch gets fewer).
                    filled = len(self.buffer) >= cfg.buffer.batch_size
                    batch["updates_left"] = cfg.optim.updates_per_step * batch["frames"] if filled else 0
                while batch["updates_left"] and not stop.requested:
                    self._record_losses(self.update(self.buffer.sample()))
                    state["updates"] += 1
                    batch["updates_left"] -= 1
                self._timers["train"] += time.perf_counter() - tick
                if batch["updates_left"] != 0:  # stopped while collecting or updating
                    break
                end = state["env_steps"]
                if not batch["recorded"]:
                    last_return = self._record_episodes(batch["episodes"])
                    if last_return is not None:
                        postfix["ret"] = round(last_return, 1)
                        bar.set_postfix(postfix, refresh=False)
                    if crosses(batch["start"] - prefill_steps, end - prefill_steps, cfg.logger.every):
                        elapsed = max(self._timers["train"] - window[0], 1e-9)
                        sps = (end - window[1]) / elapsed
                        self._flush_losses(end, sps, (state["updates"] - window[2]) / elapsed)
                        window = (self._timers["train"], end, state["updates"])
                    batch["recorded"] = True
                if crosses(batch["start"], end, cfg.eval.every) and end < cfg.total_steps:
                    mean = self._evaluate_unless_stopped()
                    if mean is None:  # the resumed run evaluates again
                        break
                    postfix["eval"] = round(mean, 1)
                    bar.set_postfix(postfix, refresh=False)
                state["batch"] = None
                self.save_checkpoint()
                if self.schedule.finished or state["target_reached_at"] is not None:
                    break
            self._collector_state = self._get_collector_state()  # for the final checkpoint
        finally:
            if collector is not None:
                collector.shutdown()
                self._collector = None
        # No final eval for a stopped run (the resumed one does it), nor after the eval that
        # reached the target (it is the final one).
        if not stop.requested and state["target_reached_at"] is None:
            mean = self._evaluate_unless_stopped()
            if mean is not None:
                postfix["eval"] = round(mean, 1)
                bar.set_postfix(postfix)
        bar.close()
        self.save_checkpoint(force=True)
        return "interrupted" if stop.requested else "completed"

    def close(self) -> None:
        self.eval_env.close()
        if self.film is not None:
            self.film.close()
        self.logger.close()


def start(cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> Trainer:
    """A :class:`Trainer` for ``cfg`` in ``run_dir``, ready to run; the caller holds the run's lock.

    Nothing in ``run_dir`` changes until the trainer is built (and, for a resume, the checkpoint
    loaded and verified): then ``config.yaml`` is written and, for a resume, what an interrupted
    save left and the checkpoints newer than the one resumed from are set aside.

    Raises:
        RunDirError: if ``run_dir`` already holds a run and this is not a resume (its metrics
            would be mixed).
    """
    run_dir = Path(run_dir)
    if resume_from is None:
        taken = holds_run(run_dir)
        if taken and not checkpoints_in(run_dir / CHECKPOINT_DIR):
            from sacpipe.resume import nothing_to_resume

            raise RunDirError(f"{nothing_to_resume(run_dir)} ({', '.join(taken)} would be mixed with the new run's)")
        if taken:
            raise RunDirError(
                f"run directory {run_dir} already holds a run ({', '.join(taken)}); "
                f"continue it with resume={run_dir}, or give a new hydra.run.dir"
            )
    else:
        print(
            f"sacpipe: resuming {run_dir} from {resume_from.name} (env step {checkpoint_step(resume_from)})",
            file=sys.stderr,
        )
    trainer = Trainer(cfg, run_dir, resume_from)
    (run_dir / CONFIG_FILE).write_text(OmegaConf.to_yaml(cfg, resolve=True))
    if resume_from is not None:
        for line in remove_stale(resume_from.parent, after_step=checkpoint_step(resume_from)):
            print(f"sacpipe: {line}", file=sys.stderr)
    return trainer


def train(cfg: DictConfig, run_dir: Path, resume_from: Path | None = None) -> dict:
    """Take the run's lock, build a :class:`Trainer` (:func:`start`) and run it to the end.

    Args:
        cfg: the validated config (for a resume: the run's own, see :mod:`sacpipe.resume`).
        run_dir: the run directory.
        resume_from: a verified checkpoint in ``run_dir`` to continue from.

    Raises:
        RunDirError: if another process holds the run, or ``run_dir`` holds a run and this is not a resume.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with RunLock(run_dir):
        return start(cfg, run_dir, resume_from).run()
