"""The study's SAC (v1): a soft value network V(s) and its moving-average target, twin Q
(``loss=value_sac``). The loss is in :mod:`sacpipe.losses.value_sac.loss`, imported when first
built (this file holds what config registration reads, and stays light)."""

from dataclasses import dataclass

from sacpipe.config import TargetLossConfig
from sacpipe.losses.registry import LossEntry, lazy_names


@dataclass
class ValueSACLossConfig(TargetLossConfig):
    """The study's SAC (v1): a soft value network V(s) and its moving-average target, twin Q."""

    name: str = "value_sac"
    num_qvalue_nets: int = 2


LOSSES = (LossEntry("value_sac", ValueSACLossConfig, f"{__name__}.loss:make_value_sac_loss"),)

__getattr__ = lazy_names(f"{__name__}.loss", ["ValueSACLoss", "make_value_sac_loss"])
