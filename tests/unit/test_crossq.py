"""loss=crossq: its batch renorm against TorchRL's and the formula, where the norms sit, each network's
mode in each pass, the running statistics, no targets, the policy delay, the optimizer settings,
and the differences from TorchRL's ``CrossQLoss`` that made sacpipe write its own."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torchrl.modules import BatchRenorm1d

from sacpipe.config import AutoAlphaConfig, ConfigError, NetworkConfig, OptimConfig
from sacpipe.losses import make_loss, make_policy
from sacpipe.losses.crossq import CrossQLossConfig, RenormConfig
from sacpipe.losses.crossq.networks import BatchRenorm, RenormEnsembleMLP
from sacpipe.update import Update
from sacpipe.validation import validate

from ..conftest import compose_config
from .test_sac_parts import batch, specs

F, B = 3, 16


def renorms(module: nn.Module) -> list[BatchRenorm]:
    return [m for m in module.modules() if isinstance(m, BatchRenorm)]


def build(warmup_steps: int = 100_000, policy_delay: int = 3, **loss_kwargs):
    torch.manual_seed(0)
    obs_spec, action_spec = specs()
    net = NetworkConfig(hidden_sizes=[16, 16])
    cfg = CrossQLossConfig(
        critic_hidden_sizes=[24, 24],
        policy_delay=policy_delay,
        renorm=RenormConfig(warmup_steps=warmup_steps),
        **loss_kwargs,
    )
    actor = make_policy(cfg, net, obs_spec, action_spec)
    loss = make_loss(cfg, AutoAlphaConfig(), net, obs_spec, action_spec, actor)
    return actor, loss


def update_for(loss) -> Update:
    return Update(loss, OptimConfig(fused=False), AutoAlphaConfig(), tau=None, device=torch.device("cpu"))


# --------------------------------------------------------------------------- the batch renorm


def skewed_stats(norm: nn.Module, tracked: int) -> torch.Tensor:
    """Running statistics far from a batch's, so that r and d are clipped: returns that batch."""
    with torch.no_grad():
        norm.running_mean.fill_(2.0)
        norm.running_var.fill_(100.0)  # running σ 10: the batch's σ ≈ 1 gives r clipped at 1/3
        norm.num_batches_tracked.fill_(tracked)
    return torch.randn(B, F, generator=torch.Generator().manual_seed(3))


def renorm_formula(x, mean, var, eps, max_r=3.0, max_d=5.0):
    """Ioffe (2017): (x − μ_B)/σ_B · r + d, r and d clipped, with σ = √(var + ε)."""
    mu, sd = x.mean(0), (x.var(0, unbiased=False) + eps).sqrt()
    run_sd = (var + eps).sqrt()
    r = (sd / run_sd).clamp(1 / max_r, max_r)
    d = ((mu - mean) / run_sd).clamp(-max_d, max_d)
    return (x - mu) / sd * r + d


def test_torchrl_renorm_flips_sign_at_twice_its_warmup_and_sacpipes_holds_the_formula():
    warmup = 5
    theirs = BatchRenorm1d(F, warmup_steps=warmup, eps=1e-3)
    ours = BatchRenorm(F, warmup_steps=warmup)
    x = skewed_stats(theirs, 2 * warmup)
    skewed_stats(ours, 2 * warmup)
    expected = renorm_formula(x, torch.full((F,), 2.0), torch.full((F,), 100.0), eps=1e-3)
    torch.testing.assert_close(ours(x), expected)
    # TorchRL: factor 10 // 5 = 2, so r = 1 + (1/3 − 1)·2 = −1/3: the normalized batch is mirrored
    out = theirs(x)
    assert not torch.allclose(out, expected, atol=1e-3)
    mirrored = torch.corrcoef(torch.stack([out[:, 0], x[:, 0]]))[0, 1]
    assert mirrored < -0.99
    assert int(theirs.num_batches_tracked) == 2 * warmup + 1  # its clamp_max does not cap the count


