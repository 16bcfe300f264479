"""Episode ends on real Hopper-v5 transitions, as a run stores them: a fall is a termination,
never bootstrapped; a time limit is a truncation, bootstrapped; through either collector."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sacpipe.evaluation import evaluate_policy
from sacpipe.trainer import Trainer

from ..conftest import compose_config

# No prefill: every stored transition comes from the training collector. A freshly initialised
# policy makes Hopper fall within a few dozen steps; a 50-step limit cuts the episodes that stand longer.
HOPPER = [
    "experiment=hopper",
    "env.max_episode_steps=50",
    "total_steps=600",
    "prefill.episodes=0",
    "prefill.min_steps=0",
    "buffer.batch_size=32",
    "buffer.size=1000",
    "network.hidden_sizes=[32,32]",
    "eval.episodes=1",
    "checkpoint.every=100000",
    "logger=none",
    "progress=false",
    "threads=1",
]


def stored_targets(trainer: Trainer):
    """The stored transitions' ends and the loss's regression targets y for them."""
    data = trainer.buffer[: len(trainer.buffer)]
    _, _, r, s_next, not_terminated = trainer.loss.read_batch(data)
    y = trainer.loss.qvalue_target(r, s_next, not_terminated)
    nxt = data["next"]
    return nxt["terminated"].squeeze(-1), nxt["truncated"].squeeze(-1), r, y


def still_actor(trainer: Trainer) -> None:
    """Make the policy act ~0 (loc 0, the smallest std): Hopper then stands for 100+ steps."""
    last = [m for m in trainer.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[last.bias.numel() // 2 :] = -30.0  # the std's half: scale_lb


def run_and_read(tmp_path, overrides, *, still=False):
    trainer = Trainer(compose_config([*HOPPER, *overrides]), tmp_path)
    try:
        if still:
            still_actor(trainer)
        assert trainer.run()["status"] == "completed"
        return stored_targets(trainer)
    finally:
        trainer.close()


@pytest.mark.parametrize("kind", ["lean", "torchrl"])
def test_a_fall_is_stored_terminated_and_not_bootstrapped(tmp_path, kind):
    # a freshly initialised policy (std ~1) makes Hopper fall within ~20 steps; updates run as in any run
    terminated, truncated, r, y = run_and_read(tmp_path, [f"collector.kind={kind}"])
    assert len(r) == 600 and terminated.sum() >= 10, terminated.sum()
    assert not (terminated & truncated).any()
    torch.testing.assert_close(y[terminated], r[terminated])  # y = r: nothing of V(s')
    assert ((y - r)[~terminated].abs() > 1e-4).all()  # inside an episode: r + γ V(s')


@pytest.mark.parametrize("kind", ["lean", "torchrl"])
def test_a_time_limit_is_stored_truncated_and_bootstrapped(tmp_path, kind):
    # a policy that stands still outlives the 50-step limit (no updates, so it stays still)
    terminated, truncated, r, y = run_and_read(
        tmp_path, [f"collector.kind={kind}", "optim.updates_per_step=0"], still=True
    )
    assert truncated.nonzero().squeeze(-1).tolist() == list(range(49, 600, 50))
    assert not terminated.any()
    assert ((y - r)[truncated].abs() > 1e-4).all()  # y = r + γ V(s') at the time limit too


def test_an_evaluation_episode_that_falls_counts_its_whole_return(tmp_path):
    cfg = compose_config([*HOPPER[:1], *HOPPER[2:]])  # the env's own 1000-step limit
    trainer = Trainer(cfg, tmp_path)
    try:
        trainer.evaluator.env.set_seed(123)  # TorchRL's GymWrapper resets with it at once
        ((ret, length),) = evaluate_policy(trainer.evaluator.env, trainer.actor, 1, trainer.evaluator.max_steps)
        ((_, cut),) = evaluate_policy(trainer.evaluator.env, trainer.actor, 1, 3)  # stopped at a limit
        # The same episode stepped by hand on gymnasium's Hopper-v5: the same reset, the same actor.
        env = gym.make("Hopper-v5")
        env.reset(seed=123)
        obs, _ = env.reset()
        total, steps, terminated, truncated = 0.0, 0, False, False
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            while not (terminated or truncated):
                td = trainer.actor(TensorDict(observation=torch.as_tensor(obs, dtype=torch.float32)))
                obs, reward, terminated, truncated, _ = env.step(td["action"].double().numpy())
                total, steps = total + reward, steps + 1
        env.close()
    finally:
        trainer.close()
    assert terminated and steps < 1000  # it fell, long before the time limit
    assert ret == pytest.approx(total, rel=1e-5)  # every step's reward up to the fall
    assert length == steps and cut == 3  # the last step counted too
