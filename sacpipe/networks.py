"""Actor and critic networks, sized from the env specs.

The actor outputs a location and a scale per action dimension; :class:`~torchrl.modules.TanhNormal`
squashes the Gaussian sample with tanh and maps it affinely onto each dimension's
``[low, high]``, with the exact log-density of the study's eq. 12 (eq. 10 when the bounds are
±1): ``log π(a|s) = log p(u|s) − Σ_i [log((b_u − b_l)/2) + log(1 − tanh²(u_i))]``.
Deterministic evaluation acts with the squashed mean.

The critics are :class:`EnsembleMLP` s: the twin Q-networks are one module whose weights are
stacked along a leading member dimension, so each layer of both networks is one batched matmul
(``baddbmm``) instead of a ``vmap`` over functional copies. The hot paths (the losses, the lean
collector) call the networks on plain tensors; the TorchRL wrappers (``ProbabilisticActor``,
``ValueOperator``) serve evaluation, checkpoints and anything else that speaks TensorDict.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

from sacpipe.config import ACTIVATIONS, NetworkConfig

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def ensemble_forward(layers: Sequence[Tensor], x: Tensor, activation: Callable[[Tensor], Tensor]) -> Tensor:
    """Apply N stacked MLPs at once.

    Args:
        layers: ``[w_0, b_0, w_1, b_1, ...]`` with ``w_j`` of shape ``[N, in, out]`` and ``b_j`` of
            shape ``[N, 1, out]``.
        x: ``[B, in]`` (one input shared by every member) or ``[N, B, in]`` (one per member).
        activation: between layers, not after the last.

    Returns:
        ``[N, B, out]``.
    """
    depth = len(layers) // 2
    if x.dim() == 2:
        # A shared input as a stride-0 view, one baddbmm per layer: broadcasting matmul(x, w) + b
        # instead costs ~6% of a whole update here (its backward copies the broadcast).
        x = x.expand(layers[0].shape[0], -1, -1)
    for j in range(depth):
        x = torch.baddbmm(layers[2 * j + 1], x, layers[2 * j])
        if j < depth - 1:
            x = activation(x)
    return x


class EnsembleMLP(nn.Module):
    """``num_members`` independent MLPs with stacked weights (``weight_j``: ``[N, in, out]``).

    Each member is initialised as ``torch.nn.Linear`` initialises its layers. ``forward(*inputs)``
    concatenates its inputs on the last dim and returns ``[..., N]`` when ``out_features == 1``
    (one value per member), else ``[..., N, out_features]``.
    """

    def __init__(
        self,
        num_members: int,
        in_features: int,
        out_features: int,
        num_cells: Sequence[int],
        activation: str = "relu",
    ) -> None:
        super().__init__()
        self.num_members, self.out_features = num_members, out_features
        self.activation: Callable[[Tensor], Tensor] = getattr(F, activation)  # F.relu for "relu"
        sizes = [in_features, *num_cells, out_features]
        self.depth = len(sizes) - 1
        for j, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
            bound = 1 / math.sqrt(fan_in)  # nn.Linear's default: kaiming_uniform(a=√5) and its bias rule
            self.register_parameter(
                f"weight_{j}", nn.Parameter(torch.empty(num_members, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.register_parameter(
                f"bias_{j}", nn.Parameter(torch.empty(num_members, 1, fan_out).uniform_(-bound, bound))
            )

    @property
    def layer_names(self) -> list[str]:
        """Parameter names in :func:`ensemble_forward`'s order."""
        return [name for j in range(self.depth) for name in (f"weight_{j}", f"bias_{j}")]

    def layers(self, detach: bool = False) -> list[Tensor]:
        tensors = [getattr(self, name) for name in self.layer_names]
        return [t.detach() for t in tensors] if detach else tensors

    def apply_layers(self, layers: Sequence[Tensor], x: Tensor) -> Tensor:
        """:func:`ensemble_forward` with this module's activation: ``[N, B, out]``."""
        return ensemble_forward(layers, x, self.activation)

    def forward(self, *inputs: Tensor) -> Tensor:
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        batch_shape = x.shape[:-1]
        out = self.apply_layers(self.layers(), x.reshape(-1, x.shape[-1]))  # [N, B, out]
        out = out.movedim(0, 1)
        if self.out_features == 1:
            out = out.squeeze(-1)
        return out.reshape(*batch_shape, *out.shape[1:])


