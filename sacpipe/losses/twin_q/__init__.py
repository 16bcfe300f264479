"""SAC v2: twin Q-networks with moving-average targets, no value network (``loss=twin_q``), and
TorchRL's own ``SACLoss`` as its reference (``loss=twin_q_torchrl``). The losses are in
:mod:`sacpipe.losses.twin_q.loss`, imported when first built (this file holds what config
registration reads, and stays light: ``--help`` and a refused command import no TorchRL)."""

from dataclasses import dataclass

from sacpipe.config import TargetLossConfig
from sacpipe.losses.registry import LossEntry, lazy_names


@dataclass
class TwinQLossConfig(TargetLossConfig):
    """SAC v2: twin Q-networks with target copies, no value network (``loss=twin_q``, and
    ``loss=twin_q_torchrl`` for TorchRL's ``SACLoss``)."""

    name: str = "twin_q"
    num_qvalue_nets: int = 2


LOSSES = (
    LossEntry("twin_q", TwinQLossConfig, f"{__name__}.loss:make_twin_q_loss"),
    LossEntry("twin_q_torchrl", TwinQLossConfig, f"{__name__}.loss:make_torchrl_sac_loss", diagnostics=False),
)

__getattr__ = lazy_names(
    f"{__name__}.loss", ["TwinQSACLoss", "TorchRLSACLoss", "make_twin_q_loss", "make_torchrl_sac_loss"]
)
