"""Envs and data: termination and truncation stay apart; prefill; what the buffer stores."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from sacpipe.config import AutoAlphaConfig, BufferConfig, EnvConfig, PrefillConfig
from sacpipe.data import TRANSITION_KEYS, make_replay_buffer, prefill
from sacpipe.envs import episode_limit, make_env

from .test_sac_parts import batch, build


def test_time_limit_truncates_without_terminating():
    env = make_env(EnvConfig(name="hc", id="HalfCheetah-v5", max_episode_steps=7), seed=0)
    rollout = env.rollout(20, break_when_any_done=True)
    env.close()
    assert rollout.numel() == 7
    last = rollout[-1]["next"]
    assert last["truncated"].item() and last["done"].item() and not last["terminated"].item()
    assert not rollout["next", "done"][:-1].any()


def test_falling_pole_terminates():
    env = make_env(EnvConfig(name="ip", id="InvertedPendulum-v5"), seed=0)
    torch.manual_seed(0)
    rollout = env.rollout(1000, break_when_any_done=True)  # random actions drop the pole fast
    env.close()
    assert rollout.numel() < 100
    assert rollout[-1]["next", "terminated"].item() and not rollout[-1]["next", "truncated"].item()


def test_episode_limit_defaults_to_the_envs_own():
    assert episode_limit(EnvConfig(name="hc", id="HalfCheetah-v5")) == 1000
    assert episode_limit(EnvConfig(name="hc", id="HalfCheetah-v5", max_episode_steps=30)) == 30


def test_evaluation_plays_training_episodes_unless_given_its_own_length():
    from sacpipe.config import EvalConfig
    from sacpipe.evaluation import eval_env_config

    short = EnvConfig(name="hc", id="HalfCheetah-v5", max_episode_steps=30)
    assert episode_limit(eval_env_config(short, EvalConfig())) == 30
    assert episode_limit(eval_env_config(EnvConfig(name="hc", id="HalfCheetah-v5"), EvalConfig())) == 1000
    longer = eval_env_config(short, EvalConfig(max_episode_steps=1000))
    assert episode_limit(longer) == 1000 and longer.id == short.id and short.max_episode_steps == 30
    # python -m sacpipe.evaluate max_episode_steps=120: instead of the run's own
    assert episode_limit(eval_env_config(short, EvalConfig(max_episode_steps=1000), 120)) == 120


def test_bootstrap_on_truncation_not_on_termination():
    # The Q target is r + γ(1 − terminated)·V(s'): a truncated step keeps γV(s'), a terminal one drops it.
    _, loss = build(alpha=AutoAlphaConfig())
    data = batch(n=4)
    data["next", "done"] = torch.ones(4, 1, dtype=torch.bool)
    data["next", "terminated"] = torch.tensor([[True], [True], [False], [False]])
    torch.manual_seed(0)
    _, _, r, s_next, not_terminated = loss.read_batch(data)
    target = loss.qvalue_target(r, s_next, not_terminated)
    reward = data["next", "reward"].squeeze(-1)
    torch.testing.assert_close(target[:2], reward[:2])
    assert (target[2:] - reward[2:]).abs().min() > 1e-4


def test_prefill_stores_capped_random_episodes():
    env = make_env(EnvConfig(name="hc", id="HalfCheetah-v5"), seed=0)
    buffer = make_replay_buffer(BufferConfig(size=1000, batch_size=8), torch.device("cpu"))
    steps, episodes = prefill(buffer, env, PrefillConfig(episodes=3, steps=20), max_steps=10_000)
    assert (steps, episodes) == (60, 3) and len(buffer) == 60
    stored = buffer.sample()
    assert set(stored.exclude("index").keys(True, True)) == set(TRANSITION_KEYS)  # no loc/scale, ids
    actions = buffer[:60]["action"]
    assert actions.min() < -0.8 and actions.max() > 0.8  # uniform over [-1, 1], not a narrow policy
    # An episode cut at prefill.steps ends as a time limit's truncation, not as one 60-step episode.
    rows = buffer[:60]["next"]
    ends = [19, 39, 59]
    assert rows["truncated"].squeeze(-1).nonzero().squeeze(-1).tolist() == ends
    assert rows["done"].squeeze(-1).nonzero().squeeze(-1).tolist() == ends and not rows["terminated"].any()

    # The run's budget caps prefill too.
    buffer2 = make_replay_buffer(BufferConfig(size=1000, batch_size=8), torch.device("cpu"))
    assert prefill(buffer2, env, PrefillConfig(episodes=50, steps=500), max_steps=30) == (30, 1)
    env.close()


def test_prefill_counts_steps_where_random_episodes_fall_early():
    """A random Hopper falls within a few dozen steps: the default prefill (min_steps null) goes on
    until it holds episodes x steps env steps; min_steps=0 takes exactly ``episodes`` episodes."""
    env = make_env(EnvConfig(name="hopper", id="Hopper-v5"), seed=0)
    buffer = make_replay_buffer(BufferConfig(size=5000, batch_size=8), torch.device("cpu"))
    steps, episodes = prefill(buffer, env, PrefillConfig(episodes=3, steps=200), max_steps=10_000)
    assert 600 <= steps < 800 and episodes > 3 and len(buffer) == steps  # last episode not cut
    assert buffer[:steps]["next", "terminated"].sum() == episodes  # every random episode fell
    counted = make_replay_buffer(BufferConfig(size=5000, batch_size=8), torch.device("cpu"))
    steps, episodes = prefill(counted, env, PrefillConfig(episodes=3, steps=200, min_steps=0), max_steps=10_000)
    assert episodes == 3 and steps < 200
    floor = make_replay_buffer(BufferConfig(size=5000, batch_size=8), torch.device("cpu"))
    steps, episodes = prefill(floor, env, PrefillConfig(episodes=0, steps=200, min_steps=300), max_steps=10_000)
    assert 300 <= steps < 500
    env.close()


def transitions_of(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": torch.randn(n, 2, generator=g),
            "next": {
                "observation": torch.randn(n, 3, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.rand(n, 1, generator=g) < 0.2,
                "terminated": torch.rand(n, 1, generator=g) < 0.1,
                "truncated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def assert_same_batch(ours, theirs):
    assert set(ours.keys(True, True)) == set(theirs.keys(True, True))  # "index" included
    assert ours.batch_size == theirs.batch_size
    assert ours.device == theirs.device and ours.get("next").device == theirs.get("next").device
    for key in theirs.keys(True, True):
        assert ours.get(key).dtype == theirs.get(key).dtype
        assert torch.equal(ours.get(key), theirs.get(key)), key


@pytest.mark.parametrize("stored", [40, 100, 173])  # part-filled, just full, wrapped around
def test_lean_sample_draws_the_rows_torchrls_sample_draws(stored):
    ours = make_replay_buffer(BufferConfig(size=100, batch_size=32), torch.device("cpu"))
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=32)
    data = transitions_of(stored)
    for start in range(0, stored, 1 if stored < 50 else 20):  # single rows and chunks, as training and prefill write
        chunk = data[start : start + (1 if stored < 50 else 20)]
        ours.extend(chunk.clone())
        theirs.extend(chunk.clone())
    for seed in range(3):
        torch.manual_seed(seed)
        mine = ours.sample()
        after_mine = torch.rand(4)
        torch.manual_seed(seed)
        assert_same_batch(mine, theirs.sample())
        assert torch.equal(after_mine, torch.rand(4))  # the same random numbers consumed
    # TorchRL's own path, for what the lean one does not do
    torch.manual_seed(0)
    mine, _info = ours.sample(return_info=True)
    torch.manual_seed(0)
    assert_same_batch(mine, theirs.sample())
    with pytest.warns(UserWarning, match="conflicting batch_sizes"):  # TorchRL's sample says it
        assert ours.sample(8).batch_size == torch.Size([8])


def test_lean_sample_follows_a_refilled_storage():
    """A checkpoint's load empties the buffer and extends it again: the batch comes from the new rows."""
    buffer = make_replay_buffer(BufferConfig(size=50, batch_size=16), torch.device("cpu"))
    buffer.extend(transitions_of(30, seed=1))
    buffer.sample()
    buffer.empty()
    fresh = transitions_of(30, seed=2)
    buffer.extend(fresh)
    batch = buffer.sample()
    rows = batch["index"]
    assert torch.equal(batch["observation"], fresh["observation"][rows])
    assert torch.equal(batch["next", "reward"], fresh["next", "reward"][rows])