class TanhSquash(nn.Module):
    """The study's squashing onto ``[low, high]`` (eq. 10-12) on plain tensors, for the hot paths.

    ``a = c + h · tanh u`` with centre ``c = (b_u + b_l)/2`` and half-range ``h = (b_u − b_l)/2``,
    both buffers (they follow ``.to(device)``), and ``Σ_i log h_i`` kept for the log-density.
    """

    def __init__(self, low: Tensor, high: Tensor) -> None:
        super().__init__()
        low, high = low.detach().float(), high.detach().float()
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)
        self.register_buffer("log_half_range_sum", self.half_range.log().sum())

    def forward(self, u: Tensor) -> Tensor:
        return self.center + self.half_range * torch.tanh(u)

    def rsample(self, loc: Tensor, scale: Tensor) -> tuple[Tensor, Tensor]:
        """Reparameterized ã = squash(loc + scale · ε), ε ~ N(0, I), and log π(ã|s) by eq. 12.

        ``log π(a|s) = log N(u; loc, scale) − Σ_i [log h_i + log(1 − tanh² u_i)]``, with
        ``log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u))`` (exact and stable for large |u|): the
        density of TorchRL's ``TanhNormal(loc, scale, low, high)``, computed from u instead of
        inverting tanh (the loss transcription tests check it against eq. 12 written out).
        """
        eps = torch.randn_like(loc)
        u = loc + scale * eps
        log_prob = -(0.5 * eps.square() + scale.log() + LOG_SQRT_2PI) - 2 * (math.log(2) - u - F.softplus(-2 * u))
        return self(u), log_prob.sum(-1) - self.log_half_range_sum


def policy_net(actor: ProbabilisticActor) -> nn.Module:
    """The actor's plain module, observation → (loc, scale), sharing the actor's parameters."""
    return actor.module[0].module


def _obs_dim(observation_spec: TensorSpec) -> int:
    return observation_spec["observation"].shape[-1]


def make_actor(
    cfg: NetworkConfig, observation_spec: TensorSpec, action_spec: TensorSpec, body: nn.Module | None = None
) -> ProbabilisticActor:
    """The tanh-Gaussian policy π_φ(a|s) as a TorchRL ``ProbabilisticActor``; ``body`` (observation →
    2·dim(A) values) stands in for the plain MLP of ``cfg`` (a loss's own, such as CrossQ's renormalized one)."""
    act_dim = action_spec.shape[-1]
    if body is None:
        body = MLP(
            in_features=_obs_dim(observation_spec),
            out_features=2 * act_dim,
            num_cells=list(cfg.hidden_sizes),
            activation_class=getattr(nn, ACTIVATIONS[cfg.activation]),
        )
    head = NormalParamExtractor(scale_mapping=cfg.scale_mapping, scale_lb=cfg.scale_lb)
    module = TensorDictModule(nn.Sequential(body, head), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        # tanh_loc pinned (TorchRL's default, as its sota SAC script sets it): the loc is not squashed twice
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_qvalue(
    cfg: NetworkConfig, observation_spec: TensorSpec, action_spec: TensorSpec, num_members: int = 2
) -> ValueOperator:
    """The soft Q-networks Q_θ1..Q_θN(s, a) as one ensemble: ``state_action_value`` is ``[..., N]``."""
    net = EnsembleMLP(
        num_members,
        _obs_dim(observation_spec) + action_spec.shape[-1],
        1,
        list(cfg.hidden_sizes),
        cfg.activation,
    )
    return ValueOperator(net, in_keys=["observation", "action"])


def make_single_qvalue(cfg: NetworkConfig, observation_spec: TensorSpec, action_spec: TensorSpec) -> ValueOperator:
    """One Q-network as a TorchRL ``MLP`` (``SACLoss`` replicates it into its vmapped ensemble)."""
    net = MLP(
        in_features=_obs_dim(observation_spec) + action_spec.shape[-1],
        out_features=1,
        num_cells=list(cfg.hidden_sizes),
        activation_class=getattr(nn, ACTIVATIONS[cfg.activation]),
    )
    return ValueOperator(net, in_keys=["observation", "action"])


def make_value(cfg: NetworkConfig, observation_spec: TensorSpec) -> ValueOperator:
    """The soft value network V_ψ(s) of the study's SAC (``loss=value_sac``): ``state_value`` ``[..., 1]``."""
    net = EnsembleMLP(1, _obs_dim(observation_spec), 1, list(cfg.hidden_sizes), cfg.activation)
    return ValueOperator(net, in_keys=["observation"], out_keys=["state_value"])
