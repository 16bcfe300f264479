"""The lean collector: the same keys and episode semantics as TorchRL's Collector and transforms."""

from __future__ import annotations

import torch
from torchrl.data import Bounded, Composite, Unbounded

from sacpipe.collector import StepCollector
from sacpipe.config import CollectorConfig, EnvConfig, NetworkConfig
from sacpipe.data import TRANSITION_KEYS, collector_episode_limit, make_collector
from sacpipe.networks import TanhSquash, make_actor, policy_net

HC = EnvConfig(name="hc", id="HalfCheetah-v5")
IP = EnvConfig(name="ip", id="InvertedPendulum-v5")


def actor_for(obs_dim, act_dim):
    torch.manual_seed(0)
    spec = Bounded(low=-1.0, high=1.0, shape=(act_dim,))
    return make_actor(NetworkConfig(hidden_sizes=[16]), Composite(observation=Unbounded(shape=(obs_dim,))), spec)


def lean(env_cfg, actor, *, frames, per_batch, max_steps, time_limit=1000, seed=0):
    space = actor.spec["action"].space
    collector = StepCollector(
        env_cfg,
        policy_net(actor),
        TanhSquash(space.low, space.high),
        seed=seed,
        frames_per_batch=per_batch,
        total_frames=frames,
        time_limit=time_limit,
        device=torch.device("cpu"),
    )
    assert collector.max_steps == time_limit  # until a session sets it
    collector.max_steps = max_steps
    return collector


def test_time_limit_truncates_and_episode_stats_add_up():
    collector = lean(HC, actor_for(17, 6), frames=25, per_batch=5, max_steps=10)
    batches = list(collector)
    collector.shutdown()
    assert [b.numel() for b in batches] == [5] * 5
    data = torch.cat(batches)
    assert set(TRANSITION_KEYS) <= set(data.keys(True, True))
    nxt = data["next"]
    assert nxt["step_count"].squeeze(-1).tolist() == [*range(1, 11), *range(1, 11), *range(1, 6)]
    assert nxt["truncated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [9, 19]
    assert not nxt["terminated"].any() and (nxt["done"] == nxt["truncated"]).all()
    torch.testing.assert_close(nxt["episode_reward"][9, 0], nxt["reward"][:10].sum())
    # consecutive steps chain: s' of one step is s of the next, except across a reset
    chained = (data["observation"][1:] == nxt["observation"][:-1]).all(-1)
    assert chained.tolist() == [i not in (9, 19) for i in range(24)]
    assert data["observation"].dtype == torch.float32 and (data["action"].abs() <= 1).all()


def test_fall_terminates_and_sessions_change_the_episode_length():
    collector = lean(IP, actor_for(4, 1), frames=400, per_batch=50, max_steps=1000)
    before, after = [], []
    for i, data in enumerate(collector):
        done = data["next", "done"].squeeze(-1)
        (before if i < 4 else after).extend(data["next", "step_count"][done].squeeze(-1).tolist())
        if i == 0:
            assert data["next", "terminated"].any()  # an untrained policy drops the pole
        if i == 3:
            collector.max_steps = 3  # a new session: short episodes from the next batch on
    collector.shutdown()
    assert max(before) > 3 and after and max(after[1:]) <= 3  # the first one may have begun before


def test_same_seed_same_data_and_the_factory_picks_the_kind():
    def run():
        torch.manual_seed(1)
        c = lean(HC, actor_for(17, 6), frames=20, per_batch=20, max_steps=1000)
        out = next(iter(c))
        c.shutdown()
        return out

    a, b = run(), run()
    assert (a == b).all()
    actor = actor_for(17, 6)
    for kind in ("lean", "torchrl"):
        c = make_collector(
            CollectorConfig(kind=kind, frames_per_batch=4),
            HC,
            actor,
            seed=0,
            total_frames=8,
            time_limit=1000,
            device=torch.device("cpu"),
        )
        assert collector_episode_limit(c).max_steps == 1000  # the time limit until a session sets it
        collector_episode_limit(c).max_steps = 3
        data = torch.cat(list(c))
        c.shutdown()
        assert data["next", "step_count"].squeeze(-1).tolist() == [1, 2, 3, 1, 2, 3, 1, 2], kind
        assert set(TRANSITION_KEYS) <= set(data.keys(True, True))