def test_renorm_is_batch_norm_before_its_warmup_then_renorm_from_it_on():
    ours = BatchRenorm(F, warmup_steps=5)
    x = skewed_stats(ours, 4)
    plain = (x - x.mean(0)) / (x.var(0, unbiased=False) + 1e-3).sqrt()
    torch.testing.assert_close(ours(x), plain)  # pass 5 (4 tracked): still batch norm
    skewed_stats(ours, 5)
    expected = renorm_formula(x, torch.full((F,), 2.0), torch.full((F,), 100.0), eps=1e-3)
    torch.testing.assert_close(ours(x), expected)


def test_renorm_defaults_are_the_authors_not_torchrls():
    ours, theirs = BatchRenorm(F), BatchRenorm1d(F)
    assert (ours.eps, ours.momentum, ours.max_r, ours.max_d, ours.warmup_steps) == (1e-3, 0.01, 3.0, 5.0, 100_000)
    assert theirs.eps == 1e-5 and theirs.warmup_steps == 10_000
    assert RenormConfig() == RenormConfig(momentum=0.01, eps=1e-3, max_r=3.0, max_d=5.0, warmup_steps=100_000)


def test_renorm_tracks_in_train_mode_only_and_eval_uses_the_running_statistics():
    norm = BatchRenorm(F, momentum=0.1)
    x = torch.randn(B, F) * 3 + 1
    norm(x)
    torch.testing.assert_close(norm.running_mean, 0.1 * x.mean(0))
    torch.testing.assert_close(norm.running_var, 0.9 + 0.1 * x.var(0, unbiased=True))
    assert int(norm.num_batches_tracked) == 1
    norm.eval()
    before = norm.running_mean.clone()
    y = norm(x[0])  # one observation, as the collector passes it
    torch.testing.assert_close(y, (x[0] - before) / (norm.running_var + 1e-3).sqrt())
    assert torch.equal(norm.running_mean, before) and int(norm.num_batches_tracked) == 1


def test_an_ensembles_renorm_keeps_statistics_per_member():
    norm = BatchRenorm(F, members=2, momentum=1.0)
    x = torch.stack([torch.randn(B, F), 5 + torch.randn(B, F)])  # [N, B, F]
    out = norm(x)
    assert norm.running_mean.shape == (2, 1, F)
    torch.testing.assert_close(norm.running_mean[:, 0], x.mean(1))
    torch.testing.assert_close(out.mean(1), torch.zeros(2, F), atol=1e-5, rtol=0)


# --------------------------------------------------------------------------- where the norms sit


def test_the_norms_sit_on_the_input_and_after_each_activation_in_actor_and_critics():
    actor, loss = build()
    body = actor.module[0].module[0]
    kinds = [type(m).__name__ for m in body]
    assert kinds == ["BatchRenorm", "Linear", "ReLU", "BatchRenorm", "Linear", "ReLU", "BatchRenorm", "Linear"]
    assert [m.num_features for m in body if isinstance(m, BatchRenorm)] == [5, 16, 16]  # OBS = 5
    critics = loss.q_ensemble
    assert isinstance(critics, RenormEnsembleMLP)
    assert [n.num_features for n in critics.norms] == [5 + 2, 24, 24]
    assert critics.weight_0.shape == (2, 7, 24)  # loss.critic_hidden_sizes sets the critics' width


def test_the_running_statistics_are_in_the_loss_state_dict_and_shared_with_the_modules():
    _, loss = build()
    state = loss.state_dict()
    names = [k for k in state if "running_mean" in k or "num_batches_tracked" in k]
    assert any(k.startswith("qvalue_network_params") for k in names)
    assert any(k.startswith("actor_network_params") for k in names)
    update_for(loss)(batch(), 2)
    state = loss.state_dict()
    assert all(int(state[k]) == 1 for k in state if k.endswith("num_batches_tracked"))


