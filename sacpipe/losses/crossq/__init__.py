"""CrossQ (Bhatt et al., ICLR 2024, "CrossQ: Batch Normalization in Deep Reinforcement Learning for
Greater Sample Efficiency and Simplicity"): batch-renormalized critics and actor, no target networks,
a policy delay (``loss=crossq``). The loss is in :mod:`sacpipe.losses.crossq.loss` and its networks in
:mod:`sacpipe.losses.crossq.networks`, imported when first built; this file holds what config
registration and validation read."""

from __future__ import annotations

from dataclasses import dataclass, field

from sacpipe.config import AutoAlphaConfig, ConfigError, LossConfig
from sacpipe.losses.registry import LossEntry, lazy_names


@dataclass
class RenormConfig:
    """Batch renormalization (Ioffe, 2017) as the authors' code and SBX set it."""

    momentum: float = 0.01  # PyTorch's convention: running ← (1 − momentum) running + momentum batch (Flax's 0.99)
    eps: float = 1e-3
    max_r: float = 3.0
    max_d: float = 5.0
    warmup_steps: int = 100_000  # train-mode passes of plain batch norm before r and d are used


@dataclass
class CrossQLossConfig(LossConfig):
    """CrossQ: no target networks (so no ``tau``), the actor and α updated every ``policy_delay``-th update."""

    name: str = "crossq"
    num_qvalue_nets: int = 2
    # The critics' hidden layers. The paper's: [2048, 2048]; SBX's default [1024, 1024]. The default
    # here is what this project's suite runs at on a 2-core CPU (docs/BENCHMARKS.md, "CrossQ's width").
    critic_hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    policy_delay: int = 3
    # Adam's (β1, β2) for the actor and the critics; α's Adam keeps (0.9, 0.999), as SBX's
    adam_betas: list[float] = field(default_factory=lambda: [0.5, 0.999])
    renorm: RenormConfig = field(default_factory=RenormConfig)


def check_crossq(cfg) -> None:
    """What validation checks of ``loss=crossq`` beyond the schema's types.

    Raises:
        ConfigError: for a value CrossQ cannot run with.
    """
    loss = cfg.loss
    if loss.policy_delay < 1:
        raise ConfigError("loss.policy_delay", loss.policy_delay, "a whole number of updates, at least 1")
    if not loss.critic_hidden_sizes or any(w < 1 for w in loss.critic_hidden_sizes):
        raise ConfigError("loss.critic_hidden_sizes", list(loss.critic_hidden_sizes), "one or more widths of 1 or more")
    if len(loss.adam_betas) != 2 or not all(0 <= b < 1 for b in loss.adam_betas):
        raise ConfigError("loss.adam_betas", list(loss.adam_betas), "two numbers in [0, 1), Adam's (β1, β2)")
    renorm = loss.renorm
    if not 0 < renorm.momentum <= 1:
        raise ConfigError("loss.renorm.momentum", renorm.momentum, "in (0, 1]")
    if not renorm.eps > 0:
        raise ConfigError("loss.renorm.eps", renorm.eps, "above 0")
    for key in ("max_r", "max_d"):
        if not getattr(renorm, key) >= (1 if key == "max_r" else 0):
            raise ConfigError(
                f"loss.renorm.{key}", getattr(renorm, key), "at least 1" if key == "max_r" else "at least 0"
            )
    if renorm.warmup_steps < 0:
        raise ConfigError("loss.renorm.warmup_steps", renorm.warmup_steps, "0 or more train-mode passes")
    if cfg.alpha.mode == "auto" and cfg.alpha.lr != AutoAlphaConfig.lr:  # not read: said, not ignored
        raise ConfigError(
            "alpha.lr",
            cfg.alpha.lr,
            f"{AutoAlphaConfig.lr} (its default) with loss=crossq, which trains α at optim.actor_lr "
            "(as SBX's CrossQ does): set that",
        )


LOSSES = (
    LossEntry(
        "crossq",
        CrossQLossConfig,
        f"{__name__}.loss:make_crossq_loss",
        actor=f"{__name__}.loss:make_crossq_actor",
        check=check_crossq,
    ),
)

__getattr__ = lazy_names(f"{__name__}.loss", ["CrossQLoss", "make_crossq_loss", "make_crossq_actor"])
