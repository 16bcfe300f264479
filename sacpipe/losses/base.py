"""What both SAC variants share: the policy's reparameterized sample, the Q ensemble, α.

:class:`SoftActorCriticLoss` is a TorchRL :class:`~torchrl.objectives.LossModule`: parameters
registered through ``convert_to_functional`` (``actor_network_params``, ``qvalue_network_params``,
``target_*_params``, so that TorchRL's ``SoftUpdate`` and ``state_dict`` work as for ``SACLoss``),
input keys through ``_AcceptedKeys``/``set_keys``, ``loss_*`` outputs that sum to the objective.
A loss also says which tensors the optimizer trains, in which groups (:meth:`optimizer_groups`),
and what the start of a training session resets (:meth:`reset_session`).

Its inner loop stays on plain tensors, which is why it does not subclass TorchRL's ``SACLoss``
(whose forward costs about 1.6× this one's on HalfCheetah shapes, docs/BENCHMARKS.md): the keys
are read once, the actor's own module gives (loc, scale), the tanh-Gaussian is sampled and scored
in closed form (eq. 12), and the twin Q-networks are one :class:`~sacpipe.networks.EnsembleMLP`
(one batched matmul per layer). ``convert_to_functional`` without ``expand_dim`` keeps the
modules' own parameters in the ``*_params`` TensorDicts, so calling the modules directly trains
exactly those parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import TensorSpec
from torchrl.objectives import LossModule
from torchrl.objectives.utils import distance_loss

from sacpipe.losses.temperature import TrainedGroups, alpha_kwargs
from sacpipe.networks import EnsembleMLP, TanhSquash, policy_net


class SoftActorCriticLoss(TrainedGroups, LossModule):
    """Shared parts of :class:`~sacpipe.losses.twin_q.loss.TwinQSACLoss` and
    :class:`~sacpipe.losses.value_sac.loss.ValueSACLoss`.

    Args:
        actor_network: the tanh-Gaussian policy π_φ (a ``ProbabilisticActor`` from ``make_actor``).
        qvalue_network: the Q ensemble (a ``ValueOperator`` around an :class:`EnsembleMLP`).
        target_qvalue: keep a moving-average copy θ̄ of the Q parameters (twin-Q SAC's target).
        loss_function: regression distance, ``"l2"`` (the papers'), ``"smooth_l1"`` or ``"l1"``.
        gamma: discount γ.
        alpha_init: α at the start.
        fixed_alpha: keep α at ``alpha_init`` (the study's α = 1 runs).
        target_entropy: H̄ of eq. 9, or ``"auto"`` for −dim(A).
        action_spec: the bounded action spec (bounds for the squashing, dim(A) for H̄).
        diagnostics: also return the regression targets, TD errors and the policy's log-std
            (``loss.diagnostics``), detached, for diagnosing an unstable run.
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys this loss reads (configurable through :meth:`set_keys`)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    actor_network: ProbabilisticTensorDictSequential
    qvalue_network: TensorDictModule
    actor_network_params: TensorDictParams
    qvalue_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams  # never made; TorchRL warns unless every target name is declared
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: TensorDictModule,
        *,
        target_qvalue: bool,
        loss_function: str = "l2",
        gamma: float = 0.99,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        action_spec: TensorSpec,
        diagnostics: bool = False,
    ) -> None:
        super().__init__()
        self.diagnostics = diagnostics
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.convert_to_functional(qvalue_network, "qvalue_network", create_target_params=target_qvalue)
        self.policy = policy_net(actor_network)
        self.q_ensemble: EnsembleMLP = qvalue_network.module
        self.loss_function = loss_function
        self.register_buffer("gamma", torch.tensor(float(gamma)))
        self.squash = TanhSquash(action_spec.space.low, action_spec.space.high)
        self.initial_alpha = float(alpha_init)  # what a session reset puts α back to
        log_alpha = torch.tensor(math.log(alpha_init))
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.log_alpha = torch.nn.Parameter(log_alpha)
        if target_entropy == "auto":
            target_entropy = -float(action_spec.shape[-1])
        self.register_buffer("target_entropy", torch.tensor(float(target_entropy)))
        self._check_shared(self.actor_network_params, self.policy)
        self._check_shared(self.qvalue_network_params, self.q_ensemble)

    def _apply(self, fn, *args, **kwargs):
        """``.to()`` and its kin, after which each network uses its ``*_params`` TensorDict's tensors again.

        A conversion (another device or dtype) gives every buffer a new tensor twice over, once in the
        module and once in the TensorDict: a batch renorm would then update running statistics that no
        checkpoint, divergence check or ``state_dict`` entry of the TensorDict reads. (Parameters are
        converted in place, and stay the same objects.)"""
        out = super()._apply(fn, *args, **kwargs)
        for name in ("actor_network", "qvalue_network", "value_network"):
            if f"{name}_params" in self._modules:
                self._modules[f"{name}_params"].to_module(getattr(self, name))
        return out

    @staticmethod
    def _check_shared(params: TensorDictBase, module: torch.nn.Module) -> None:
        """The modules called below must own the very tensors the optimizer and checkpoints see."""
        registered = {id(p) for p in params.values(True, True)}
        if not {id(p) for p in module.parameters()} <= registered:
            raise RuntimeError(f"{type(module).__name__}'s parameters are not the loss module's")

    @staticmethod
    def _layers(params: TensorDictBase, ensemble: EnsembleMLP) -> list[Tensor]:
        """An ensemble's layer tensors, in order, from a (target) parameter TensorDict."""
        inner = params.get("module")
        return [inner.get(name) for name in ensemble.layer_names]

    # ------------------------------------------------------------------ parts

    @property
    def alpha(self) -> Tensor:
        """α = exp(log α), detached: the temperature as it weighs the other terms."""
        return self.log_alpha.detach().exp()

    def regress(self, prediction: Tensor, target: Tensor) -> Tensor:
        """½ · distance (½ (x − y)² for "l2"), per element."""
        return 0.5 * distance_loss(prediction, target, loss_function=self.loss_function)

    def policy_sample(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        """ã = f_φ(ε; s) by reparameterization and log π_φ(ã|s) (eq. 12)."""
        loc, scale = self.policy(observation)
        return self.squash.rsample(loc, scale)

    def q_values(self, observation: Tensor, action: Tensor, layers: list[Tensor] | None = None) -> Tensor:
        """Q_θi(s, a) for every member i at once: ``[N, B]`` (``layers``: e.g. the target's, or detached)."""
        layers = self.q_ensemble.layers() if layers is None else layers
        return self.q_ensemble.apply_layers(layers, torch.cat([observation, action], -1)).squeeze(-1)

    def policy_log_std(self, observation: Tensor) -> Tensor:
        """Mean log σ_φ(s) of the policy's Gaussian before squashing (a diagnostic, no gradient)."""
        with torch.no_grad():
            return self.policy(observation)[1].log().mean()

    def alpha_loss(self, log_pi: Tensor) -> Tensor:
        """Eq. 9 through log α: −log α (log π(a|s) + H̄), log π held constant."""
        return -(self.log_alpha * (log_pi.detach() + self.target_entropy)).mean()

    def read_batch(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``(s, a, r, s', 1 − terminated)`` as ``[B, ·]``, ``[B, ·]``, ``[B]``, ``[B, ·]``, ``[B]``."""
        keys = self.tensor_keys
        nxt = tensordict.get("next")
        reward = nxt.get(keys.reward).squeeze(-1)
        not_terminated = (~nxt.get(keys.terminated)).squeeze(-1).to(reward.dtype)
        return (
            tensordict.get(keys.observation),
            tensordict.get(keys.action),
            reward,
            nxt.get(keys.observation),
            not_terminated,
        )


def loss_kwargs(cfg, alpha, action_spec: TensorSpec) -> dict:
    """The keyword arguments every sacpipe SAC loss takes from its ``loss`` and ``alpha`` nodes."""
    return {
        "loss_function": cfg.loss_function,
        "gamma": cfg.gamma,
        "action_spec": action_spec,
        "diagnostics": cfg.diagnostics,
        **alpha_kwargs(alpha, action_spec),
    }
