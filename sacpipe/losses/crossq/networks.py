"""CrossQ's networks: batch renormalization on each network's input and after each hidden activation.

The placement is the authors' (adityab/CrossQ) and SBX's (``sbx/crossq/policies.py``): ``BRN → Linear
→ ReLU → BRN → … → Linear``, in the critics and in the actor. TorchRL's ``MLP(norm_class=...)`` puts
the norm between each Linear and its activation and none on the input, so it is not used here.

:class:`BatchRenorm` is TorchRL's :class:`~torchrl.modules.BatchRenorm1d` with three changes, each
checked against TorchRL's in ``tests/unit/test_crossq.py``:

* its warmup is a switch at ``warmup_steps`` (r and d free of their bounds' effect before, bounded
  by ``max_r`` and ``max_d`` after). TorchRL's factor ``num_batches_tracked // warmup_steps`` grows
  2, 3, … past twice the warmup, because the ``clamp_max`` that should cap the count returns a new
  tensor and changes nothing, so r = 1 + (r − 1)·k turns negative;
* ε defaults to the authors' 1e-3 (TorchRL's: 1e-5);
* the features are the last dimension and the batch the one before it, with statistics per leading
  index: ``[N, B, F]`` inputs of an ensemble of N critics keep N sets of statistics (TorchRL's takes
  dimension 1 as the features, as ``BatchNorm1d`` does, which for an ensemble is the batch).

Its running statistics are buffers updated in place, so the loss module's parameter TensorDicts and
every checkpoint see them; ``num_batches_tracked`` counts the train-mode passes.

Where it differs from the authors' Flax layer (SBX's ``BatchRenorm``), by little: the running
variance takes the unbiased batch variance (PyTorch's ``BatchNorm1d`` convention; a factor 512/511
at 2 × 256 rows), and after the warmup ε enters as in Ioffe's paper, ``(x − μ_B)/√(σ²_B + ε)·r + d``,
where Flax folds r and d into a mean and a variance first (the two differ only for features whose
variance is near r²ε, such as a constant observation entry).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchrl.data import TensorSpec
from torchrl.modules import BatchRenorm1d, ProbabilisticActor, ValueOperator

from sacpipe.config import ACTIVATIONS, NetworkConfig
from sacpipe.networks import EnsembleMLP, make_actor


class BatchRenorm(BatchRenorm1d):
    """Batch renormalization (Ioffe, 2017) over the batch dimension ``-2`` of ``[..., B, F]``.

    Train mode: ``x̂ = (x − μ_B) / σ_B · r + d`` with ``σ_B = √(σ²_B + ε)``, ``r = clip(σ_B / σ,
    1/r_max, r_max)`` and ``d = clip((μ_B − μ) / σ, −d_max, d_max)`` (both without gradient), where
    ``r = 1, d = 0`` (batch norm) until ``warmup_steps`` train-mode passes have been counted; then the
    running statistics move toward the batch's by ``momentum`` (PyTorch's convention: Flax's 0.99 is
    0.01 here). Eval mode: ``x̂ = (x − μ) / σ`` with the running statistics. Then ``weight · x̂ + bias``.

    Args:
        num_features: F.
        members: N for an ensemble's ``[N, B, F]`` inputs (statistics and affine parameters per
            member); ``None`` for ``[B, F]`` (or a single ``[F]`` in eval mode).
        momentum, eps, max_r, max_d, warmup_steps: as above.
    """

    def __init__(
        self,
        num_features: int,
        *,
        members: int | None = None,
        momentum: float = 0.01,
        eps: float = 1e-3,
        max_r: float = 3.0,
        max_d: float = 5.0,
        warmup_steps: int = 100_000,
    ) -> None:
        super().__init__(num_features, momentum=momentum, eps=eps, max_r=max_r, max_d=max_d, warmup_steps=warmup_steps)
        if members is not None:
            shape = (members, 1, num_features)
            self.running_mean = torch.zeros(shape)
            self.running_var = torch.ones(shape)
            self.weight = nn.Parameter(torch.ones(shape))
            self.bias = nn.Parameter(torch.zeros(shape))

    def forward(self, x: Tensor, weight: Tensor | None = None, bias: Tensor | None = None) -> Tensor:
        """``x`` normalized; ``weight`` and ``bias`` stand in for the module's own (e.g. detached)."""
        weight = self.weight if weight is None else weight
        bias = self.bias if bias is None else bias
        running_std = (self.running_var + self.eps).sqrt()
        if not self.training:
            return (x - self.running_mean) / running_std * weight + bias
        mean = x.mean(-2, keepdim=True)
        centered = x - mean
        # the biased variance from the centred batch: Tensor.var over the batch dimension of an
        # ensemble's [N, 2B, F] cost 0.5 ms a call here, about a tenth of a whole CrossQ update
        var = centered.square().mean(-2, keepdim=True)
        std = (var + self.eps).sqrt()
        warm = (self.num_batches_tracked >= self.warmup_steps).to(x.dtype)  # 0 then 1, never more
        r = (std.detach() / running_std).clamp(1 / self.max_r, self.max_r)
        d = ((mean.detach() - self.running_mean) / running_std).clamp(-self.max_d, self.max_d)
        x_hat = centered / std * (1 + (r - 1) * warm) + d * warm
        with torch.no_grad():
            n = x.shape[-2]
            mean, var = mean.reshape(self.running_mean.shape), var.reshape(self.running_var.shape)
            self.running_mean.lerp_(mean, self.momentum)
            self.running_var.lerp_(var * (n / max(n - 1, 1)), self.momentum)  # unbiased, as BatchNorm1d's
            self.num_batches_tracked += 1
        return x_hat * weight + bias


