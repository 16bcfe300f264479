"""The registry of SAC losses: every subpackage of :mod:`sacpipe.losses` that defines ``LOSSES``
(a tuple of :class:`LossEntry`) adds its options to the ``loss`` config group.

A loss is added with its package and its YAML only: the package's ``__init__`` holds its config
schema (a :class:`~sacpipe.config.LossConfig` subclass) and ``LOSSES``, which names the factory by
its import path; the loss itself may sit in a module beside it, imported only when a loss is
built, so that config registration (every command, ``--help`` included) imports no TorchRL.
``conf/loss/<name>.yaml`` extends ``schema_loss_<name>``. Config registration and validation
(:mod:`sacpipe.config`, :mod:`sacpipe.validation`) and :func:`make_loss` read this registry.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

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
        factory: ``"package.module:function"`` (or the function itself), called as
            ``(loss cfg, alpha cfg, network cfg, observation spec, action spec, actor) -> loss``;
            the loss builds its own critics, and declares ``optimizer_groups()`` and ``reset_session(optimizer)``.
        diagnostics: whether the loss reports ``loss.diagnostics``' extra outputs.
        actor: the policy's factory, ``(loss cfg, network cfg, observation spec, action spec) ->
            actor``, where the loss needs another than :func:`sacpipe.networks.make_actor`'s.
        check: ``(whole cfg) -> None``, raising ``ConfigError`` for what the schema's types do not catch.
    """

    name: str
    config: type
    factory: str | Callable[..., LossModule]
    diagnostics: bool = True
    actor: str | Callable[..., ProbabilisticActor] | None = None
    check: Callable[[Any], None] | None = None

    def build_function(self) -> Callable[..., LossModule]:
        return _resolve(self.factory)

    def actor_function(self) -> Callable[..., ProbabilisticActor] | None:
        return None if self.actor is None else _resolve(self.actor)


def _resolve(factory: str | Callable) -> Callable:
    """A factory given as ``"package.module:function"`` (imported now) or as the function."""
    if callable(factory):
        return factory
    module, _, name = factory.partition(":")
    return getattr(importlib.import_module(module), name)


@functools.cache
def losses() -> dict[str, LossEntry]:
    """Every registered loss by name, from the subpackages of :mod:`sacpipe.losses` (in name order)."""
    package = sys.modules[__package__]  # sacpipe.losses, imported before this module (its __path__ may grow)
    found: dict[str, LossEntry] = {}
    for info in pkgutil.iter_modules(package.__path__):
        if not info.ispkg:  # base, temperature, this registry: parts the losses share
            continue
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        for entry in getattr(module, "LOSSES", ()):
            if entry.name in found:
                raise RuntimeError(f"loss {entry.name!r} is registered twice (in {module.__name__})")
            found[entry.name] = entry
    return found


def make_policy(
    cfg: LossConfig, network: NetworkConfig, observation_spec: TensorSpec, action_spec: TensorSpec
) -> ProbabilisticActor:
    """The actor the loss ``cfg.name`` trains: its own factory's, else :func:`sacpipe.networks.make_actor`'s.
    Training, evaluation and the memory check all build it here, so a checkpoint's actor loads into it."""
    factory = losses()[cfg.name].actor_function()
    if factory is None:
        from sacpipe.networks import make_actor

        return make_actor(network, observation_spec, action_spec)
    return factory(cfg, network, observation_spec, action_spec)


def make_loss(
    cfg: LossConfig,
    alpha: AlphaConfig,
    network: NetworkConfig,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    actor: ProbabilisticActor,
) -> LossModule:
    """Build the loss named by ``cfg.name`` (a ``loss`` group option); it builds its own critics."""
    return losses()[cfg.name].build_function()(cfg, alpha, network, observation_spec, action_spec, actor)


def lazy_names(module: str, names: list[str]) -> Callable[[str], Any]:
    """A package's ``__getattr__`` (PEP 562) that imports ``names`` from ``module`` when first
    asked for (``from sacpipe.losses.twin_q import TwinQSACLoss``), not when the package is."""

    def __getattr__(name: str) -> Any:
        if name in names:
            return getattr(importlib.import_module(module), name)
        raise AttributeError(f"module {module.rpartition('.')[0]!r} has no attribute {name!r}")

    return __getattr__
