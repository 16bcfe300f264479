"""SAC loss variants, one file each, chosen by the ``loss`` config group (``loss.name``).

``make_loss`` returns a TorchRL ``LossModule`` whose ``loss_*`` outputs sum to the objective,
with ``alpha`` and ``entropy`` as detached diagnostics.
"""

from __future__ import annotations

from collections.abc import Callable

from torchrl.data import TensorSpec
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import LossModule

from sacpipe.config import AlphaConfig, LossConfig, NetworkConfig
from sacpipe.losses.twin_q import make_torchrl_sac_loss, make_twin_q_loss
from sacpipe.losses.value_sac import make_value_sac_loss

LossFactory = Callable[..., LossModule]

LOSSES: dict[str, LossFactory] = {
    "twin_q": make_twin_q_loss,
    "twin_q_torchrl": make_torchrl_sac_loss,
    "value_sac": make_value_sac_loss,
}


def make_loss(
    cfg: LossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> LossModule:
    """Build the loss named by ``cfg.name`` (a ``loss`` group option); it builds its own critics."""
    return LOSSES[cfg.name](cfg, alpha, network, observation_spec, action_spec, actor)
