"""One SAC update: the losses, their gradients, Adam's step and the soft target update.

:class:`Update` owns what a gradient step needs and nothing else: the optimizer over the groups
the loss declares (:meth:`~sacpipe.losses.base.SoftActorCriticLoss.optimizer_groups`), TorchRL's
``SoftUpdate`` of the targets, the ``torch.compile`` / CUDA-graph wrapping of the whole step, the
divergence checks, and a session's reset (:meth:`reset_session`, which the loss defines).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
from tensordict import TensorDictBase
from tensordict.nn import CudaGraphModule
from torchrl.objectives import LossModule, SoftUpdate

from sacpipe.config import AlphaConfig, OptimConfig

CUDAGRAPH_WARMUP = 5  # eager updates before CudaGraphModule records one (TorchRL's sota SAC script)
OBJECTIVE_KEY = "_objective"  # the update's summed loss, inside the TensorDict a CUDA graph returns


class LerpSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate``, θ̄ ← θ̄ + τ (θ − θ̄), as one ``torch._foreach_lerp_`` over every
    target tensor: the kernel ``SoftUpdate``'s TensorDict ``lerp_`` ends in, without the two
    ``.data`` TensorDicts built around it on every call: half the time for twin-Q SAC's critics
    here (35 against 71 µs, docs/BENCHMARKS.md). The pairs are read from ``SoftUpdate``'s own
    TensorDicts on each call, so a loaded or moved loss module is followed as ``SoftUpdate`` follows it."""

    def step(self) -> None:
        if not self.initialized:
            super().step()  # TorchRL's own error
        for name in self._target_names:
            getattr(self.loss_module, name)  # TorchRL's: fills lazily built targets on first use
        sources, targets = [], []
        for key, source in self._sources.items():
            target = self._targets.get(f"target_{key}")
            for name, tensor in source.items(True, True):
                moving = target.get(name)
                if moving.requires_grad:
                    raise RuntimeError("the target parameter is part of a graph.")  # TorchRL's check
                sources.append(tensor.data)
                targets.append(moving.data)
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


class DivergenceError(FloatingPointError):
    """A loss, a parameter or α became NaN or infinite; the run stops before saving it."""


def learning_rates(optim: OptimConfig, alpha: AlphaConfig) -> dict[str, float | None]:
    """The learning rate of each kind of optimizer group a loss may declare."""
    return {"actor": optim.actor_lr, "critic": optim.critic_lr, "alpha": getattr(alpha, "lr", None)}


def make_optimizer(
    optim: OptimConfig, alpha: AlphaConfig, loss: LossModule, *, capturable: bool = False
) -> torch.optim.Adam:
    """One Adam over the loss's ``optimizer_groups()``, each with the learning rate of its kind.

    ``optim.fused`` uses PyTorch's fused Adam kernel (one kernel for every tensor of every group,
    the same update rule): 0.2-0.8 ms per step here against ~0.9 ms for the per-tensor loop.
    ``capturable`` keeps Adam's step counts on the parameters' device, as CUDA graphs need.
    """
    lrs = learning_rates(optim, alpha)
    param_groups = [
        {"name": name, "params": params, "lr": lrs[kind]}
        | ({"betas": betas} if (betas := loss.adam_betas.get(name)) else {})
        for name, (params, kind) in loss.optimizer_groups().items()
    ]
    return torch.optim.Adam(param_groups, fused=optim.fused or None, capturable=capturable)


def reset_adam_state(optimizer: torch.optim.Optimizer, param: torch.Tensor) -> None:
    """Fresh Adam moments and step count for ``param``, written in place: the same numbers as a new
    state, in the same tensors (which a recorded CUDA graph keeps using)."""
    with torch.no_grad():
        for value in optimizer.state.get(param, {}).values():
            if isinstance(value, torch.Tensor):
                value.zero_()


def compile_mode(mode: str | None, device: torch.device, cudagraphs: bool) -> str:
    """``torch.compile``'s mode for ``compile_mode``: as given, else TorchRL's sota rule on CUDA
    (``reduce-overhead``, or ``default`` when ``CudaGraphModule`` records the graph), ``default`` on CPU."""
    if mode is not None:
        return mode
    return "reduce-overhead" if device.type == "cuda" and not cudagraphs else "default"


