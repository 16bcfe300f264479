"""SAC v2 (Haarnoja et al., 2018b): twin Q-networks with moving-average targets, no value network.

Per minibatch from the replay buffer D, with all regressions carrying the papers' ½:

* critics: ``J_Q(θ_i) = E[½ (Q_θi(s, a) − y)²]`` for each of the two Q-networks on the whole batch,
  ``y = r + γ (1 − terminated) (min_j Q_θ̄j(s', a') − α log π(a'|s'))``, ``a' ~ π(·|s')``, with the
  target critics θ̄ (a time-limit truncation bootstraps, a termination does not);
* actor (the study's eq. 8): ``J_π(φ) = E[α log π(ã|s) − min_i Q_θi(s, ã)]`` by reparameterization,
  gradient into φ only (the Q parameters enter detached);
* α (eq. 9): ``−log α · (log π(a|s) + H̄)``, no gradient when α is fixed.

θ̄ follows θ through TorchRL's ``SoftUpdate`` (``target_qvalue_network_params``).

The same objective as TorchRL's ``SACLoss`` (v2) (see :mod:`sacpipe.losses.base` for why it is
not ``SACLoss``); ``loss=twin_q_torchrl`` trains with ``SACLoss`` itself, as the reference. They
differ in scale only: ``SACLoss`` has no ½ on the Q regression.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SACLoss

from sacpipe.config import AlphaConfig, NetworkConfig
from sacpipe.losses.base import SoftActorCriticLoss, loss_kwargs
from sacpipe.losses.temperature import TrainedGroups, alpha_kwargs
from sacpipe.losses.twin_q import TwinQLossConfig
from sacpipe.networks import make_qvalue, make_single_qvalue


class TwinQSACLoss(SoftActorCriticLoss):
    """SAC v2's losses (twin Q, target critics, fixed or learned α) as a TorchRL ``LossModule``.

    Args: as :class:`~sacpipe.losses.base.SoftActorCriticLoss`, without ``target_qvalue``.
    """

    out_keys: ClassVar[list[str]] = [
        "loss_qvalue",
        "loss_actor",
        "loss_alpha",
        "alpha",
        "entropy",
        "state_action_value",
    ]

    def __init__(self, actor_network, qvalue_network, **kwargs) -> None:
        super().__init__(actor_network, qvalue_network, target_qvalue=True, **kwargs)

    def qvalue_target(self, r: Tensor, s_next: Tensor, not_terminated: Tensor) -> Tensor:
        """y = r + γ (1 − terminated) (min_j Q_θ̄j(s', a') − α log π(a'|s')), a' ~ π(·|s'), no gradient."""
        with torch.no_grad():
            a_next, log_pi_next = self.policy_sample(s_next)
            target_layers = self._layers(self.target_qvalue_network_params, self.q_ensemble)
            soft_v_next = self.q_values(s_next, a_next, target_layers).amin(0) - self.alpha * log_pi_next
            return r + self.gamma * not_terminated * soft_v_next

    def qvalue_loss(self, s: Tensor, a: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Σ_i E[½ (Q_θi(s, a) − y)²] over the whole batch for each Q-network."""
        q = self.q_values(s, a)  # [N, B]
        return self.regress(q, y.expand_as(q)).mean(-1).sum(0), q.detach()

    def actor_loss(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Eq. 8: E[α log π(ã|s) − min_i Q_θi(s, ã)], gradient through ã into φ only; also log π(ã|s)."""
        a_pi, log_pi = self.policy_sample(s)
        min_q_pi = self.q_values(s, a_pi, self.q_ensemble.layers(detach=True)).amin(0)
        return (self.alpha * log_pi - min_q_pi).mean(), log_pi

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        s, a, r, s_next, not_terminated = self.read_batch(tensordict)
        y = self.qvalue_target(r, s_next, not_terminated)
        loss_qvalue, q = self.qvalue_loss(s, a, y)
        loss_actor, log_pi = self.actor_loss(s)
        out = {
            "loss_qvalue": loss_qvalue,
            "loss_actor": loss_actor,
            "loss_alpha": self.alpha_loss(log_pi),
            "alpha": self.alpha,
            "entropy": -log_pi.detach().mean(),
            "state_action_value": q.mean(),
        }
        if self.diagnostics:
            out["qvalue_target"] = y.mean()
            out["td_error"] = (q - y).abs().mean()
            out["policy_log_std"] = self.policy_log_std(s)
        return TensorDict(out, batch_size=[])


def make_twin_q_loss(
    cfg: TwinQLossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> TwinQSACLoss:
    """SAC v2 with its Q ensemble built from ``network``."""
    return TwinQSACLoss(
        actor,
        make_qvalue(network, observation_spec, action_spec, cfg.num_qvalue_nets),
        **loss_kwargs(cfg, alpha, action_spec),
    )


class TorchRLSACLoss(TrainedGroups, SACLoss):
    """TorchRL's ``SACLoss`` as it is, with the optimizer groups and session reset that sacpipe's
    losses declare (the same groups, in the same order, as :class:`TwinQSACLoss`)."""

    def __init__(self, *args, alpha_init: float = 1.0, **kwargs) -> None:
        super().__init__(*args, alpha_init=alpha_init, **kwargs)
        self.initial_alpha = float(alpha_init)


def make_torchrl_sac_loss(
    cfg: TwinQLossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> TorchRLSACLoss:
    """TorchRL's own ``SACLoss`` (v2) with a TorchRL ``MLP`` Q-network replicated by vmap: the
    reference the fast loss is compared with (``loss=twin_q_torchrl``)."""
    loss = TorchRLSACLoss(
        actor_network=actor,
        qvalue_network=make_single_qvalue(network, observation_spec, action_spec),
        num_qvalue_nets=cfg.num_qvalue_nets,
        loss_function=cfg.loss_function,
        action_spec=action_spec,
        **alpha_kwargs(alpha, action_spec),
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    return loss