def test_lean_sample_reads_a_key_added_after_the_first_rows():
    ours = make_replay_buffer(BufferConfig(size=40, batch_size=8), torch.device("cpu"))
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(40), batch_size=8)
    for buffer in (ours, theirs):
        buffer.extend(transitions_of(10))
        buffer.sample()
        more = transitions_of(10, seed=1)
        more["next", "cost"] = torch.ones(10, 1)  # a key the storage did not hold
        more["weight"] = torch.full((10,), 2.0)
        buffer.extend(more)
    torch.manual_seed(0)
    mine = ours.sample()
    torch.manual_seed(0)
    assert_same_batch(mine, theirs.sample())
    assert ("next", "cost") in mine.keys(True, True) and "weight" in mine


def test_lean_sample_gives_way_to_a_sampler_set_later():
    from torchrl.data import SamplerWithoutReplacement

    ours = make_replay_buffer(BufferConfig(size=40, batch_size=8), torch.device("cpu"))
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(40), batch_size=8)
    for buffer in (ours, theirs):
        buffer.extend(transitions_of(40))
        buffer.set_sampler(SamplerWithoutReplacement())
    torch.manual_seed(0)
    drawn = torch.cat([ours.sample()["index"] for _ in range(5)])
    assert drawn.unique().numel() == drawn.numel()  # without replacement: the sampler's, not a uniform draw
    torch.manual_seed(0)
    assert torch.equal(drawn, torch.cat([theirs.sample()["index"] for _ in range(5)]))


