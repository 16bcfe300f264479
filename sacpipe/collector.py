"""A lean single-env collector: the gymnasium env stepped directly, the actor's plain module acting.

TorchRL's ``Collector`` around ``GymWrapper`` with ``DoubleToFloat``/``StepCounter``/``RewardSum``
and a ``ProbabilisticActor`` costs ~1 ms per env step on this project's CPU, against ~0.07 ms
for the raw MuJoCo step (docs/BENCHMARKS.md): at one update per step that is a sixth of the
step budget of a fast update. :class:`StepCollector` does the same job on plain tensors and
yields TensorDicts with the keys and semantics of TorchRL's rollouts, so everything downstream
(replay buffer, episode records) is unchanged; ``collector.kind=torchrl`` switches back to
TorchRL's ``Collector``.

Semantics, as with the TorchRL transforms: observations cast to float32; ``step_count`` counts
the steps of the current episode and a time limit of ``max_steps`` sets ``truncated`` (never
``terminated``); ``done = terminated | truncated``; ``episode_reward`` is the running return;
the env resets after ``done``, its first reset seeded with ``seed``. The action is
``squash(loc + scale · ε)`` with ε from torch's global RNG (the policy's stochastic mode).
"""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor, nn

from sacpipe.config import EnvConfig
from sacpipe.envs import quiet_mujoco_deprecations, set_sim_state, sim_state
from sacpipe.networks import TanhSquash


class StepCollector:
    """Collect ``total_frames`` env steps in batches of ``frames_per_batch`` with the current policy.

    Args:
        env_cfg: the ``env`` node (gymnasium id and kwargs).
        policy: observation ``[1, obs_dim]`` → ``(loc, scale)``; the very module being trained.
        squash: the squashing onto the action bounds.
        seed: the env's first reset seed.
        frames_per_batch: env steps per yielded batch.
        total_frames: env steps in all.
        time_limit: the gymnasium ``TimeLimit`` the env is built with, and the first ``max_steps``.

    ``max_steps``, the episode time limit, may be changed between batches (training sessions).
        device: the policy's device; batches are returned there.
    """

    def __init__(
        self,
        env_cfg: EnvConfig,
        policy: nn.Module,
        squash: TanhSquash,
        *,
        seed: int,
        frames_per_batch: int,
        total_frames: int,
        time_limit: int,
        device: torch.device,
    ) -> None:
        quiet_mujoco_deprecations()
        self.env = gym.make(env_cfg.id, max_episode_steps=time_limit, **dict(env_cfg.kwargs))
        self.policy, self.device = policy, torch.device(device)
        self.squash = squash.to(self.device)
        self.frames_per_batch, self.total_frames = frames_per_batch, total_frames
        self.max_steps = time_limit
        self._seed = seed
        self._obs: np.ndarray | None = None
        self._step_count = 0
        self._return = 0.0

    def _reset(self, seed: int | None = None) -> None:
        self._obs, _ = self.env.reset(seed=seed)
        self._step_count, self._return = 0, 0.0

    @torch.no_grad()
    def _act(self, obs: Tensor) -> Tensor:
        loc, scale = self.policy(obs.to(self.device).unsqueeze(0))
        return self.squash(loc + scale * torch.randn_like(loc))[0]

    def __iter__(self) -> Iterator[TensorDict]:
        if self._obs is None:
            self._reset(self._seed)
        obs_dim = self.env.observation_space.shape[0]
        act_dim = self.env.action_space.shape[0]
        collected = 0
        while collected < self.total_frames:
            n = min(self.frames_per_batch, self.total_frames - collected)
            obs = torch.empty(n, obs_dim)
            next_obs = torch.empty(n, obs_dim)
            actions = torch.empty(n, act_dim)
            rewards = torch.empty(n, 1)
            terminated = torch.empty(n, 1, dtype=torch.bool)
            truncated = torch.empty(n, 1, dtype=torch.bool)
            episode_reward = torch.empty(n, 1)
            step_count = torch.empty(n, 1, dtype=torch.int64)
            for i in range(n):
                obs[i] = torch.from_numpy(self._obs)
                action = self._act(obs[i]).cpu()
                actions[i] = action
                next_o, reward, term, trunc, _ = self.env.step(action.numpy())
                self._step_count += 1
                self._return += float(reward)
                trunc = bool(trunc) or self._step_count >= self.max_steps
                next_obs[i] = torch.from_numpy(next_o)
                rewards[i, 0] = float(reward)
                terminated[i, 0], truncated[i, 0] = bool(term), trunc
                episode_reward[i, 0], step_count[i, 0] = self._return, self._step_count
                if term or trunc:
                    self._reset()
                else:
                    self._obs = next_o
            collected += n
            done = terminated | truncated
            yield TensorDict(
                {
                    "observation": obs,
                    "action": actions,
                    "next": {
                        "observation": next_obs,
                        "reward": rewards,
                        "done": done,
                        "terminated": terminated,
                        "truncated": truncated,
                        "episode_reward": episode_reward,
                        "step_count": step_count,
                    },
                },
                batch_size=[n],
                device=self.device if self.device.type != "cpu" else None,
            )

    def state_dict(self) -> dict:
        """The episode in progress (observation, counters, the env's physics and RNG), for an
        exact resume; ``env`` is None for an env whose state cannot be set (the episode then
        restarts on resume)."""
        running = self._obs is not None
        return {
            "observation": torch.from_numpy(np.array(self._obs)) if running else None,
            "step_count": self._step_count,
            "return": self._return,
            "max_steps": self.max_steps,
            "env": sim_state(self.env) if running else None,
        }

    def load_state_dict(self, state: dict) -> None:
        self.max_steps = int(state["max_steps"])
        self._seed = None  # never replay the first reset's seed
        if state["env"] is None or state["observation"] is None:
            self._obs = None  # a new episode (the trainer says so when one was in progress)
            return
        self.env.reset()  # the wrappers' order checks; the state below replaces what it drew
        set_sim_state(self.env, state["env"])
        self._obs = state["observation"].numpy().copy()
        self._step_count, self._return = int(state["step_count"]), float(state["return"])

    def shutdown(self) -> None:
        self.env.close()