def test_after_a_conversion_the_statistics_a_pass_moves_are_the_ones_the_loss_saves():
    # .to() (another device or dtype) gives each buffer a new tensor in the module and in the loss's
    # parameter TensorDict: the loss links them again, or a checkpoint would hold a stale copy.
    _, loss = build()
    loss.to(torch.float64)
    data = batch(n=B).apply(lambda t: t.double() if t.is_floating_point() else t)
    s, a, r = data["observation"], data["action"], data["next", "reward"].squeeze(-1)
    loss.critic_loss(s, a, r, data["next", "observation"], torch.ones(B, dtype=torch.float64))
    saved = loss.state_dict()["qvalue_network_params.module.norms.0.running_mean"]
    assert saved.dtype == torch.float64 and saved.abs().sum() > 0
    assert torch.equal(saved, loss.q_ensemble.norms[0].running_mean)


# --------------------------------------------------------------------------- the passes


def record_modes(loss):
    """Every renorm's (owner, training, rows) at each call, in call order."""
    calls = []
    for owner, module in (("actor", loss.actor_network), ("critic", loss.qvalue_network)):
        for norm in renorms(module)[:1]:  # the input norm: one record per pass
            norm.register_forward_pre_hook(
                lambda m, args, owner=owner: calls.append(
                    (owner, m.training, args[0].shape[-2] if args[0].dim() > 1 else 1)
                )
            )
    return calls


def test_each_network_is_in_its_mode_in_each_pass():
    _, loss = build()
    calls = record_modes(loss)
    update_for(loss)(batch(n=B), 2)  # the 3rd update: critics, then actor and α
    assert calls == [
        ("actor", False, B),  # a' ~ π(·|s') with the running statistics
        ("critic", True, 2 * B),  # one joint pass over (s, a) and (s', a')
        ("actor", True, B),  # the actor's loss
        ("critic", False, B),  # the critics evaluate ã with their running statistics
    ]
    assert not loss.actor_network.training and not loss.qvalue_network.training  # collection and evaluation: eval


def test_the_joint_pass_normalizes_over_both_halves_and_only_it_moves_the_critics_statistics():
    _, loss = build()
    data = batch(n=B)
    critic_norms, actor_norms = renorms(loss.qvalue_network), renorms(loss.actor_network)
    s, a = data["observation"], data["action"]
    torch.manual_seed(11)
    with torch.no_grad():
        a_next, _ = loss.policy_sample(data["next", "observation"])
    update = update_for(loss)
    torch.manual_seed(11)  # the update draws the same a'
    update(data, 0)  # critics only
    joint = torch.cat([torch.cat([s, a], -1), torch.cat([data["next", "observation"], a_next], -1)])
    # The input norm's running mean moved toward the mean of all 2B rows: not (s, a)'s alone.
    torch.testing.assert_close(critic_norms[0].running_mean[0, 0], 0.01 * joint.mean(0), rtol=1e-4, atol=1e-6)
    assert [int(n.num_batches_tracked) for n in critic_norms] == [1, 1, 1]
    assert [int(n.num_batches_tracked) for n in actor_norms] == [0, 0, 0]  # a' in eval mode: not tracked
    update(data, 1)
    update(data, 2)  # the actor's stage: its norms track, the critics' only through their own pass
    assert [int(n.num_batches_tracked) for n in critic_norms] == [3, 3, 3]
    assert [int(n.num_batches_tracked) for n in actor_norms] == [1, 1, 1]


