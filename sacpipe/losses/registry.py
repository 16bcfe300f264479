"""The registry of SAC losses: every module of this package that defines ``LOSSES`` (a tuple of
:class:`LossEntry`) adds its options to the ``loss`` config group.

A loss is added with its module and its YAML only: the module holds the loss, its config schema
(a :class:`~sacpipe.config.LossConfig` subclass) and its factory, and lists them in ``LOSSES``;
``conf/loss/<name>.yaml`` extends ``schema_loss_<name>``. Config registration and validation
(:mod:`sacpipe.config`) and :func:`make_loss` read this registry.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torchrl.data import TensorSpec
    from torchrl.modules import ProbabilisticActor
    from torchrl.objectives import LossModule

    from sacpipe.config import AlphaConfig, LossConfig, NetworkConfig


@dataclass(frozen=True)
class LossEntry:
    """One option of the ``loss`` group.

    Attributes:
        name: the option (``loss=<name>``, ``loss.name``, ``conf/loss/<name>.yaml``).
        config: its config schema, a ``LossConfig`` subclass.
        factory: ``(loss cfg, alpha cfg, network cfg, observation spec, action spec, actor) -> loss``;
            the loss builds its own critics, and declares ``optimizer_groups()`` and ``reset_session(optimizer)``.
        diagnostics: whether the loss reports ``loss.diagnostics``' extra outputs.
    """

    name: str
    config: type
    factory: Callable[..., LossModule]
    diagnostics: bool = True


@functools.cache
def losses() -> dict[str, LossEntry]:
    """Every registered loss by name, from the modules of :mod:`sacpipe.losses` (in name order)."""
    import sacpipe.losses as package

    found: dict[str, LossEntry] = {}
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        for entry in getattr(module, "LOSSES", ()):
            if entry.name in found:
                raise RuntimeError(f"loss {entry.name!r} is registered twice (in {module.__name__})")
            found[entry.name] = entry
    return found


def make_loss(
    cfg: LossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> LossModule:
    """Build the loss named by ``cfg.name`` (a ``loss`` group option); it builds its own critics."""
    return losses()[cfg.name].factory(cfg, alpha, network, observation_spec, action_spec, actor)
