"""CrossQ (Bhatt et al., ICLR 2024): SAC with batch-renormalized critics and no target networks.

Per minibatch (s, a, r, s') from the replay buffer, all regressions with the papers' ½:

* **critics, every update**: a' ~ π(·|s') from the actor in eval mode (running statistics), then one
  joint pass of the critics in train mode over ``[(s, a); (s', a')]`` (2B rows), so that the
  batch statistics are those of the mixture of both (the paper's section 3: the next state-action
  pairs are out of distribution to statistics taken on (s, a) alone). Split into Q_θi(s, a) and
  Q_θi(s', a'):
  ``J_Q(θ_i) = E[½ (Q_θi(s, a) − sg(y))²]``, ``y = r + γ (1 − terminated) (min_j Q_θj(s', a') − α log π(a'|s'))``;
* **actor and α, every ``policy_delay``-th update, after the critics' step**: the actor in train
  mode, the critics in eval mode and held constant:
  ``J_π(φ) = E[α log π(ã|s) − min_i Q_θi(s, ã)]``, and α by eq. 9 toward ``H̄`` (−dim A).

That is the authors' code (adityab/CrossQ) and SBX's ``CrossQ`` (``sbx/crossq/crossq.py``:
``update_critic``, then ``update_actor_and_temperature`` where ``(n_updates + 1) % policy_delay == 0``).
The update runs the two stages one after the other (:meth:`stages`), each with its own backward and
optimizer step, so the actor's loss sees the critics just updated, as in SBX.

Where the networks differ from SBX's: the policy's std comes through ``network.scale_mapping``
(``biased_softplus_1.0``, lower bound ``network.scale_lb``, as sacpipe's SAC), where SBX clips a log-std
head to [−20, 2]; weights start as ``torch.nn.Linear``'s (uniform, biases too), where Flax's Dense
starts lecun-normal with zero biases. The renorm layers undo the scale of the hidden layers' start,
not that of the last layer of each network. The SBX runs of docs/RESULTS.md check what they change.

Why not TorchRL's ``CrossQLoss`` (torchrl 0.15): its ``forward`` computes all three losses on
every call (no policy delay), samples a' in whatever mode the actor is in, and defaults to
smooth-L1; its vmapped functional critics would also cost what ``SACLoss``'s do against this
project's stacked ensemble (about 1.6×, docs/BENCHMARKS.md). The test module shows each difference.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor

from sacpipe.config import AlphaConfig, NetworkConfig
from sacpipe.losses.base import SoftActorCriticLoss, loss_kwargs
from sacpipe.losses.crossq import CrossQLossConfig
from sacpipe.losses.crossq.networks import RenormEnsembleMLP, make_renorm_actor, make_renorm_qvalue


@contextmanager
def training(module: nn.Module) -> Iterator[None]:
    """``module`` in train mode (its batch renorms normalize with, and track, the batch), then eval again."""
    module.train()
    try:
        yield
    finally:
        module.eval()


class CrossQLoss(SoftActorCriticLoss):
    """CrossQ's losses as a TorchRL ``LossModule``: no target parameters, a policy delay.

    Args:
        actor_network: the renormalized policy (:func:`~sacpipe.losses.crossq.networks.make_renorm_actor`).
        qvalue_network: the renormalized critics (a ``ValueOperator`` around a ``RenormEnsembleMLP``).
        policy_delay: the actor and α are updated every ``policy_delay``-th update.
        adam_betas: Adam's (β1, β2) for the actor and the critics (the authors': (0.5, 0.999)); α's Adam
            keeps (0.9, 0.999), as SBX's entropy coefficient (``optax.adam`` with its defaults).
        **kwargs: as :class:`~sacpipe.losses.base.SoftActorCriticLoss`.
    """

    out_keys: ClassVar[list[str]] = [
        "loss_qvalue",
        "loss_actor",
        "loss_alpha",
        "alpha",
        "entropy",
        "state_action_value",
    ]
    has_targets = False
    q_ensemble: RenormEnsembleMLP

    def __init__(
        self,
        actor_network,
        qvalue_network,
        *,
        policy_delay: int = 3,
        adam_betas: tuple[float, float] = (0.5, 0.999),
        **kwargs,
    ) -> None:
        super().__init__(actor_network, qvalue_network, target_qvalue=False, **kwargs)
        self.policy_delay = int(policy_delay)
        self.adam_betas = {"actor": tuple(adam_betas), "critic": tuple(adam_betas)}
        self.actor_network.eval()  # train mode only inside the actor's stage, and the critics' inside theirs
        self.qvalue_network.eval()

    def optimizer_groups(self) -> dict[str, tuple[list[Tensor], str]]:
        """The actor's and the critics' parameters (not their renorm statistics); α at the actor's
        learning rate, as SBX's CrossQ trains its entropy coefficient with the policy's."""
        groups = super().optimizer_groups()
        if "alpha" in groups:
            groups["alpha"] = (groups["alpha"][0], "actor")
        return groups

    # ------------------------------------------------------------------ the two stages

    def critic_loss(self, s: Tensor, a: Tensor, r: Tensor, s_next: Tensor, not_terminated: Tensor) -> TensorDict:
        """The critics' stage: one joint train-mode pass over (s, a) and (s', a'); target from it, detached."""
        with torch.no_grad():  # the actor is in eval mode here: a' with its running statistics
            a_next, log_pi_next = self.policy_sample(s_next)
        batch = s.shape[0]
        with training(self.qvalue_network):
            q_joint = self.q_values(torch.cat([s, s_next]), torch.cat([a, a_next]))  # [N, 2B]
        q, q_next = q_joint[:, :batch], q_joint[:, batch:]
        y = (r + self.gamma * not_terminated * (q_next.amin(0) - self.alpha * log_pi_next)).detach()
        out = {
            "loss_qvalue": self.regress(q, y.expand_as(q)).mean(-1).sum(0),
            "state_action_value": q.detach().mean(),
        }
        if self.diagnostics:
            out["qvalue_target"] = y.mean()
            out["td_error"] = (q.detach() - y).abs().mean()
        return TensorDict(out, batch_size=[])

    def actor_and_alpha_loss(self, s: Tensor) -> TensorDict:
        """Eq. 8 with the critics in eval mode and held constant, and eq. 9; the actor in train mode."""
        with training(self.actor_network):
            a_pi, log_pi = self.policy_sample(s)
        q_pi = self.q_ensemble.apply_layers(
            self.q_ensemble.layers(detach=True), torch.cat([s, a_pi], -1), detach=True
        ).squeeze(-1)
        out = {
            "loss_actor": (self.alpha * log_pi - q_pi.amin(0)).mean(),
            "loss_alpha": self.alpha_loss(log_pi),
            "alpha": self.alpha,
            "entropy": -log_pi.detach().mean(),
        }
        if self.diagnostics:
            out["policy_log_std"] = self.policy_log_std(s)
        return TensorDict(out, batch_size=[])

    def stages(self, tensordict: TensorDictBase, actor_due: bool = True) -> Iterator[TensorDictBase]:
        """The critics' losses, then (when ``actor_due``) the actor's and α's, computed after the
        update has stepped on the first: each stage is backpropagated and stepped on its own."""
        s, a, r, s_next, not_terminated = self.read_batch(tensordict)
        yield self.critic_loss(s, a, r, s_next, not_terminated)
        if actor_due:
            yield self.actor_and_alpha_loss(s)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Both stages' losses on the same parameters (TorchRL's convention; training uses :meth:`stages`).
        Its two train-mode passes move the renorm statistics and their counts, as an update's do."""
        s, a, r, s_next, not_terminated = self.read_batch(tensordict)
        return self.critic_loss(s, a, r, s_next, not_terminated).update(self.actor_and_alpha_loss(s))


def make_crossq_actor(
    cfg: CrossQLossConfig, network: NetworkConfig, observation_spec: TensorSpec, action_spec: TensorSpec
) -> ProbabilisticActor:
    """The policy with batch renorm (``network`` sizes it, ``cfg.renorm`` its norms)."""
    return make_renorm_actor(network, cfg.renorm, observation_spec, action_spec)


def make_crossq_loss(
    cfg: CrossQLossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> CrossQLoss:
    """CrossQ with critics of ``cfg.critic_hidden_sizes`` (the width the paper runs at is 2048)."""
    qvalue = make_renorm_qvalue(
        cfg.critic_hidden_sizes, network, cfg.renorm, observation_spec, action_spec, cfg.num_qvalue_nets
    )
    return CrossQLoss(
        actor,
        qvalue,
        policy_delay=cfg.policy_delay,
        adam_betas=tuple(cfg.adam_betas),
        **loss_kwargs(cfg, alpha, action_spec),
    )