def test_the_critics_regress_on_a_target_from_the_same_joint_pass_under_stop_gradient():
    _, loss = build()
    data = batch(n=B)
    s, a, r = data["observation"], data["action"], data["next", "reward"].squeeze(-1)
    s_next, not_term = data["next", "observation"], (~data["next", "terminated"]).squeeze(-1).float()
    torch.manual_seed(5)
    out = loss.critic_loss(s, a, r, s_next, not_term)
    torch.manual_seed(5)
    with torch.no_grad():
        a_next, log_pi_next = loss.policy_sample(s_next)
    x = torch.cat([torch.cat([s, a], -1), torch.cat([s_next, a_next], -1)])
    q = []
    params = loss.q_ensemble
    for i in range(2):  # each member written out: batch norm over the 2B rows (before the warmup), ReLU, linear
        h = x
        for j in range(3):
            h = (h - h.mean(0)) / (h.var(0, unbiased=False) + 1e-3).sqrt()
            h = h @ getattr(params, f"weight_{j}")[i] + getattr(params, f"bias_{j}")[i, 0]
            if j < 2:
                h = torch.relu(h)
        q.append(h.squeeze(-1))
    q = torch.stack(q)
    alpha = loss.log_alpha.exp().detach()
    y = r + 0.99 * not_term * (q[:, B:].min(0).values - alpha * log_pi_next)
    expected = (0.5 * (q[:, :B] - y) ** 2).mean(-1).sum()  # l2 with the papers' ½, summed over critics
    torch.testing.assert_close(out["loss_qvalue"], expected, rtol=1e-5, atol=1e-5)
    out["loss_qvalue"].backward()
    # y carries no gradient: the next half reaches θ only through the batch statistics. Undo the
    # stop-gradient and the gradient changes.
    g_sg = params.weight_2.grad.clone()
    params.weight_2.grad = None
    y_live = r + 0.99 * not_term * (q[:, B:].min(0).values - alpha * log_pi_next)
    (0.5 * (q[:, :B] - y_live) ** 2).mean(-1).sum().backward()
    assert not torch.allclose(g_sg, params.weight_2.grad)


def test_no_target_networks_and_no_target_update():
    _, loss = build()
    assert not loss.has_targets
    assert not [k for k in loss.state_dict() if k.startswith("target_") and k != "target_entropy"]
    update = update_for(loss)
    assert update.target_updater is None
    with pytest.raises(ValueError, match="tau"):
        Update(build_twin_q(), OptimConfig(), AutoAlphaConfig(), tau=None, device=torch.device("cpu"))


def build_twin_q():
    from sacpipe.networks import make_actor

    obs_spec, action_spec = specs()
    net = NetworkConfig(hidden_sizes=[8])
    from sacpipe.losses.twin_q import TwinQLossConfig

    return make_loss(
        TwinQLossConfig(), AutoAlphaConfig(), net, obs_spec, action_spec, make_actor(net, obs_spec, action_spec)
    )


def test_the_actor_and_alpha_are_updated_every_third_update_after_the_critics():
    _, loss = build()
    update = update_for(loss)
    data = batch(n=B)
    changed = []
    for index in range(6):
        actor = [p.clone() for p in loss.optimizer_groups()["actor"][0]]
        critic = [p.clone() for p in loss.optimizer_groups()["critic"][0]]
        log_alpha = loss.log_alpha.detach().clone()
        out = update(data, index)
        moved_actor = any(
            not torch.equal(a, p) for a, p in zip(actor, loss.optimizer_groups()["actor"][0], strict=True)
        )
        moved_critic = any(
            not torch.equal(c, p) for c, p in zip(critic, loss.optimizer_groups()["critic"][0], strict=True)
        )
        changed.append(
            (moved_actor, not torch.equal(log_alpha, loss.log_alpha.detach()), moved_critic, "loss_actor" in out)
        )
    assert changed == [(False, False, True, False), (False, False, True, False), (True, True, True, True)] * 2


def test_the_actor_loss_sees_the_critics_just_stepped_and_does_not_train_them():
    _, loss = build()
    update = update_for(loss)
    data = batch(n=B)
    critic = loss.optimizer_groups()["critic"][0]
    seen = {}
    original = loss.actor_and_alpha_loss

    def spy(s):
        seen["critic"] = [p.clone() for p in critic]
        return original(s)

    loss.actor_and_alpha_loss = spy
    before = [p.clone() for p in critic]
    update(data, 2)
    after = [p.clone() for p in critic]
    assert all(
        torch.equal(x, y) for x, y in zip(seen["critic"], after, strict=True)
    )  # stepped before the actor's stage
    assert not all(torch.equal(x, y) for x, y in zip(before, after, strict=True))


