"""loss=value_sac term by term against the study's eq. 5-9 written out in plain torch."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate

from sacpipe.config import AutoAlphaConfig, FixedAlphaConfig, NetworkConfig, OptimConfig
from sacpipe.losses import make_loss
from sacpipe.losses.value_sac import ValueSACLossConfig
from sacpipe.networks import make_actor
from sacpipe.update import make_optimizer

from .test_sac_parts import ACT, batch, specs
from .test_squashing import eq12_log_prob, squash

GAMMA, ALPHA, SEED = 0.9, 0.5, 123


# The equations hold to float32 precision with fp32 matmuls (the default), to bf16's ~3 digits
# with bf16 hidden layers (the transcriptions compute in fp32 either way).
TOLERANCES = {"rtol": 1e-4, "atol": 1e-5}


def build(alpha_cfg=None, diagnostics=False):
    torch.manual_seed(0)
    obs_spec, action_spec = specs()
    net = NetworkConfig(hidden_sizes=[16, 16])
    actor = make_actor(net, obs_spec, action_spec)
    loss_cfg = ValueSACLossConfig(gamma=GAMMA, diagnostics=diagnostics)
    loss = make_loss(loss_cfg, alpha_cfg or AutoAlphaConfig(init=ALPHA), net, obs_spec, action_spec, actor)
    with torch.no_grad():  # make V_target differ from V (and large), so that γ and swaps show
        for p in loss.target_value_network_params.values(True, True):
            p.add_(0.05 * torch.randn_like(p))
        loss.target_value_network_params["module", "bias_2"].add_(3.0)
    return actor, loss


def fixed_batch():
    data = batch(n=8, seed=1)
    data["next", "terminated"] = torch.tensor([[i % 3 == 0] for i in range(8)])
    data["next", "done"] = data["next", "terminated"].clone()
    return data


def mlp(x: torch.Tensor, params: TensorDict, member: int = 0) -> torch.Tensor:
    """One member of a stacked ReLU MLP (weight_j: [N, in, out], bias_j: [N, 1, out]), in plain torch."""
    params = params["module"]
    depth = len([k for k in params.keys() if k.startswith("weight_")])  # noqa: SIM118 (a TensorDict)
    for j in range(depth):
        x = x @ params[f"weight_{j}"][member] + params[f"bias_{j}"][member, 0]
        if j < depth - 1:
            x = torch.relu(x)
    return x.squeeze(-1)


def policy_noise(loss, data, seed):
    """(u, loc, scale): the actor's pre-tanh sample with the noise ε that seed ``seed`` gives."""
    with torch.no_grad():
        dist_in = loss.actor_network.module[0](data.select("observation").clone())
    loc, scale = dist_in["loc"], dist_in["scale"]
    torch.manual_seed(seed)
    return loc + scale * torch.randn_like(loc), loc, scale


def transcription(loss, data):
    """Eq. 5-9 of the study, with the policy's (loc, scale) and the same noise ε as the loss uses."""
    u, loc, scale = policy_noise(loss, data, SEED)  # ã = f_φ(ε; s), reparameterized
    low, high = -torch.ones(ACT), torch.ones(ACT)
    a_pi = squash(u, low, high)
    log_pi = eq12_log_prob(u, loc, scale, low, high)
    s, a = data["observation"], data["action"]
    s_next, r = data["next", "observation"], data["next", "reward"].squeeze(-1)
    term = data["next", "terminated"].squeeze(-1).float()
    alpha = math.exp(loss.log_alpha.item())
    q_params = loss.qvalue_network_params
    min_q_pi = torch.minimum(*[mlp(torch.cat([s, a_pi], -1), q_params, i) for i in range(2)])

    v = mlp(s, loss.value_network_params)
    eq5 = (0.5 * (v - (min_q_pi - alpha * log_pi)) ** 2).mean()
    q_hat = r + GAMMA * (1 - term) * mlp(s_next, loss.target_value_network_params)  # eq. 7
    eq6 = sum((0.5 * (mlp(torch.cat([s, a], -1), q_params, i) - q_hat) ** 2).mean() for i in range(2))
    eq8 = (alpha * log_pi - min_q_pi).mean()
    eq9 = -(loss.log_alpha.item() * (log_pi + loss.target_entropy)).mean()
    return {"loss_value": eq5, "loss_qvalue": eq6, "loss_actor": eq8, "loss_alpha": eq9, "entropy": -log_pi.mean()}


