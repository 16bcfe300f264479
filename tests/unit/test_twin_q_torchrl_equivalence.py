"""loss=twin_q against TorchRL's own ``SACLoss`` (loss=twin_q_torchrl): same weights, batch and noise.

What the two compute differently, and how each difference is accounted for here:

* the Q regression: sacpipe's carries the papers' ½ (``½ (Q − y)²``), ``SACLoss``'s does not, so
  sacpipe's ``loss_qvalue`` and its critic gradients are ½ of ``SACLoss``'s; both sum over the Q
  members and average over the batch;
* the soft target: ``SACLoss`` takes ``min_j (Q̄_j − α log π)``, sacpipe ``min_j Q̄_j − α log π``;
  the same number, since α log π is shared by the members (and float subtraction is monotone);
  ``SACLoss`` bootstraps through TorchRL's TD(0) estimator on ``("next", "terminated")``, as
  sacpipe does, so a truncated step (done, not terminated) bootstraps in both;
* the critics: sacpipe's are one :class:`~sacpipe.networks.EnsembleMLP` (``weight_j``:
  ``[N, in, out]``, ``bias_j``: ``[N, 1, out]``), ``SACLoss``'s are a TorchRL ``MLP`` replicated by
  vmap (Linear ``k``: ``weight`` ``[N, out, in]``, ``bias`` ``[N, out]``), online and target alike:
  copied across transposed;
* the noise: sacpipe draws ε with ``torch.randn_like``, ``TanhNormal`` through
  ``torch.distributions.Normal.rsample``; both are patched to hand out the same ε (see
  :class:`SharedNoise`).

The configs are plain ``OmegaConf`` dicts with only the keys the factories read, so that the test
depends on the factories and not on where the config schemas live.
"""

from __future__ import annotations

import pytest
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torch.distributions import Normal
from torchrl.data import Bounded, Composite, Unbounded

from sacpipe.losses.twin_q import make_torchrl_sac_loss, make_twin_q_loss
from sacpipe.networks import make_actor

GAMMA, HIDDEN, BATCH = 0.9, [16, 16], 16
# Float32 throughout; the two compute the same maths in a different order (baddbmm vs vmapped
# Linear, the log-density from u in closed form vs TanhNormal's transforms).
TOL = {"rtol": 1e-5, "atol": 1e-5}
# (observation dim, action dim, action bound): InvertedPendulum's bounds ±3 exercise the affine
# part of the squashing, HalfCheetah's six actions the sums over action dimensions.
SHAPES = {"inverted_pendulum": (4, 1, 3.0), "half_cheetah": (17, 6, 1.0)}
ALPHAS = {
    "fixed": {"mode": "fixed", "value": 0.7},
    "learned": {"mode": "auto", "init": 0.5, "target_entropy": None},
}


class SharedNoise:
    """The ε both losses draw, in the order they draw them (for s' in the target, then for s).

    Patched in rather than seeded: seeding torch identically gives both the same draws on CPU today,
    but only because ``randn_like`` and ``Normal.rsample`` happen to fill tensors from the default
    generator alike; here ε is the same by construction, and a loss that draws a different number
    of times fails with a clear message instead of mismatched numbers.
    """

    def __init__(self, draws: list[torch.Tensor]) -> None:
        self.draws, self.used = draws, 0

    def take(self, shape: torch.Size) -> torch.Tensor:
        eps = self.draws[self.used]
        assert eps.shape == shape, f"draw {self.used}: ε of shape {tuple(eps.shape)} for {tuple(shape)}"
        self.used += 1
        return eps

    def patch(self, m: pytest.MonkeyPatch) -> None:
        """sacpipe's ``TanhSquash.rsample`` calls ``torch.randn_like``; ``TanhNormal`` samples through
        its base ``Normal.rsample``: both get loc + scale · ε with the next ε."""
        m.setattr(torch, "randn_like", lambda t, **_: self.take(t.shape))

        def rsample(dist: Normal, sample_shape: tuple[int, ...] = ()) -> torch.Tensor:
            assert not sample_shape
            return dist.loc + dist.scale * self.take(dist.loc.shape)

        m.setattr(Normal, "rsample", rsample)


def specs(shape: str) -> tuple[Composite, Bounded]:
    obs, act, bound = SHAPES[shape]
    return Composite(observation=Unbounded(shape=(obs,))), Bounded(low=-bound, high=bound, shape=(act,))


def configs(alpha: str) -> tuple[DictConfig, DictConfig, DictConfig]:
    """(loss, alpha, network) nodes holding just what the factories read."""
    loss = OmegaConf.create({"gamma": GAMMA, "loss_function": "l2", "num_qvalue_nets": 2, "diagnostics": False})
    network = OmegaConf.create(
        {
            "hidden_sizes": HIDDEN,
            "activation": "relu",
            "scale_mapping": "biased_softplus_1.0",
            "scale_lb": 1e-4,
            "critic_dtype": "float32",
            "actor_dtype": "float32",
        }
    )
    return loss, OmegaConf.create(ALPHAS[alpha]), network


def fixed_batch(shape: str) -> TensorDict:
    """Terminations (no bootstrap), truncations (done, not terminated: bootstrap) and plain steps."""
    obs, act, bound = SHAPES[shape]
    g = torch.Generator().manual_seed(1)
    terminated = torch.tensor([[i % 4 == 0] for i in range(BATCH)])
    truncated = torch.tensor([[i % 4 == 1] for i in range(BATCH)])
    return TensorDict(
        {
            "observation": torch.randn(BATCH, obs, generator=g),
            "action": (torch.rand(BATCH, act, generator=g) * 2 - 1) * bound,
            "next": {
                "observation": torch.randn(BATCH, obs, generator=g),
                "reward": torch.randn(BATCH, 1, generator=g),
                "terminated": terminated,
                "done": terminated | truncated,
            },
        },
        batch_size=[BATCH],
    )


