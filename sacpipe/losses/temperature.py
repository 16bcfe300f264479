"""The temperature α: the ``alpha`` config group mapped onto a loss's arguments, α's optimizer
group and its reset at a session's start, for any loss with a ``log_alpha`` (TorchRL's ``SACLoss`` too)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from types import MappingProxyType

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.objectives import LossModule

from sacpipe.config import AlphaConfig, ConfigError
from sacpipe.update import reset_adam_state


def alpha_kwargs(alpha: AlphaConfig, action_spec: TensorSpec) -> dict:
    """``alpha_init``, ``fixed_alpha`` and ``target_entropy`` for ``alpha=auto`` or ``alpha=fixed``.

    Raises:
        ConfigError: for a target entropy that no policy within the action bounds reaches (at
            most a uniform one's, Σ log(high − low)): eq. 9 would raise α without end.
    """
    if alpha.mode == "fixed":
        return {"alpha_init": alpha.value, "fixed_alpha": True}
    target = -float(action_spec.shape[-1]) if alpha.target_entropy is None else float(alpha.target_entropy)
    highest = float(torch.log(action_spec.space.high - action_spec.space.low).sum())
    if target >= highest:
        raise ConfigError(
            "alpha.target_entropy",
            alpha.target_entropy,
            f"below {highest:.4g}, the entropy of a uniform policy over this env's action bounds, which no policy "
            f"exceeds (null gives -dim(A) = {-action_spec.shape[-1]})",
        )
    return {"alpha_init": alpha.init, "fixed_alpha": False, "target_entropy": target}


def trained(params: TensorDictBase) -> list[Tensor]:
    """The tensors of ``params`` that gradients train (its parameters, not its buffers)."""
    return [t for t in params.values(True, True) if t.requires_grad]


def temperature_group(loss: LossModule) -> dict[str, tuple[list[Tensor], str]]:
    """``{"alpha": ([log α], "alpha")}`` when α is learned (a parameter), else nothing."""
    return {"alpha": ([loss.log_alpha], "alpha")} if isinstance(loss.log_alpha, nn.Parameter) else {}


def reset_temperature(loss: LossModule, optimizer: torch.optim.Optimizer) -> None:
    """A learned α back to ``loss.initial_alpha`` (a float) with fresh Adam moments; a fixed one stays."""
    if isinstance(loss.log_alpha, nn.Parameter):
        with torch.no_grad():
            loss.log_alpha.fill_(math.log(loss.initial_alpha))
        reset_adam_state(optimizer, loss.log_alpha)


class TrainedGroups:
    """What :class:`~sacpipe.update.Update` reads of a loss with an actor, Q-networks and α
    (``actor_network_params``, ``qvalue_network_params``, ``log_alpha``): sacpipe's losses and
    TorchRL's ``SACLoss`` alike, so both declare the same groups in the same order.

    Attributes:
        has_targets: the loss keeps moving-average targets, which ``SoftUpdate`` moves after each step.
        policy_delay: the actor and α are trained every ``policy_delay``-th update (see :meth:`stages`).
        adam_betas: Adam's (β1, β2) by optimizer group; a group not named takes torch's (0.9, 0.999).
    """

    has_targets: bool = True
    policy_delay: int = 1
    adam_betas: Mapping[str, tuple[float, float]] = MappingProxyType({})

    def optimizer_groups(self) -> dict[str, tuple[list[Tensor], str]]:
        """The trained tensors by optimizer group, each with the kind of learning rate it takes
        (``actor``, ``critic``, ``alpha``: see :func:`sacpipe.update.learning_rates`); buffers
        (a norm's running statistics) are no group's."""
        groups = {
            "actor": (trained(self.actor_network_params), "actor"),
            "critic": (trained(self.qvalue_network_params), "critic"),
        }
        return groups | temperature_group(self)

    def stages(self, tensordict: TensorDictBase, actor_due: bool = True) -> Iterator[TensorDictBase]:
        """The losses of one update, in the stages that are each backpropagated and stepped on their
        own, the next computed after the previous step: here one stage, all losses at once."""
        yield self(tensordict)

    def reset_session(self, optimizer: torch.optim.Optimizer) -> None:
        """A session that resets α: a learned α starts again at ``initial_alpha`` with fresh Adam moments."""
        reset_temperature(self, optimizer)