def test_adam_betas_and_the_learning_rates_are_the_authors():
    _, loss = build()
    update = Update(
        loss, OptimConfig(actor_lr=2e-3, critic_lr=3e-3), AutoAlphaConfig(), tau=None, device=torch.device("cpu")
    )
    groups = {g["name"]: g for g in update.optimizer.param_groups}
    betas = {name: g["betas"] for name, g in groups.items()}
    assert betas == {"actor": (0.5, 0.999), "critic": (0.5, 0.999), "alpha": (0.9, 0.999)}  # α's: SBX's optax.adam
    assert (groups["actor"]["lr"], groups["critic"]["lr"], groups["alpha"]["lr"]) == (2e-3, 3e-3, 2e-3)
    # the renorm statistics are no optimizer's
    trained = {id(p) for g in groups.values() for p in g["params"]}
    assert not any(id(n.running_mean) in trained for n in renorms(loss))
    assert loss.loss_function == "l2"


def test_the_yaml_is_the_authors_settings_and_the_width_is_one_override():
    cfg = compose_config(["loss=crossq"])
    assert cfg.loss.policy_delay == 3 and list(cfg.loss.adam_betas) == [0.5, 0.999]
    assert cfg.loss.loss_function == "l2" and "tau" not in cfg.loss
    assert dict(cfg.loss.renorm) == {"momentum": 0.01, "eps": 1e-3, "max_r": 3.0, "max_d": 5.0, "warmup_steps": 100000}
    assert cfg.optim.actor_lr == cfg.optim.critic_lr == 1e-3 and cfg.alpha.init == 1.0
    assert list(compose_config(["loss=crossq", "loss.critic_hidden_sizes=[2048,2048]"]).loss.critic_hidden_sizes) == [
        2048,
        2048,
    ]


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("alpha.lr=0.001", "alpha.lr"),
        ("loss.policy_delay=0", "loss.policy_delay"),
        ("loss.critic_hidden_sizes=[]", "loss.critic_hidden_sizes"),
        ("loss.adam_betas=[0.5]", "loss.adam_betas"),
        ("loss.renorm.eps=0", "loss.renorm.eps"),
        ("loss.renorm.max_r=0.5", "loss.renorm.max_r"),
        ("loss.renorm.momentum=0", "loss.renorm.momentum"),
    ],
)
def test_crossq_values_it_cannot_run_with_are_refused_by_name(override: str, key: str):
    with pytest.raises(ConfigError) as err:
        validate(compose_config(["loss=crossq", override]))
    assert err.value.key == key


# --------------------------------------------------------------------------- against TorchRL's CrossQLoss


def torchrl_crossq():
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import CrossQLoss

    _, action_spec = specs()
    body = nn.Sequential(BatchRenorm1d(5), nn.Linear(5, 4), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(body, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
    )
    qvalue = ValueOperator(MLP(in_features=7, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
    loss = CrossQLoss(actor, qvalue, action_spec=action_spec)
    loss.make_value_estimator(gamma=0.99)
    return loss, body[0]


def test_torchrls_crossq_loss_has_no_delay_smooth_l1_and_samples_a_next_in_the_actors_mode():
    loss, actor_norm = torchrl_crossq()
    assert loss.loss_function == "smooth_l1"
    data = batch(n=B)
    out = loss(data)
    assert {"loss_qvalue", "loss_actor", "loss_alpha"} <= set(out.keys())  # every call: no policy delay
    # its actor was left in train mode (a module's default): a' updated the actor's statistics
    assert int(actor_norm.num_batches_tracked) >= 1
    _, ours = build()
    stages = list(ours.stages(data, actor_due=False))
    losses = [sorted(k for k in s.keys() if k.startswith("loss_")) for s in stages]  # noqa: SIM118 (TensorDicts)
    assert losses == [["loss_qvalue"]]
    assert [int(n.num_batches_tracked) for n in renorms(ours.actor_network)] == [0, 0, 0]
