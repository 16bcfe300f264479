"""Data: the replay buffer, the random-policy prefill and the collector.

The buffer is TorchRL's ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` (uniform sampling
with replacement). Only the keys the losses read are stored: the collector's batches also carry
the policy's ``loc``/``scale`` and trajectory ids, which would double the memory of a 1M buffer.
"""

from __future__ import annotations

from functools import partial

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor

from sacpipe.collector import StepCollector
from sacpipe.config import BufferConfig, CollectorConfig, EnvConfig, PrefillConfig
from sacpipe.envs import make_env, step_counter
from sacpipe.networks import TanhSquash, policy_net

TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def transitions(data: TensorDictBase) -> TensorDictBase:
    """The part of a rollout that the replay buffer keeps."""
    return data.select(*TRANSITION_KEYS)


def make_replay_buffer(cfg: BufferConfig, device: torch.device) -> TensorDictReplayBuffer:
    """Replay memory D of ``cfg.size`` transitions, sampled in minibatches of ``cfg.batch_size``."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.size, device=device),
        batch_size=cfg.batch_size,
    )


def prefill(buffer: TensorDictReplayBuffer, env: EnvBase, cfg: PrefillConfig, max_steps: int) -> tuple[int, int]:
    """Store uniformly random episodes before training (the study's sec. 4.2: 50 × 500 steps).

    Each episode runs until the env ends it or ``cfg.steps`` steps have passed. Actions are
    drawn uniformly from the action spec's box (``env.rollout`` without a policy).

    Args:
        buffer: the replay buffer to fill.
        env: a dedicated env (its state is consumed).
        cfg: episodes and the step cap per episode.
        max_steps: the run's env-step budget; prefill never exceeds it.

    Returns:
        ``(env_steps, episodes)`` taken by the prefill.
    """
    steps = episodes = 0
    while episodes < cfg.episodes and steps < max_steps:
        rollout = env.rollout(min(cfg.steps, max_steps - steps), break_when_any_done=True)
        buffer.extend(transitions(rollout))
        steps += rollout.numel()
        episodes += 1
    return steps, episodes


def make_collector(
    cfg: CollectorConfig,
    env_cfg: EnvConfig,
    policy: ProbabilisticActor,
    *,
    seed: int,
    total_frames: int,
    time_limit: int,
    device: torch.device,
) -> StepCollector | Collector:
    """The training collector, acting with the stochastic policy: ``cfg.kind`` is ``lean``
    (:class:`~sacpipe.collector.StepCollector`) or ``torchrl`` (TorchRL's ``Collector``).

    Both hold the very ``policy`` module that the loss trains (same device), so no weight
    synchronisation is needed between updates. Episodes run to ``time_limit`` until a training
    session sets ``collector_episode_limit(collector).max_steps``.

    Args:
        cfg: the ``collector`` node.
        env_cfg: the ``env`` node.
        policy: the actor.
        seed: the collector env's seed.
        total_frames: env steps to collect.
        time_limit: the longest episode any session asks for (the env is built with it).
        device: the policy's device.
    """
    if cfg.kind == "lean":
        space = policy.spec["action"].space
        return StepCollector(
            env_cfg,
            policy_net(policy),
            TanhSquash(space.low, space.high),
            seed=seed,
            frames_per_batch=cfg.frames_per_batch,
            total_frames=total_frames,
            time_limit=time_limit,
            device=device,
        )
    env_cfg = OmegaConf.merge(env_cfg, {"max_episode_steps": time_limit})
    return Collector(
        partial(make_env, env_cfg, seed=seed),
        policy,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=total_frames,
        env_device="cpu",
        policy_device=device,
        storing_device=device,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,  # the actor needs no env transform
    )


def collector_episode_limit(collector: StepCollector | Collector):
    """The object whose ``max_steps`` is the collector's episode length (sessions set it)."""
    return collector if isinstance(collector, StepCollector) else step_counter(collector.env)
