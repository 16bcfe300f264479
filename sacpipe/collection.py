"""A run's data collection: the random prefill, the collector acting with the policy, the episode
it has in progress (checkpointed), and the episode length each training session sets."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from functools import partial

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import StepCounter
from torchrl.modules import ProbabilisticActor

from sacpipe.collector import StepCollector
from sacpipe.data import collector_episode_limit, make_collector, prefill, prefill_complete
from sacpipe.envs import gym_of, make_env, rng_state, set_rng_state
from sacpipe.records import RunState


class Collection:
    """Prefill and collection for one run (``cfg``: the whole config; ``actor``: the trained policy).

    The collector's state (the lean collector's episode in progress: env physics, RNG,
    observation) is a checkpoint component (:meth:`state_dict`); a resumed run applies it to the
    collector it makes (:meth:`start`), so the episode goes on where it stopped.
    """

    def __init__(
        self, cfg: DictConfig, actor: ProbabilisticActor, buffer: TensorDictReplayBuffer, device: torch.device
    ) -> None:
        self.cfg, self.actor, self.buffer, self.device = cfg, actor, buffer, device
        self.env_factory = partial(make_env, cfg.env, device="cpu")  # prefill and collection step on the CPU
        self.collector: StepCollector | None = None
        self._saved: dict = {}  # restored, applied once the collector exists; kept once it is shut down
        self._episode_limit: StepCounter | StepCollector | None = None  # whose max_steps sessions set

    def prefill(self, state: RunState, should_stop: Callable[[], bool]) -> bool:
        """Fill the buffer with random-policy episodes, or go on with a prefill that a stop cut
        short; returns whether the prefill is complete. A stop is honoured between episodes. While
        the prefill is unfinished, its env's RNG is kept in the run state (``prefill_rng``), so
        that a resumed prefill draws the episodes an uninterrupted one would have."""
        cfg = self.cfg
        t0 = time.perf_counter()
        rng = state.prefill_rng
        env = self.env_factory(seed=cfg.seed if rng is None else None)
        if rng is not None:
            set_rng_state(gym_of(env), rng)
        steps, episodes = prefill(
            self.buffer,
            env,
            cfg.prefill,
            cfg.total_steps,
            done=(state.prefill_steps, state.prefill_episodes),
            should_stop=should_stop,
        )
        complete = prefill_complete(cfg.prefill, steps, episodes, cfg.total_steps)
        state.prefill_rng = None if complete else rng_state(gym_of(env))
        env.close()
        state.prefill_steps, state.prefill_episodes, state.env_steps = steps, episodes, steps
        state.timers["prefill"] += time.perf_counter() - t0
        return complete

    def start(self, remaining: int, longest_episode: int) -> Iterator[TensorDictBase]:
        """The collector for the run's ``remaining`` env steps (its episodes admit ``longest_episode``
        steps until a session sets its own), with a checkpoint's episode in progress applied."""
        collector = make_collector(
            self.cfg.collector,
            self.cfg.env,
            self.actor,
            seed=self.cfg.seed + 1,
            total_frames=remaining,
            time_limit=longest_episode,
            device=self.device,
        )
        self.collector = collector
        self._episode_limit = collector_episode_limit(collector)
        if self._saved:
            if isinstance(collector, StepCollector):
                collector.load_state_dict(self._saved)
            restarted = not isinstance(collector, StepCollector) or self._saved.get("env") is None
            if restarted and self._saved.get("observation") is not None:
                print(
                    "sacpipe: the episode in progress at the checkpoint restarts (this env or collector "
                    "cannot restore it), so the resumed run is not step-for-step identical",
                    file=sys.stderr,
                )
        return iter(collector)

    def set_episode_length(self, steps: int) -> None:
        if self._episode_limit is not None:  # None: the run's last steps are collected
            self._episode_limit.max_steps = steps

    def shutdown(self) -> None:
        """Stop the collector, keeping its state for the final checkpoint."""
        if self.collector is not None:
            self._saved = self.state_dict()
            self.collector.shutdown()
            self.collector = None

    def state_dict(self) -> dict:
        """The live collector's episode in progress; once it is shut down (the final checkpoint),
        or before it exists (a resume), the state kept from then."""
        return self.collector.state_dict() if isinstance(self.collector, StepCollector) else self._saved

    def load_state_dict(self, state: dict) -> None:
        self._saved = dict(state)