def diagnostics_transcription(loss, data):
    """What ``loss.diagnostics`` reports, from eq. 5 and 7 written out: the targets, the mean absolute
    errors against them and the policy's mean log-std."""
    u, loc, scale = policy_noise(loss, data, SEED)
    low, high = -torch.ones(ACT), torch.ones(ACT)
    a_pi, log_pi = squash(u, low, high), eq12_log_prob(u, loc, scale, low, high)
    s, a = data["observation"], data["action"]
    s_next, r = data["next", "observation"], data["next", "reward"].squeeze(-1)
    term = data["next", "terminated"].squeeze(-1).float()
    q_params = loss.qvalue_network_params
    min_q_pi = torch.minimum(*[mlp(torch.cat([s, a_pi], -1), q_params, i) for i in range(2)])
    v_target = min_q_pi - math.exp(loss.log_alpha.item()) * log_pi
    v_hat_next = mlp(s_next, loss.target_value_network_params)
    q_hat = r + GAMMA * (1 - term) * v_hat_next
    q = torch.stack([mlp(torch.cat([s, a], -1), q_params, i) for i in range(2)])
    return {
        "value_target": v_target.mean(),
        "value_error": (mlp(s, loss.value_network_params) - v_target).abs().mean(),
        "target_state_value": v_hat_next.mean(),
        "qvalue_target": q_hat.mean(),
        "td_error": (q - q_hat).abs().mean(),
        "policy_log_std": scale.log().mean(),
    }


def test_diagnostics_are_their_equations_and_change_no_loss():
    data = fixed_batch()
    _, plain = build()
    torch.manual_seed(SEED)
    out_plain = plain(data)
    _, loss = build(diagnostics=True)
    torch.manual_seed(SEED)
    out = loss(data)
    for key, value in diagnostics_transcription(loss, data).items():
        torch.testing.assert_close(out[key], value, **TOLERANCES, msg=key)
        assert not out[key].requires_grad
    for key in out_plain.keys():  # noqa: SIM118 (a TensorDict)
        assert torch.equal(out[key], out_plain[key]), key
    assert set(out.keys()) - set(out_plain.keys()) == set(diagnostics_transcription(loss, data))


def test_each_term_is_its_equation():
    _, loss = build()
    data = fixed_batch()
    expected = transcription(loss, data)
    torch.manual_seed(SEED)
    out = loss(data)
    for key, value in expected.items():
        torch.testing.assert_close(out[key], value, **TOLERANCES, msg=key)
    assert out["alpha"].item() == pytest.approx(ALPHA)
    objective = sum(v for k, v in out.items() if k.startswith("loss_"))
    assert {k for k in out.keys() if k.startswith("loss_")} == {  # noqa: SIM118 (a TensorDict)
        "loss_value",
        "loss_qvalue",
        "loss_actor",
        "loss_alpha",
    }
    assert objective.requires_grad
    for diag in ("alpha", "entropy", "state_value", "state_action_value"):
        assert not out[diag].requires_grad


def _groups(loss):
    return {
        "psi": list(loss.value_network_params.values(True, True)),
        "theta": list(loss.qvalue_network_params.values(True, True)),
        "phi": list(loss.actor_network_params.values(True, True)),
        "alpha": [loss.log_alpha],
    }


@pytest.mark.parametrize(
    "term, owner",
    [("loss_value", "psi"), ("loss_qvalue", "theta"), ("loss_actor", "phi"), ("loss_alpha", "alpha")],
)
def test_each_loss_reaches_only_its_own_parameters(term, owner):
    _, loss = build()
    out = loss(fixed_batch())
    for name, params in _groups(loss).items():
        grads = torch.autograd.grad(out[term], params, retain_graph=True, allow_unused=True)
        reached = any(g is not None and g.abs().sum() > 0 for g in grads)
        assert reached == (name == owner), f"{term} {'reaches' if reached else 'misses'} {name}"


def test_target_value_moves_only_through_the_soft_update():
    _, loss = build()
    tau = 0.2
    updater = SoftUpdate(loss, tau=tau)
    opt = make_optimizer(OptimConfig(actor_lr=1e-2, critic_lr=1e-2), AutoAlphaConfig(lr=1e-2), loss)
    assert [g["name"] for g in opt.param_groups] == ["actor", "critic", "value", "alpha"]
    target_before = loss.target_value_network_params.clone()
    for _ in range(3):
        out = loss(fixed_batch())
        opt.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        opt.step()
    assert (loss.target_value_network_params == target_before).all()  # optimizer never touches V_target
    online = loss.value_network_params.detach().clone()
    assert not (online == target_before).all()
    updater.step()
    expected = target_before.apply(lambda t, o: (1 - tau) * t + tau * o, online)
    for key, value in expected.items(True, True):
        torch.testing.assert_close(loss.target_value_network_params[key], value)


def test_fixed_alpha_has_no_gradient_and_stays():
    _, loss = build(FixedAlphaConfig(value=1.0))
    out = loss(fixed_batch())
    assert not loss.log_alpha.requires_grad and out["alpha"].item() == 1.0
    assert not out["loss_alpha"].requires_grad


@pytest.mark.parametrize("target_entropy, direction", [(50.0, +1), (-50.0, -1)])
def test_auto_alpha_moves_toward_target_entropy(target_entropy, direction):
    _, loss = build(AutoAlphaConfig(init=1.0))
    loss.target_entropy.fill_(target_entropy)  # 50: above any policy's here, which the config refuses
    opt = torch.optim.Adam([loss.log_alpha], lr=0.05)
    before = loss.alpha.item()
    for _ in range(5):
        opt.zero_grad()
        loss(fixed_batch())["loss_alpha"].backward()
        opt.step()
    assert (loss.alpha.item() - before) * direction > 0.1
