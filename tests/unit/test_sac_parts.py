"""SAC's moving parts on tiny fixed inputs: target updates, α tuning, hyperparameter plumbing."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.objectives import SoftUpdate

from sacpipe.config import AutoAlphaConfig, FixedAlphaConfig, NetworkConfig, OptimConfig
from sacpipe.losses import make_loss
from sacpipe.losses.twin_q import TwinQLossConfig
from sacpipe.networks import make_actor
from sacpipe.trainer import Trainer
from sacpipe.update import make_optimizer

from ..conftest import TINY, compose_config

OBS, ACT = 5, 2


def specs():
    return Composite(observation=Unbounded(shape=(OBS,))), Bounded(low=-1.0, high=1.0, shape=(ACT,))


def build(alpha=None, loss_cfg=None):
    torch.manual_seed(0)
    obs_spec, action_spec = specs()
    net = NetworkConfig(hidden_sizes=[16, 16])
    actor = make_actor(net, obs_spec, action_spec)
    loss = make_loss(loss_cfg or TwinQLossConfig(), alpha or AutoAlphaConfig(), net, obs_spec, action_spec, actor)
    return actor, loss


def batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, OBS, generator=g),
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, OBS, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )


def test_soft_update_moves_targets_by_tau():
    _, loss = build()
    tau = 0.1
    updater = SoftUpdate(loss, tau=tau)
    target_before = loss.target_qvalue_network_params.clone()
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    online = loss.qvalue_network_params.detach().clone()
    updater.step()
    expected = target_before.apply(lambda t, o: (1 - tau) * t + tau * o, online)
    for key, value in expected.items(True, True):
        torch.testing.assert_close(loss.target_qvalue_network_params[key], value)


@pytest.mark.parametrize("loss_name", ["twin_q", "value_sac"])  # the target critics, the target V
def test_lerp_soft_update_is_torchrls_soft_update_bit_for_bit(loss_name):
    from sacpipe.losses.value_sac import ValueSACLossConfig
    from sacpipe.update import LerpSoftUpdate

    loss_cfg = TwinQLossConfig() if loss_name == "twin_q" else ValueSACLossConfig()

    def moved(updater_class, steps=5):
        _, loss = build(loss_cfg=loss_cfg)
        updater = updater_class(loss, tau=0.05)
        for step in range(steps):
            with torch.no_grad():
                for source in updater._sources.values():  # every network that has a target
                    for p in source.values(True, True):
                        p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(step)))
            updater.step()
        return loss, updater

    (ours, ours_updater), (theirs, _) = moved(LerpSoftUpdate), moved(SoftUpdate)
    targets = list(ours_updater._targets.keys())
    assert targets == (["target_qvalue_network_params"] if loss_name == "twin_q" else ["target_value_network_params"])
    for name in targets:
        theirs_target, ours_target = getattr(theirs, name), getattr(ours, name)
        assert theirs_target.keys(True, True)
        for key, value in theirs_target.items(True, True):
            assert torch.equal(ours_target[key], value), (name, key)
        online = getattr(ours, name[len("target_") :])
        assert not all(torch.equal(ours_target[key], value) for key, value in online.items(True, True))  # it moved


def test_lerp_soft_update_moves_by_tau_and_refuses_a_target_in_a_graph():
    from sacpipe.update import LerpSoftUpdate

    _, loss = build()
    updater = LerpSoftUpdate(loss, tau=0.25)
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    target = loss.target_qvalue_network_params.detach().clone()
    online = loss.qvalue_network_params.detach().clone()
    updater.step()
    for key, value in target.items(True, True):
        torch.testing.assert_close(loss.target_qvalue_network_params[key], 0.75 * value + 0.25 * online[key])
    next(iter(loss.target_qvalue_network_params.values(True, True))).requires_grad_(True)
    with pytest.raises(RuntimeError, match="part of a graph"):
        updater.step()


@pytest.mark.parametrize("target_entropy, direction", [(50.0, +1), (-50.0, -1)])
def test_auto_alpha_moves_toward_target_entropy(target_entropy, direction):
    # Entropy below target (target 50): α must grow to push exploration up; above target: shrink.
    _, loss = build(alpha=AutoAlphaConfig(init=1.0, lr=0.05))
    loss.target_entropy.fill_(target_entropy)  # 50: above any policy's here, which the config refuses
    opt = torch.optim.Adam([loss.log_alpha], lr=0.05)
    alpha_before = loss.log_alpha.exp().item()
    for _ in range(5):
        out = loss(batch())
        opt.zero_grad()
        out["loss_alpha"].backward()
        opt.step()
    alpha_after = loss.log_alpha.exp().item()
    assert (alpha_after - alpha_before) * direction > 0.1


def test_fixed_alpha_never_moves_and_gets_no_parameter_group():
    _, loss = build(alpha=FixedAlphaConfig(value=0.3))
    opt = make_optimizer(OptimConfig(), FixedAlphaConfig(value=0.3), loss)
    assert [g["name"] for g in opt.param_groups] == ["actor", "critic"]
    for _ in range(3):
        out = loss(batch())
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
    assert loss.log_alpha.exp().item() == pytest.approx(0.3)


def test_optimizer_groups_cover_exactly_the_trained_parameters():
    _, loss = build()
    opt = make_optimizer(OptimConfig(actor_lr=1e-3, critic_lr=2e-3), AutoAlphaConfig(lr=5e-3), loss)
    groups = {g["name"]: g for g in opt.param_groups}
    assert {k: g["lr"] for k, g in groups.items()} == {"actor": 1e-3, "critic": 2e-3, "alpha": 5e-3}
    in_groups = {id(p) for g in opt.param_groups for p in g["params"]}
    trainable = {id(p) for p in loss.parameters() if p.requires_grad}
    assert in_groups == trainable  # nothing trained twice, nothing forgotten, no target params


def test_every_hyperparameter_reaches_its_object(tmp_path):
    cfg = compose_config(
        [
            "env=inverted_pendulum",
            *TINY,
            "optim.actor_lr=0.0011",
            "optim.critic_lr=0.0022",
            "alpha.lr=0.0033",
            "alpha.init=0.44",
            "alpha.target_entropy=-0.55",
            "loss.tau=0.066",
            "loss.gamma=0.977",
            "buffer.size=1234",
            "buffer.batch_size=77",
            "network.hidden_sizes=[24,12]",
            "network.activation=tanh",
            "logger=none",
        ]
    )
    trainer = Trainer(cfg, tmp_path)
    try:
        lrs = {g["name"]: g["lr"] for g in trainer.updater.optimizer.param_groups}
        assert lrs == {"actor": 0.0011, "critic": 0.0022, "alpha": 0.0033}
        assert trainer.loss.log_alpha.exp().item() == pytest.approx(0.44)
        assert trainer.loss.target_entropy.item() == pytest.approx(-0.55)
        assert 1 - trainer.updater.target_updater.eps == pytest.approx(0.066)  # SoftUpdate stores eps = 1 - tau
        assert trainer.loss.gamma.item() == pytest.approx(0.977)
        assert trainer.buffer._storage.max_size == 1234
        assert trainer.buffer._batch_size == 77
        linears = [m for m in trainer.actor.modules() if isinstance(m, torch.nn.Linear)]
        assert [m.out_features for m in linears] == [24, 12, 2]  # 2 = loc + scale of the 1-d action
        assert any(isinstance(m, torch.nn.Tanh) for m in trainer.actor.modules())
        assert trainer.loss.loss_function == "l2"
    finally:
        trainer.close()


@pytest.mark.parametrize("loss_name", ["twin_q", "twin_q_torchrl"])
def test_a_target_entropy_no_policy_within_the_bounds_reaches_is_refused(loss_name):
    from sacpipe.config import ConfigError
    from sacpipe.losses.registry import losses

    loss_cfg = losses()[loss_name].config()  # bounds [-1, 1]^2: a uniform policy's entropy is 2 log 2
    with pytest.raises(ConfigError, match=r"alpha.target_entropy=1.4 is not allowed: below 1.386"):
        build(alpha=AutoAlphaConfig(target_entropy=1.4), loss_cfg=loss_cfg)
    obs_spec, _ = specs()  # bounds [-0.1, 0.1]^2: a uniform policy's entropy, 2 log 0.2 = -3.2, is below -dim(A)
    narrow = Bounded(low=-0.1, high=0.1, shape=(ACT,))
    net = NetworkConfig(hidden_sizes=[16, 16])
    actor = make_actor(net, obs_spec, narrow)
    with pytest.raises(ConfigError, match=r"alpha.target_entropy=None is not allowed: below -3.219.*-dim\(A\) = -2"):
        make_loss(loss_cfg, AutoAlphaConfig(target_entropy=None), net, obs_spec, narrow, actor)


def test_default_target_entropy_is_minus_action_dim():
    _, loss = build(alpha=AutoAlphaConfig(target_entropy=None))
    assert loss.target_entropy.item() == -ACT


def test_value_sac_hyperparameters_reach_their_objects(tmp_path):
    cfg = compose_config(
        [
            "env=inverted_pendulum",
            *TINY,
            "loss=value_sac",
            "loss.gamma=0.955",
            "loss.tau=0.077",
            "optim.critic_lr=0.0021",
            "alpha=fixed",
            "alpha.value=0.25",
            "logger=none",
        ]
    )
    trainer = Trainer(cfg, tmp_path)
    try:
        assert trainer.loss.gamma.item() == pytest.approx(0.955)
        assert 1 - trainer.updater.target_updater.eps == pytest.approx(0.077)
        lrs = {g["name"]: g["lr"] for g in trainer.updater.optimizer.param_groups}
        assert lrs == {"actor": 1e-3, "critic": 0.0021, "value": 0.0021}  # actor: the default; fixed α: no α group
        assert trainer.loss.alpha.item() == pytest.approx(0.25)
    finally:
        trainer.close()


def test_evaluation_keeps_the_envs_own_episode_length(tmp_path):
    from sacpipe.envs import step_counter

    cfg = compose_config(
        ["env=halfcheetah", *TINY, "logger=none", "schedule.sessions=[{episodes:2,max_episode_steps:20}]"]
    )
    trainer = Trainer(cfg, tmp_path)
    try:
        assert trainer.schedule.current.episode_length == 20
        assert step_counter(trainer.evaluator.env).max_steps == trainer.evaluator.max_steps == 1000
    finally:
        trainer.close()


def test_reset_adam_state_is_a_fresh_state_in_the_same_tensors():
    from sacpipe.update import reset_adam_state

    torch.manual_seed(0)
    grads = [torch.randn(3) for _ in range(6)]
    ref, kept = torch.zeros(3, requires_grad=True), torch.zeros(3, requires_grad=True)
    opts = [torch.optim.Adam([p], lr=0.1, fused=True) for p in (ref, kept)]
    for g in grads[:3]:
        for p, opt in zip((ref, kept), opts, strict=True):
            p.grad = g.clone()
            opt.step()
    tensors = [id(t) for t in opts[1].state[kept].values()]
    opts[0].state.pop(ref)  # a new state, the reference
    reset_adam_state(opts[1], kept)
    assert [id(t) for t in opts[1].state[kept].values()] == tensors  # the very tensors, zeroed
    for g in grads[3:]:
        for p, opt in zip((ref, kept), opts, strict=True):
            p.grad = g.clone()
            opt.step()
    assert torch.equal(ref, kept)
    reset_adam_state(opts[1], torch.zeros(1))  # a tensor without state: nothing to do
