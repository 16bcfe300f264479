"""Deterministic evaluation: the policy acts with the squashed mean, tanh(loc) mapped to the bounds."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type


class EvaluationStopped(Exception):
    """A stop was requested during an evaluation: it is cut short and its returns are not given
    (a partial mean must never pass for a full evaluation)."""


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy: TensorDictModuleBase,
    episodes: int,
    max_steps: int,
    callback: Callable | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> list[float]:
    """Run ``episodes`` deterministic episodes one after another on ``env``.

    Args:
        env: a dedicated evaluation env (never the collector's).
        policy: the actor.
        episodes: how many episodes.
        max_steps: the env's episode limit (rollouts stop there at the latest).
        callback: called as ``callback(env, td)`` after each step (e.g. to grab video frames).
        should_stop: asked after each step; when it says so the evaluation ends at once (a stop
            signal must not wait for 30 HalfCheetah episodes, ~50 s here).

    Returns:
        The undiscounted return of each episode.

    Raises:
        EvaluationStopped: if ``should_stop`` asked for a stop.
    """

    def after_step(env: EnvBase, td) -> None:
        if should_stop is not None and should_stop():
            raise EvaluationStopped
        if callback is not None:
            callback(env, td)

    returns = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True, callback=after_step)
            returns.append(rollout["next", "reward"].sum().item())
    return returns


def reached_target(cfg: DictConfig, eval_return: float | None) -> bool:
    """Whether an eval return reaches ``eval.target_return`` (never when there is none)."""
    target = cfg.eval.get("target_return")
    return target is not None and eval_return is not None and eval_return >= target
