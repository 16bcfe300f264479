"""The study's SAC (Haarnoja et al., 2018a, "SAC v1"): a soft value network V_ψ and its moving average V_ψ̂.

Objective, per minibatch from the replay buffer D (the study's section 3.2); all regressions carry
the papers' ½:

* eq. 5, value: ``J_V(ψ) = E_s[½ (V_ψ(s) − (min_i Q_θi(s, a) − α log π_φ(a|s)))²]`` with a fresh
  ``a ~ π_φ(·|s)`` and the *current* Q-networks, the target held constant;
* eq. 6-7, critics: ``J_Q(θ_i) = E_(s,a,r,s')[½ (Q_θi(s, a) − (r + γ (1 − terminated) V_ψ̂(s')))²]``
  for each of the two Q-networks on the whole batch (a time-limit truncation bootstraps through
  V_ψ̂, a termination does not);
* eq. 8, actor: ``J_π(φ) = E_s[α log π_φ(ã|s) − min_i Q_θi(s, ã)]`` with the reparameterized
  ``ã = f_φ(ε; s)`` (the KL to exp(Q/α)/Z up to terms that do not depend on φ, scaled by α);
* eq. 9, temperature: ``J(α) = E[−α (log π(a|s) + H̄)]`` with target entropy H̄ = −dim(A) by
  default; minimised through ``log α`` as the SAC authors' code and TorchRL do (same fixed
  point, even steps in log space). With a fixed α the term is reported but has no gradient.

V_ψ̂ follows V_ψ only through :class:`~torchrl.objectives.SoftUpdate` (``target_value_network_params``).
One reparameterized action per state serves eq. 5 (detached) and eq. 8, as in the SAC v1 authors'
code; the twin Q-networks run as one ensemble module (one batched matmul per layer for both),
the counterpart of ``SACLoss``'s vmapped functional copies (see :mod:`sacpipe.losses.base`).

How this differs from TorchRL's built-in v1, ``SACLoss(value_network=...)``:

* TorchRL trains each Q-network on its own half of the batch; here both see the whole batch (eq. 6);
* TorchRL's value target uses the *target* Q parameters by default (and the target actor when
  ``delay_actor=True``); eq. 5 uses the current Q-networks and the current policy, as here;
* TorchRL's regressions have no ½ factor.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from torch import Tensor
from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor

from sacpipe.config import AlphaConfig, NetworkConfig
from sacpipe.losses.base import SoftActorCriticLoss, loss_kwargs
from sacpipe.losses.temperature import trained
from sacpipe.losses.value_sac import ValueSACLossConfig
from sacpipe.networks import EnsembleMLP, make_qvalue, make_value


class ValueSACLoss(SoftActorCriticLoss):
    """SAC with a soft value network: the study's eq. 5-9.

    Args:
        actor_network: the tanh-Gaussian policy π_φ.
        qvalue_network: the Q ensemble (``make_qvalue``: N independent Q-networks in one module).
        value_network: the soft value network V_ψ (``make_value``; its target copy V_ψ̂ is made here).
        **kwargs: as :class:`~sacpipe.losses.base.SoftActorCriticLoss` (γ, α, H̄, action spec, distance).
    """

    out_keys: ClassVar[list[str]] = [
        "loss_value",
        "loss_qvalue",
        "loss_actor",
        "loss_alpha",
        "alpha",
        "entropy",
        "state_value",
        "state_action_value",
    ]

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        value_network: TensorDictModule,
        **kwargs,
    ) -> None:
        super().__init__(actor_network, qvalue_network, target_qvalue=False, **kwargs)
        self.convert_to_functional(value_network, "value_network", create_target_params=True)
        self.v_net: EnsembleMLP = value_network.module
        self._check_shared(self.value_network_params, self.v_net)

    def state_value(self, observation: Tensor, layers: list[Tensor] | None = None) -> Tensor:
        """V_ψ(s) (or V_ψ̂(s) with the target's ``layers``): ``[B]``."""
        layers = self.v_net.layers() if layers is None else layers
        return self.v_net.apply_layers(layers, observation)[0, :, 0]

    def optimizer_groups(self) -> dict[str, tuple[list[Tensor], str]]:
        """The actor's, the critics', V's (at the critics' learning rate) and α's when learned."""
        groups = super().optimizer_groups()
        alpha = groups.pop("alpha", None)
        groups["value"] = (trained(self.value_network_params), "critic")
        return groups if alpha is None else groups | {"alpha": alpha}

    # ------------------------------------------------------------------ the equations

    def value_loss(self, s: Tensor, min_q_pi: Tensor, log_pi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Eq. 5: V_ψ(s) toward min_i Q_θi(s, a) − α log π(a|s), a ~ π(·|s), target held constant;
        also V_ψ(s) and the target, detached."""
        v = self.state_value(s)
        target = (min_q_pi - self.alpha * log_pi).detach()
        return self.regress(v, target).mean(), v.detach(), target

    def target_state_value(self, s_next: Tensor) -> Tensor:
        """V_ψ̂(s'): the moving-average target V network's value of the next state, no gradient."""
        with torch.no_grad():
            return self.state_value(s_next, self._layers(self.target_value_network_params, self.v_net))

    def qvalue_loss(self, s: Tensor, a: Tensor, q_target: Tensor) -> tuple[Tensor, Tensor]:
        """Eq. 6: Σ_i E[½ (Q_θi(s, a) − Q̂(s, a))²] over the whole batch for each Q-network."""
        q = self.q_values(s, a)  # [N, B]
        return self.regress(q, q_target.expand_as(q)).mean(-1).sum(0), q.detach()

    def actor_loss(self, min_q_pi: Tensor, log_pi: Tensor) -> Tensor:
        """Eq. 8: E[α log π(ã|s) − min_i Q_θi(s, ã)], gradient through ã into φ only."""
        return (self.alpha * log_pi - min_q_pi).mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        s, a, r, s_next, not_terminated = self.read_batch(tensordict)
        a_pi, log_pi = self.policy_sample(s)
        # Q parameters detached: eq. 8 moves φ only; the same values (detached) give eq. 5's target.
        min_q_pi = self.q_values(s, a_pi, self.q_ensemble.layers(detach=True)).amin(0)

        loss_value, v, v_target = self.value_loss(s, min_q_pi, log_pi)
        v_hat_next = self.target_state_value(s_next)
        q_target = r + self.gamma * not_terminated * v_hat_next  # eq. 7
        loss_qvalue, q = self.qvalue_loss(s, a, q_target)
        out = {
            "loss_value": loss_value,
            "loss_qvalue": loss_qvalue,
            "loss_actor": self.actor_loss(min_q_pi, log_pi),
            "loss_alpha": self.alpha_loss(log_pi),
            "alpha": self.alpha,
            "entropy": -log_pi.detach().mean(),
            "state_value": v.mean(),
            "state_action_value": q.mean(),
        }
        if self.diagnostics:
            out["value_target"] = v_target.mean()
            out["value_error"] = (v - v_target).abs().mean()
            out["target_state_value"] = v_hat_next.mean()
            out["qvalue_target"] = q_target.mean()
            out["td_error"] = (q - q_target).abs().mean()
            out["policy_log_std"] = self.policy_log_std(s)
        return TensorDict(out, batch_size=[])


def make_value_sac_loss(
    cfg: ValueSACLossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> ValueSACLoss:
    """The study's value-network SAC with its critics built from ``network``."""
    return ValueSACLoss(
        actor,
        make_qvalue(network, observation_spec, action_spec, cfg.num_qvalue_nets),
        make_value(network, observation_spec),
        **loss_kwargs(cfg, alpha, action_spec),
    )