@pytest.mark.parametrize("part", ["sampler", "transform", "storage"])
def test_lean_sample_refuses_a_buffer_it_would_sample_wrongly(part):
    from torchrl.data import LazyMemmapStorage, SamplerWithoutReplacement
    from torchrl.envs import RewardScaling

    from sacpipe.data import ReplayBuffer

    kwargs = {
        "sampler": {"sampler": SamplerWithoutReplacement()},
        "transform": {"transform": RewardScaling(0.0, 2.0)},
        "storage": {},
    }[part]
    storage = LazyMemmapStorage(10) if part == "storage" else LazyTensorStorage(10)
    with pytest.raises(TypeError, match="lean sample"):
        ReplayBuffer(storage=storage, batch_size=4, **kwargs)


def test_lean_extend_leaves_the_buffer_as_torchrls_extend_does():
    """Single rows (training) and chunks (prefill, a checkpoint's refill), around the ring and back."""
    ours = make_replay_buffer(BufferConfig(size=50, batch_size=8), torch.device("cpu"))
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(50), batch_size=8)
    data = transitions_of(200, seed=4)
    start = 0
    for size in [7, 1, 1, 30, 1, 12, 1, 1, 48, 3, 1, 50, 1]:
        chunk = data[start : start + size]
        start += size
        mine, given = chunk.clone(), chunk.clone()
        index = ours.extend(mine)
        assert torch.equal(index, theirs.extend(given))
        assert set(mine.keys(True, True)) == set(given.keys(True, True))  # the caller's rows left as they were
        assert len(ours) == len(theirs)
        assert ours._writer.state_dict() == theirs._writer.state_dict()
        assert ours._storage._last_cursor is not None and torch.equal(
            torch.as_tensor(ours._storage._last_cursor), torch.as_tensor(theirs._storage._last_cursor)
        )
        filled = len(theirs)
        for key in theirs._storage._storage.keys(True, True):
            assert torch.equal(ours._storage._storage.get(key)[:filled], theirs._storage._storage.get(key)[:filled]), (
                key
            )
    torch.manual_seed(0)
    mine = ours.sample()
    torch.manual_seed(0)
    assert_same_batch(mine, theirs.sample())


def test_lean_extend_gives_rows_with_other_keys_to_torchrl():
    ours = make_replay_buffer(BufferConfig(size=20, batch_size=4), torch.device("cpu"))
    theirs = TensorDictReplayBuffer(storage=LazyTensorStorage(20), batch_size=4)
    lacking = transitions_of(3, seed=1).exclude(("next", "truncated"))
    extra = transitions_of(3, seed=2)
    extra["extra"] = torch.ones(3)
    for buffer in (ours, theirs):
        buffer.extend(transitions_of(5))
        buffer.extend(lacking.clone())  # TorchRL writes what the rows have
        buffer.extend(extra.clone())  # and adds a key the storage lacks
        buffer.extend(transitions_of(1, seed=3))
    assert ours._writer.state_dict() == theirs._writer.state_dict() and len(ours) == len(theirs) == 12
    stored, expected = ours._storage._storage, theirs._storage._storage
    assert set(stored.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        rows = [i for i in range(12) if not (key == ("next", "truncated") and 5 <= i < 8)]  # never written
        assert torch.equal(stored.get(key)[rows], expected.get(key)[rows]), key
    assert torch.equal(stored["extra"][8:11], torch.ones(3))
