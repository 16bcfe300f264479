"""loss=twin_q term by term against SAC v2's equations written out in plain torch."""

from __future__ import annotations

import math

import pytest
import torch

from sacpipe.config import AutoAlphaConfig, NetworkConfig, OptimConfig
from sacpipe.losses import make_loss
from sacpipe.losses.twin_q import TwinQLossConfig
from sacpipe.networks import EnsembleMLP, make_actor
from sacpipe.update import make_optimizer

from .test_sac_parts import specs
from .test_squashing import eq12_log_prob, squash
from .test_value_sac import TOLERANCES, fixed_batch, mlp

GAMMA, ALPHA, SEED = 0.9, 0.5, 7


def build(loss_cfg=None, net=None):
    torch.manual_seed(0)
    obs_spec, action_spec = specs()
    net = net or NetworkConfig(hidden_sizes=[16, 16])
    actor = make_actor(net, obs_spec, action_spec)
    loss = make_loss(
        loss_cfg or TwinQLossConfig(gamma=GAMMA), AutoAlphaConfig(init=ALPHA), net, obs_spec, action_spec, actor
    )
    with torch.no_grad():  # targets unlike the online critics, so that a swap would show
        for p in loss.target_qvalue_network_params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))
    return loss


def loc_scale(loss, observation):
    with torch.no_grad():
        out = loss.actor_network.module[0](loss_td(observation))
    return out["loc"], out["scale"]


def loss_td(observation):
    from tensordict import TensorDict

    return TensorDict({"observation": observation}, batch_size=observation.shape[:1])


def transcription(loss, data):
    s, a = data["observation"], data["action"]
    s_next, r = data["next", "observation"], data["next", "reward"].squeeze(-1)
    term = data["next", "terminated"].squeeze(-1).float()
    low, high = -torch.ones(s.shape[0], 2), torch.ones(s.shape[0], 2)
    loc_n, scale_n = loc_scale(loss, s_next)
    loc, scale = loc_scale(loss, s)
    torch.manual_seed(SEED)  # the loss draws ε' for s' first, then ε for s
    u_n = loc_n + scale_n * torch.randn_like(loc_n)
    u = loc + scale * torch.randn_like(loc)
    alpha = math.exp(loss.log_alpha.item())
    q, q_target = loss.qvalue_network_params, loss.target_qvalue_network_params

    a_next = squash(u_n, low, high)
    log_pi_next = eq12_log_prob(u_n, loc_n, scale_n, low, high)
    min_q_next = torch.minimum(*[mlp(torch.cat([s_next, a_next], -1), q_target, i) for i in range(2)])
    y = r + GAMMA * (1 - term) * (min_q_next - alpha * log_pi_next)
    loss_q = sum((0.5 * (mlp(torch.cat([s, a], -1), q, i) - y) ** 2).mean() for i in range(2))

    a_pi, log_pi = squash(u, low, high), eq12_log_prob(u, loc, scale, low, high)
    min_q_pi = torch.minimum(*[mlp(torch.cat([s, a_pi], -1), q, i) for i in range(2)])
    loss_actor = (alpha * log_pi - min_q_pi).mean()
    loss_alpha = -(loss.log_alpha.item() * (log_pi + loss.target_entropy)).mean()
    return {"loss_qvalue": loss_q, "loss_actor": loss_actor, "loss_alpha": loss_alpha, "entropy": -log_pi.mean()}


def test_each_term_is_its_equation():
    loss = build(net=NetworkConfig(hidden_sizes=[16, 16]))
    data = fixed_batch()
    expected = transcription(loss, data)
    torch.manual_seed(SEED)
    out = loss(data)
    for key, value in expected.items():
        torch.testing.assert_close(out[key], value, **TOLERANCES, msg=key)
    assert {k for k in out.keys() if k.startswith("loss_")} == {"loss_qvalue", "loss_actor", "loss_alpha"}  # noqa: SIM118
    for diag in ("alpha", "entropy", "state_action_value"):
        assert not out[diag].requires_grad


@pytest.mark.parametrize("term, owner", [("loss_qvalue", "critic"), ("loss_actor", "actor"), ("loss_alpha", "alpha")])
def test_each_loss_reaches_only_its_own_parameters(term, owner):
    loss = build()
    out = loss(fixed_batch())
    for name, (params, _) in loss.optimizer_groups().items():
        grads = torch.autograd.grad(out[term], params, retain_graph=True, allow_unused=True)
        reached = any(g is not None and g.abs().sum() > 0 for g in grads)
        assert reached == (name == owner), f"{term} {'reaches' if reached else 'misses'} {name}"


def test_optimizer_step_never_touches_the_target_critics():
    loss = build()
    opt = make_optimizer(OptimConfig(actor_lr=1e-2, critic_lr=1e-2), AutoAlphaConfig(lr=1e-2), loss)
    before = loss.target_qvalue_network_params.clone()
    online_before = loss.qvalue_network_params.detach().clone()
    for _ in range(3):
        out = loss(fixed_batch())
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
    assert (loss.target_qvalue_network_params == before).all()
    assert not (loss.qvalue_network_params.detach() == online_before).all()


def test_ensemble_members_are_independent_mlps():
    torch.manual_seed(0)
    ens = EnsembleMLP(3, 4, 1, [8, 8])
    x = torch.randn(5, 4)
    out = ens(x)  # [B, N]
    assert out.shape == (5, 3)
    for i in range(3):
        h = x
        for j in range(3):
            h = h @ getattr(ens, f"weight_{j}")[i] + getattr(ens, f"bias_{j}")[i, 0]
            h = torch.relu(h) if j < 2 else h
        torch.testing.assert_close(out[:, i], h.squeeze(-1))
    assert not torch.allclose(out[:, 0], out[:, 1])  # independently initialised