def renorm_kwargs(renorm) -> dict:
    """:class:`BatchRenorm`'s keyword arguments from a ``loss.renorm`` node."""
    return {
        "momentum": renorm.momentum,
        "eps": renorm.eps,
        "max_r": renorm.max_r,
        "max_d": renorm.max_d,
        "warmup_steps": renorm.warmup_steps,
    }


class RenormEnsembleMLP(EnsembleMLP):
    """N critics with stacked weights (as :class:`~sacpipe.networks.EnsembleMLP`) and a
    :class:`BatchRenorm` per member on the input and after each hidden activation."""

    def __init__(
        self,
        num_members: int,
        in_features: int,
        out_features: int,
        num_cells: Sequence[int],
        activation: str = "relu",
        **renorm: float,
    ) -> None:
        super().__init__(num_members, in_features, out_features, num_cells, activation)
        self.norms = nn.ModuleList(
            BatchRenorm(width, members=num_members, **renorm) for width in [in_features, *num_cells]
        )

    def apply_layers(self, layers: Sequence[Tensor], x: Tensor, *, detach: bool = False) -> Tensor:
        """``[N, B, out]``; ``detach``: the norms' affine parameters enter without gradient too."""
        if x.dim() == 2:
            x = x.expand(self.num_members, -1, -1)
        for j, norm in enumerate(self.norms):
            affine = (norm.weight.detach(), norm.bias.detach()) if detach else (None, None)
            x = norm(x, *affine)
            x = torch.baddbmm(layers[2 * j + 1], x, layers[2 * j])
            if j < self.depth - 1:
                x = self.activation(x)
        return x


def make_renorm_qvalue(
    hidden_sizes: Sequence[int],
    network: NetworkConfig,
    renorm,
    observation_spec: TensorSpec,
    action_spec: TensorSpec,
    num_members: int,
) -> ValueOperator:
    """CrossQ's critics Q_θ1..Q_θN(s, a) of ``hidden_sizes`` (``loss.critic_hidden_sizes``)."""
    in_features = observation_spec["observation"].shape[-1] + action_spec.shape[-1]
    net = RenormEnsembleMLP(
        num_members, in_features, 1, list(hidden_sizes), network.activation, **renorm_kwargs(renorm)
    )
    return ValueOperator(net, in_keys=["observation", "action"])


def renorm_mlp(
    in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str, renorm
) -> nn.Sequential:
    """``BRN → Linear → act → BRN → … → Linear``: the actor's body."""
    sizes = [in_features, *hidden_sizes]
    layers: list[nn.Module] = []
    for fan_in, fan_out in itertools.pairwise(sizes):
        layers += [BatchRenorm(fan_in, **renorm_kwargs(renorm)), nn.Linear(fan_in, fan_out)]
        layers.append(getattr(nn, ACTIVATIONS[activation])())
    layers += [BatchRenorm(sizes[-1], **renorm_kwargs(renorm)), nn.Linear(sizes[-1], out_features)]
    return nn.Sequential(*layers)


def make_renorm_actor(
    network: NetworkConfig, renorm, observation_spec: TensorSpec, action_spec: TensorSpec
) -> ProbabilisticActor:
    """The tanh-Gaussian policy of :func:`sacpipe.networks.make_actor` with CrossQ's renormalized body.

    It is built in eval mode: collection, evaluation and the next action of the critics' target
    use the running statistics; the actor's own loss switches it to train mode for its pass.
    """
    in_features, act_dim = observation_spec["observation"].shape[-1], action_spec.shape[-1]
    body = renorm_mlp(in_features, 2 * act_dim, network.hidden_sizes, network.activation, renorm)
    return make_actor(network, observation_spec, action_spec, body=body).eval()
