"""A trained policy to take away: ``python -m sacpipe.export RUN [--out DIR]``.

Writes the deterministic policy of a run's newest checkpoint that verifies (or of the checkpoint
named), observation → action, the squashed mean that evaluation acts with, in plain PyTorch:

* ``policy.json``: the spec: the layers in order (each a ``torch.nn`` class and its arguments), the
  observation and action sizes, the action bounds, and where the policy came from;
* ``policy_state_dict.pt``: the state dict of ``torch.nn.Sequential(*layers)`` (plain tensors, for
  ``torch.load(..., weights_only=True)``);
* ``policy.pt2``: a ``torch.export`` program of the whole policy, batch size free
  (``torch.export.load(path).module()(obs)``).

The action is ``(high + low)/2 + (high − low)/2 · tanh(loc)``, ``loc`` the first ``action_dim``
outputs of the layers. CrossQ's batch-renormalized layers act with their running statistics in
evaluation, which is ``torch.nn.BatchNorm1d`` in eval mode with the same ε: they are exported as that.
README.md shows how to load either file without sacpipe.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

FORMAT = "sacpipe-policy-1"
SPEC_FILE, STATE_FILE, PROGRAM_FILE = "policy.json", "policy_state_dict.pt", "policy.pt2"


class DeterministicPolicy(nn.Module):
    """``[B, observation_dim]`` → ``[B, action_dim]``: the squashed mean of the tanh-Gaussian policy."""

    def __init__(self, body: nn.Sequential, low: Tensor, high: Tensor) -> None:
        super().__init__()
        self.body = body
        self.action_dim = low.shape[-1]
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)

    def forward(self, observation: Tensor) -> Tensor:
        loc = self.body(observation)[..., : self.action_dim]
        return self.center + self.half_range * torch.tanh(loc)


def plain_layer(layer: nn.Module) -> tuple[nn.Module, dict[str, Any]]:
    """``(a torch.nn module that computes what layer computes in eval mode, its spec)``."""
    from sacpipe.losses.crossq.networks import BatchRenorm

    if isinstance(layer, nn.Linear):
        args = {"in_features": layer.in_features, "out_features": layer.out_features}
        return layer, {"type": "Linear", "args": args}
    if isinstance(layer, BatchRenorm):  # eval mode: (x − μ)/√(σ² + ε)·w + b, BatchNorm1d's
        norm = nn.BatchNorm1d(layer.num_features, eps=layer.eps)
        with torch.no_grad():
            for name in ("weight", "bias", "running_mean", "running_var"):
                getattr(norm, name).copy_(getattr(layer, name).reshape(-1))
        return norm, {"type": "BatchNorm1d", "args": {"num_features": layer.num_features, "eps": layer.eps}}
    if type(layer).__module__ == "torch.nn.modules.activation" and not list(layer.parameters()):
        return layer, {"type": type(layer).__name__, "args": {}}
    raise ValueError(f"cannot export a layer of type {type(layer).__name__}")


def deterministic_policy(actor: nn.Module, action_spec: Any) -> tuple[DeterministicPolicy, list[dict]]:
    """The plain-torch policy of a sacpipe actor (:func:`sacpipe.networks.make_actor`) and its layers' spec."""
    from sacpipe.networks import policy_net

    body = policy_net(actor)[0]  # the Sequential before NormalParamExtractor
    layers, spec = zip(*(plain_layer(layer) for layer in body), strict=True)
    plain = nn.Sequential(*[_copy(layer) for layer in layers]).eval()
    low, high = action_spec.space.low.detach().float(), action_spec.space.high.detach().float()
    return DeterministicPolicy(plain, low, high).eval(), list(spec)


def _copy(layer: nn.Module) -> nn.Module:
    import copy

    return copy.deepcopy(layer)