class Update:
    """The gradient step of a run: ``update(batch, index)`` returns the loss module's outputs (detached).

    What it does for a loss, the loss declares (:class:`~sacpipe.losses.temperature.TrainedGroups`):
    its optimizer groups and Adam's betas, its stages (each backpropagated and stepped in turn), a
    policy delay (the actor's stage every ``policy_delay``-th update), whether it has targets for
    ``SoftUpdate`` to move, and its session reset.

    Args:
        loss: the loss module.
        optim: the ``optim`` node; ``alpha``: the ``alpha`` node (α's learning rate).
        tau: the soft target update rate (``loss.tau``) of a loss with targets; ``None`` for one without.
        device: where the networks live.
        compile: ``torch.compile`` the whole step; ``mode``: its mode (see :func:`compile_mode`).
        cudagraphs: replay the whole step as one CUDA graph (tensordict's ``CudaGraphModule``).
        grad_norms: also return each optimizer group's gradient norm (``grad_norm_<group>``).
    """

    def __init__(
        self,
        loss: LossModule,
        optim: OptimConfig,
        alpha: AlphaConfig,
        *,
        tau: float | None,
        device: torch.device,
        compile: bool = False,
        mode: str | None = None,
        cudagraphs: bool = False,
        grad_norms: bool = False,
    ) -> None:
        self.loss = loss
        self.optimizer = make_optimizer(optim, alpha, loss, capturable=cudagraphs)
        if loss.has_targets and tau is None:
            raise ValueError(f"{type(loss).__name__} has target networks: give their update rate tau")
        self.target_updater = LerpSoftUpdate(loss, tau=tau) if loss.has_targets else None
        self.device = device
        self._grad_norms = grad_norms
        mode = compile_mode(mode, device, cudagraphs) if compile else None
        # one step function per kind of update (with the actor's stage, without), each compiled or
        # recorded on its own: which one runs is known before the step, never read from a tensor
        self._step_fns = {
            due: self._wrap(partial(self._step, actor_due=due), compile, mode, cudagraphs) for due in (True, False)
        }

    def actor_due(self, index: int) -> bool:
        """Whether update ``index`` (0-based, counted over the run) trains the actor and α: every
        ``policy_delay``-th, the 3rd, 6th, … for a delay of 3 (SBX's ``(n_updates + 1) % policy_delay == 0``)."""
        return (index + 1) % self.loss.policy_delay == 0

    def __call__(self, batch: TensorDictBase, index: int) -> TensorDictBase:
        """Update ``index`` of the run: each of the loss's stages stepped in turn, then the soft target update.

        Raises:
            DivergenceError: if the objective is NaN or infinite. The check follows the step (the
                same in eager, compiled and CUDA-graph mode), so the parameters in memory are then
                spoiled, but they are never saved: the run stops with its last good checkpoint.
        """
        out, objective = self._step_fns[self.actor_due(index)](batch)
        if not torch.isfinite(objective):
            raise DivergenceError(self._what_diverged(out))
        return out

    def reset_session(self) -> None:
        """What the loss resets when a training session starts that asks for it (α to its start)."""
        self.loss.reset_session(self.optimizer)

    def check_parameters(self) -> None:
        """Every tensor of the loss module (networks, targets, α) must be finite before it is saved."""
        for name, tensor in self.loss.state_dict().items():
            if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                raise DivergenceError(f"parameter {name} holds NaN or inf")

    def _what_diverged(self, out: TensorDictBase) -> str:
        bad = [f"{key} = {value.item()}" for key, value in out.items() if not torch.isfinite(value).all()]
        log_alpha = self.loss.log_alpha
        if not torch.isfinite(log_alpha).all():
            bad.append(f"alpha = {log_alpha.detach().exp().item()}")
        return ", ".join(bad) or "the objective is not finite"

    def _step(self, batch: TensorDictBase, actor_due: bool) -> tuple[TensorDictBase, torch.Tensor]:
        """The whole update, as one function for ``torch.compile`` and CUDA graphs: for each of the
        loss's stages its losses, their gradients and Adam's step (a group without gradients is not
        stepped), then the target update; returns the losses and their sum."""
        outs, total = [], 0
        for out in self.loss.stages(batch, actor_due):
            objective = sum(value for key, value in out.items() if key.startswith("loss_"))
            self.optimizer.zero_grad(set_to_none=True)
            objective.backward()
            if self._grad_norms:
                out = out.detach()
                for group in self.optimizer.param_groups:
                    grads = [p.grad for p in group["params"] if p.grad is not None]
                    if grads:
                        out[f"grad_norm_{group['name']}"] = torch.nn.utils.get_total_norm(grads)
            self.optimizer.step()
            outs.append(out.detach())
            total = total + objective.detach()
        if self.target_updater is not None:
            self.target_updater.step()
        out = outs[0]
        for more in outs[1:]:
            out.update(more)
        return out, total

    def _wrap(
        self, step: Callable, compile: bool, mode: str | None, cudagraphs: bool
    ) -> Callable[[TensorDictBase], tuple[TensorDictBase, torch.Tensor]]:
        """``_step`` as configured: eager (default), ``torch.compile``, or tensordict's
        ``CudaGraphModule`` (warm-up calls, then one recorded graph replayed per update), as in
        TorchRL's sota SAC script. Unlike that script, the compiled update runs from the first
        update on (no eager update first): a resumed run then runs the same compiled code at the
        same update as an uninterrupted one, which keeps resume exact. Under ``reduce-overhead`` on
        CUDA (inductor's own CUDA graphs) each call marks a new step and clones the outputs, whose
        buffers the next replay reuses."""
        if compile:
            step = torch.compile(step, mode=mode)
            if self.device.type == "cuda" and mode == "reduce-overhead":
                compiled = step

                def step(batch: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
                    torch.compiler.cudagraph_mark_step_begin()
                    out, objective = compiled(batch)
                    return out.clone(), objective.clone()

        if cudagraphs:
            # CudaGraphModule records only functions that return a TensorDict (a tuple is refused
            # when it captures): the objective rides in the losses' TensorDict and is taken out again.
            unpacked = step

            def packed(batch: TensorDictBase) -> TensorDictBase:
                out, objective = unpacked(batch)
                return out.set(OBJECTIVE_KEY, objective)

            graph = CudaGraphModule(packed, in_keys=[], out_keys=[], warmup=CUDAGRAPH_WARMUP, device=self.device)

            def step(batch: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
                out = graph(batch)
                return out.exclude(OBJECTIVE_KEY), out[OBJECTIVE_KEY]

        return step
