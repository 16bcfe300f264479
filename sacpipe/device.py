"""Where a run computes: the device, whether its networks and buffer fit there, its RNG states."""

from __future__ import annotations

import os
import random
import sys

import numpy as np
import torch
from omegaconf import DictConfig
from torch.overrides import TorchFunctionMode
from torchrl.checkpoint import GlobalRNGState

from sacpipe.config import ConfigError


class DeviceRNGState(GlobalRNGState):
    """TorchRL's process-wide RNG state, restorable where the checkpoint's GPUs are not: a run
    trained on CUDA resumes on the CPU (``device=cpu``, an allowed override) without its CUDA
    generators, and on fewer visible GPUs with the first ones; such a run is then not
    step-for-step the one that would have gone on, as after any change of device."""

    def load_state_dict(self, state_dict: dict) -> None:
        cuda = state_dict.get("torch_cuda")
        if cuda is None:
            super().load_state_dict(state_dict)
            return
        visible = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if len(cuda) > visible:
            print(
                f"sacpipe: the checkpoint holds the RNG state of {len(cuda)} CUDA device(s), {visible} visible "
                "here: the others are dropped, so the resumed run is not step-for-step identical",
                file=sys.stderr,
            )
        kept = {key: value for key, value in state_dict.items() if key != "torch_cuda"}
        if visible and len(cuda):
            kept["torch_cuda"] = list(cuda)[:visible]
        super().load_state_dict(kept)


def prepare_process(cfg: DictConfig) -> torch.device:
    """A run's device (made the current one on CUDA), its torch threads, and every global RNG seeded
    from ``cfg.seed``; returns the device."""
    device = resolve_device(cfg.device)
    if device.type == "cuda":  # device=cuda:N: CUDA graphs record on the current device's streams
        torch.cuda.set_device(device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)  # unused by sacpipe itself; seeded (and checkpointed) for any env that draws from it
    random.seed(cfg.seed)
    return device


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA when available, else CPU; anything else is taken as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def memory_bytes(device: torch.device) -> int:
    """The device's whole memory: the GPU's for CUDA, else the machine's RAM."""
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def available_bytes(device: torch.device) -> int | None:
    """What the device has free now: CUDA's free memory, else the kernel's ``MemAvailable``
    (what can be allocated without swapping); None where neither can be read."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


class _ShapesOnly(TorchFunctionMode):
    """Inside ``torch.device("meta")``: ``Tensor.item()`` of a meta tensor gives 0.0, so that code
    that reads a number while building (TorchRL re-samples each Q copy between its min and max, a
    scale mapping precomputes a constant) builds; only the shapes are used."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func is torch.Tensor.item and args[0].is_meta:
            return 0.0
        return func(*args, **(kwargs or {}))


def network_bytes(cfg: DictConfig, observation_spec, action_spec) -> int:
    """What training the configured actor and loss takes in fp32: each trained tensor with its
    gradient and Adam's two moments, plus the target copies and buffers. Counted on PyTorch's
    meta device (shapes only), from the same factories that build them, so every loss counts
    its own networks."""
    from sacpipe.losses import make_loss, make_policy

    with torch.device("meta"), _ShapesOnly():
        actor = make_policy(cfg.loss, cfg.network, observation_spec, action_spec)
        loss = make_loss(cfg.loss, cfg.alpha, cfg.network, observation_spec, action_spec, actor)
    trained = {id(p): p.numel() for params, _ in loss.optimizer_groups().values() for p in params}
    stored = {id(t): t.numel() for t in loss.state_dict(keep_vars=True).values() if isinstance(t, torch.Tensor)}
    held = sum(n for key, n in stored.items() if key not in trained)
    return 4 * (4 * sum(trained.values()) + held)


def check_memory(cfg: DictConfig, observation_spec, action_spec, device: torch.device) -> None:
    """Refuse network sizes or a replay buffer that cannot fit in the device's memory, before
    anything is allocated: torch would otherwise fail with an allocator error, or (memory being
    overcommitted on Linux) the kernel kill the process hours later as the buffer fills.

    What fits in the whole memory but not in what is free now (other runs, other programs) is
    warned of, not refused: the buffer fills over the run, and what is free changes meanwhile.

    Raises:
        ConfigError: naming ``network.hidden_sizes`` or ``buffer.size``.
    """
    total, gb = memory_bytes(device), 1024**3
    where = f"{total / gb:.1f} GB of {'GPU memory' if device.type == 'cuda' else 'memory'} here"
    needed = network_bytes(cfg, observation_spec, action_spec)
    if needed > total:
        raise ConfigError(
            "network.hidden_sizes",
            list(cfg.network.hidden_sizes),
            f"networks that fit in memory: these need {needed / gb:,.1f} GB to train, with {where}",
        )
    obs_dim, act_dim = observation_spec["observation"].shape[-1], action_spec.shape[-1]
    transition = 4 * (2 * obs_dim + act_dim + 1) + 3  # observation, action, next observation, reward, 3 flags
    if cfg.buffer.size * transition > total:
        raise ConfigError(
            "buffer.size",
            cfg.buffer.size,
            f"at most {total // transition:,} transitions of {cfg.env.id} ({transition} bytes each) in the {where}",
        )
    free = available_bytes(device)
    full = needed + cfg.buffer.size * transition
    if free is not None and full > free:
        print(
            f"sacpipe: this run needs {full / gb:,.1f} GB when its buffer is full (buffer.size={cfg.buffer.size:,}), "
            f"and {free / gb:,.1f} GB of the {where} is free now: it may be killed for memory as the buffer fills",
            file=sys.stderr,
        )
