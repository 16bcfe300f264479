"""Deterministic evaluation: the policy acts with the squashed mean, tanh(loc) mapped to the bounds.

:class:`Evaluator` is a run's evaluation: its own env (and, with ``eval.video``, a render env),
seeded apart from training, whose RNG state is checkpointed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sacpipe.config import EnvConfig, EvalConfig
from sacpipe.envs import episode_limit, gym_of, make_env, rng_state, set_rng_state, with_episode_limit
from sacpipe.signals import EvaluationStopped

EVAL_SEED_OFFSET = 1_000_003  # the eval env's seed: the run's seed plus this (apart from the collector's)
FILM_SEED_OFFSET = 2_000_003


class Episode(NamedTuple):
    """One evaluation episode: its undiscounted return and its length in env steps."""

    ret: float
    length: int


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    episodes: int,
    max_steps: int,
    should_stop: Callable[[], bool] | None = None,
) -> list[Episode]:
    """Run ``episodes`` deterministic episodes one after another on ``env``.

    Args:
        env: a dedicated evaluation env (never the collector's).
        policy: the actor.
        episodes: how many episodes.
        max_steps: the env's episode limit (rollouts stop there at the latest).
        should_stop: asked after each step but an episode's last (TorchRL's ``rollout`` calls its
            callback so: steps are counted from the returned lengths); when it says so the evaluation
            ends at once (a stop signal must not wait for 30 HalfCheetah episodes, ~50 s here).

    Returns:
        Each episode's return and length.

    Raises:
        EvaluationStopped: if ``should_stop`` asked for a stop.
    """

    def after_step(env: EnvBase, td) -> None:
        if should_stop is not None and should_stop():
            raise EvaluationStopped

    played = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True, callback=after_step)
            played.append(Episode(rollout["next", "reward"].sum().item(), rollout.shape[-1]))
    return played


def eval_env_config(env: EnvConfig, cfg: EvalConfig, steps: int | None = None) -> EnvConfig:
    """The ``env`` node the evaluation (and its films) plays on: the run's, with episodes of
    ``eval.max_episode_steps`` steps where that is set, whatever length training uses; ``steps``,
    where given, instead (``python -m sacpipe.evaluate max_episode_steps=``)."""
    steps = cfg.max_episode_steps if steps is None else steps
    if steps is None:
        return env
    return with_episode_limit(env, steps)


def reached_target(cfg: DictConfig, eval_return: float | None) -> bool:
    """Whether an eval return reaches ``eval.target_return`` (never when there is none)."""
    target = cfg.eval.get("target_return")
    return target is not None and eval_return is not None and eval_return >= target


class Evaluator:
    """A run's deterministic evaluation on a dedicated env, and its films (``eval.video``).

    Args:
        env: the ``env`` node; ``cfg``: the ``eval`` node.
        seed: the run's seed (the envs take it plus an offset of their own).
        device: the actor's device; the eval env hands its tensors there.
    """

    def __init__(self, env: EnvConfig, cfg: EvalConfig, *, seed: int, device: torch.device) -> None:
        self.cfg = cfg
        env = eval_env_config(env, cfg)
        self.env = make_env(env, seed=seed + EVAL_SEED_OFFSET, device=str(device))
        self.max_steps = episode_limit(env)  # never a session's length: evaluations compare across sessions
        self.film = None  # a render env of its own, made (and checked to render) before training
        if cfg.video:
            from sacpipe.video import EpisodeFilm  # moviepy and a GL context only when asked for

            self.film = EpisodeFilm(env, seed=seed + FILM_SEED_OFFSET, device=str(device), max_steps=self.max_steps)
        self.filmed_at: int | None = None  # the env step of the last film

    def returns(self, actor: TensorDictModuleBase, should_stop: Callable[[], bool]) -> tuple[float, float] | None:
        """Mean and (population) std of ``eval.episodes`` deterministic returns, or None when a
        stop cut the evaluation short: the env's RNG is then put back, so that the resumed run
        evaluates as this one would have."""
        rng = rng_state(gym_of(self.env))
        try:
            played = evaluate_policy(self.env, actor, self.cfg.episodes, self.max_steps, should_stop=should_stop)
            returns = torch.tensor([episode.ret for episode in played])
        except EvaluationStopped:
            set_rng_state(gym_of(self.env), rng)
            return None
        return returns.mean().item(), returns.std(unbiased=False).item()

    def film_due(self, step: int) -> bool:
        """Whether the evaluation at ``step`` is one that ``eval.video_every`` films."""
        return self.film is not None and (step // self.cfg.every) % self.cfg.video_every == 0

    def shoot(
        self, actor: TensorDictModuleBase, step: int, run_dir: Path, logger, should_stop
    ) -> tuple[str, float] | None:
        """One deterministic episode on film: ``RUN/videos/eval-<env step>.mp4`` and the dashboards'
        ``eval/video``; returns the line to log and the seconds it took, or None when a stop cut it short."""
        from sacpipe.rundir import VIDEO_DIR
        from sacpipe.video import FPS, write_video

        start = time.perf_counter()
        try:
            frames, episode_return = self.film.record(actor, should_stop=should_stop)
        except EvaluationStopped:
            return None
        path = run_dir / VIDEO_DIR / f"eval-{step:012d}.mp4"
        write_video(frames.numpy(), path, FPS)
        logger.log_video("eval/video", frames.permute(0, 3, 1, 2), step, FPS)
        self.filmed_at = step
        return f"video: {path} ({len(frames) - 1} steps, return {episode_return:.1f})", time.perf_counter() - start

    def state_dict(self) -> dict:
        return {"rng": rng_state(gym_of(self.env))}

    def load_state_dict(self, state: dict) -> None:
        set_rng_state(gym_of(self.env), state["rng"])

    def close(self) -> None:
        self.env.close()
        if self.film is not None:
            self.film.close()