def export_policy(path: str | Path, out: Path | None = None) -> tuple[Path, dict]:
    """Export the policy of the checkpoint ``path`` names (a run, its checkpoints/ folder, or one)
    into ``out`` (default ``RUN/export``); ``(out, spec)``."""
    from sacpipe.checkpoint import find_checkpoint, load_components
    from sacpipe.envs import make_env
    from sacpipe.integrity import checkpoint_step
    from sacpipe.losses import make_policy
    from sacpipe.resume import saved_config
    from sacpipe.rundir import run_dir_of, write_json, written_whole

    checkpoint = find_checkpoint(path)
    cfg = saved_config(checkpoint)
    env = make_env(cfg.env, seed=0, device="cpu")
    try:
        actor = make_policy(cfg.loss, cfg.network, env.observation_spec, env.action_spec)
        load_components(checkpoint, {"actor": actor}, map_location="cpu")
        policy, layers = deterministic_policy(actor, env.action_spec)
        observation_dim = env.observation_spec["observation"].shape[-1]
    finally:
        env.close()
    spec = {
        "format": FORMAT,
        "env_id": cfg.env.id,
        "observation_dim": observation_dim,
        "action_dim": policy.action_dim,
        "action_low": (policy.center - policy.half_range).tolist(),
        "action_high": (policy.center + policy.half_range).tolist(),
        "layers": layers,
        "action": "(high + low)/2 + (high - low)/2 * tanh(loc), loc = the first action_dim outputs of the layers",
        "loss": cfg.loss.name,
        "checkpoint": str(checkpoint.resolve()),
        "env_step": checkpoint_step(checkpoint),
    }
    out = Path(out) if out is not None else run_dir_of(checkpoint) / "export"
    out.mkdir(parents=True, exist_ok=True)
    batch = torch.export.Dim("batch", min=1)
    program = torch.export.export(policy, (torch.zeros(2, observation_dim),), dynamic_shapes=({0: batch},))
    with written_whole(out / PROGRAM_FILE) as tmp:
        torch.export.save(program, tmp)
    with written_whole(out / STATE_FILE) as tmp:
        torch.save(policy.body.state_dict(), tmp)
    write_json(out / SPEC_FILE, spec)
    return out, spec


def main(argv: list[str] | None = None) -> int:
    from sacpipe.checkpoint import CheckpointLoadError
    from sacpipe.cli import Parser

    parser = Parser(
        prog="python -m sacpipe.export",
        description="Write a run's deterministic policy (observation -> action) in plain PyTorch: policy.json "
        "(its layers and action bounds), policy_state_dict.pt and policy.pt2 (a torch.export program), "
        "loadable without sacpipe (README.md shows how).",
    )
    parser.add_argument("path", type=Path, help="a run directory, its checkpoints/ folder, or one checkpoint")
    parser.add_argument("--out", type=Path, default=None, help="the folder to write (default: RUN/export)")
    argv = sys.argv[1:] if argv is None else argv
    if any(arg in ("out=", "--out=") for arg in argv) or argv[-1:] == ["--out"]:
        parser.error("--out needs a folder, e.g. --out cheetah_policy")  # not '.' by an empty value
    # out=DIR as evaluate takes it (a Hydra key there); a path holding '=' that exists stays a path
    as_flag = [["--out", arg[4:]] if arg.startswith("out=") and not Path(arg).exists() else [arg] for arg in argv]
    argv = [part for parts in as_flag for part in parts]
    args = parser.parse_args(argv)
    try:
        out, spec = export_policy(args.path, args.out)
    except (CheckpointLoadError, ValueError) as err:
        print(f"sacpipe: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"sacpipe: cannot write {err.filename or args.out}: {err.strerror or err}", file=sys.stderr)
        return 1
    print(
        f"{out}: the policy of {spec['checkpoint']} (env step {spec['env_step']}, {spec['env_id']}): "
        f"{SPEC_FILE}, {STATE_FILE}, {PROGRAM_FILE}"
    )
    return 0


if __name__ == "__main__":
    from sacpipe.cli import command

    command(main)