def in_ensemble_layout(vmapped: TensorDictBase) -> dict[tuple[str, str], torch.Tensor]:
    """The vmapped MLP's tensors (Linear ``2j``, activations at the odd indices: ``weight [N, out, in]``,
    ``bias [N, out]``) as views in EnsembleMLP's layout (``weight_j [N, in, out]``, ``bias_j [N, 1, out]``);
    writing into a view writes into the MLP's tensor."""
    depth = len(HIDDEN) + 1
    expected = {("module", str(2 * j), name) for j in range(depth) for name in ("weight", "bias")}
    assert set(vmapped.keys(True, True)) == expected  # a new layout must not go half-copied
    layout = {}
    for j in range(depth):
        layout["module", f"weight_{j}"] = vmapped["module", str(2 * j), "weight"].transpose(-1, -2)
        layout["module", f"bias_{j}"] = vmapped["module", str(2 * j), "bias"].unsqueeze(-2)
    return layout


def copy_critics(ensemble: TensorDictBase, vmapped: TensorDictBase) -> None:
    with torch.no_grad():
        for key, view in in_ensemble_layout(vmapped).items():
            view.copy_(ensemble[key])


def build(shape: str, alpha: str):
    """sacpipe's loss and ``SACLoss`` from the real factories, holding the same weights."""
    obs_spec, action_spec = specs(shape)
    loss_cfg, alpha_cfg, network = configs(alpha)
    torch.manual_seed(0)
    ours = make_twin_q_loss(
        loss_cfg, alpha_cfg, network, obs_spec, action_spec, make_actor(network, obs_spec, action_spec)
    )
    torch.manual_seed(1)  # other initial weights, so that anything left uncopied shows
    theirs = make_torchrl_sac_loss(
        loss_cfg, alpha_cfg, network, obs_spec, action_spec, make_actor(network, obs_spec, action_spec)
    )
    with torch.no_grad():
        for p in ours.target_qvalue_network_params.values(True, True):  # targets unlike the online critics
            p.add_(0.1 * torch.randn_like(p))
        theirs.actor_network_params.apply(lambda dst, src: dst.copy_(src), ours.actor_network_params)
    copy_critics(ours.qvalue_network_params, theirs.qvalue_network_params)
    copy_critics(ours.target_qvalue_network_params, theirs.target_qvalue_network_params)
    return ours, theirs


def forward(loss, data: TensorDict, draws: list[torch.Tensor], monkeypatch) -> TensorDictBase:
    noise = SharedNoise(draws)
    with monkeypatch.context() as m:
        noise.patch(m)
        out = loss(data.clone())  # SACLoss writes its TD errors into the batch
    assert noise.used == 2, f"{type(loss).__name__} drew ε {noise.used} times, not twice (s', s)"
    return out


def grads(out: TensorDictBase, term: str, params: TensorDictBase) -> TensorDict:
    keys = list(params.keys(True, True))
    values = torch.autograd.grad(out[term], [params[k] for k in keys], retain_graph=True)
    return TensorDict(dict(zip(keys, values, strict=True)), batch_size=[])


@pytest.mark.parametrize("alpha", list(ALPHAS))
@pytest.mark.parametrize("shape", list(SHAPES))
def test_twin_q_equals_torchrl_sac_loss(shape, alpha, monkeypatch):
    ours, theirs = build(shape, alpha)
    data = fixed_batch(shape)
    _, act, _ = SHAPES[shape]
    g = torch.Generator().manual_seed(2)
    draws = [torch.randn(BATCH, act, generator=g) for _ in range(2)]
    out_ours = forward(ours, data, draws, monkeypatch)
    out_theirs = forward(theirs, data, draws, monkeypatch)

    # Large enough that ½ · x = x could not hold by accident.
    assert out_theirs["loss_qvalue"] > 0.1
    torch.testing.assert_close(out_ours["loss_qvalue"], 0.5 * out_theirs["loss_qvalue"], **TOL)
    for key in ("loss_actor", "loss_alpha", "alpha", "entropy"):
        torch.testing.assert_close(out_ours[key], out_theirs[key], **TOL, msg=key)

    # Critic gradients: ½ of SACLoss's.
    critic_ours = grads(out_ours, "loss_qvalue", ours.qvalue_network_params)
    critic_theirs = in_ensemble_layout(grads(out_theirs, "loss_qvalue", theirs.qvalue_network_params))
    assert critic_theirs.keys() == set(critic_ours.keys(True, True))
    for key, value in critic_theirs.items():
        torch.testing.assert_close(critic_ours[key], 0.5 * value, **TOL, msg=str(key))

    actor_ours = grads(out_ours, "loss_actor", ours.actor_network_params)
    actor_theirs = grads(out_theirs, "loss_actor", theirs.actor_network_params)
    for key, value in actor_ours.items(True, True):
        torch.testing.assert_close(value, actor_theirs[key], **TOL, msg=str(key))

    if alpha == "learned":
        (alpha_ours,) = torch.autograd.grad(out_ours["loss_alpha"], ours.log_alpha)
        (alpha_theirs,) = torch.autograd.grad(out_theirs["loss_alpha"], theirs.log_alpha)
        torch.testing.assert_close(alpha_ours, alpha_theirs, **TOL)
    else:
        assert not ours.log_alpha.requires_grad and not theirs.log_alpha.requires_grad
