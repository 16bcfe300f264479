"""Validation of a composed config: every value and cross-field rule, before anything is built.

OmegaConf checks types when Hydra composes the config (``total_steps=abc`` fails there);
:func:`validate` checks values, keys and cross-field rules and raises
:class:`~sacpipe.config.ConfigError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import is_dataclass
from typing import Any, get_args, get_origin, get_type_hints

from omegaconf import DictConfig, OmegaConf

from sacpipe.config import (
    ACTIVATIONS,
    COLLECTOR_KINDS,
    COMPILE_MODES,
    ENV_KWARGS_SET_BY_SACPIPE,
    LOGGER_BACKENDS,
    LOSS_FUNCTIONS,
    SEED_MAX,
    THREADS_MAX,
    VIDEO_FORMATS,
    WANDB_MODES,
    Config,
    ConfigError,
)
from sacpipe.losses.registry import losses
from sacpipe.messages import first_line
from sacpipe.schemas import group_schema, group_schemas


def _positive_int(key: str, value: Any, *, zero: bool = False) -> None:
    low = 0 if zero else 1
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(key, value, f"an integer >= {low}")


def _positive_float(key: str, value: Any) -> None:
    if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise ConfigError(key, value, "a finite number > 0")


def _unit_interval(key: str, value: Any, *, closed_low: bool) -> None:
    ok = isinstance(value, int | float) and (0 <= value <= 1 if closed_low else 0 < value <= 1)
    if not ok:
        raise ConfigError(key, value, "a number in [0, 1]" if closed_low else "a number in (0, 1]")


def _choice(key: str, value: Any, allowed: Iterable[str]) -> None:
    if value not in allowed:
        raise ConfigError(key, value, "one of " + ", ".join(allowed))


def _check_seed(value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise ConfigError("seed", value, f"an integer in [0, {SEED_MAX}] (numpy's seed range)")


def _schema_keys(schema: type, prefix: str = "") -> list[str]:
    """Every dotted key of a schema (a free-form dict's own keys excluded)."""
    keys = []
    for name, hint in get_type_hints(schema).items():
        keys.append(prefix + name)
        inner = get_args(hint)[0] if get_origin(hint) is list else hint
        if is_dataclass(inner):
            keys += _schema_keys(inner, f"{prefix}{name}.")
    return keys


def _unknown_key(key: str, value: Any, siblings: list[str], option: str | None, schema: type = Config) -> ConfigError:
    """The refusal of a key the schema lacks: another option of its group that has it, or the
    closest key (at the same level, else anywhere by its last part). ``option`` is the group's
    chosen option where known; only the main config (``schema`` :class:`Config`) has groups."""
    group, _, leaf = key.partition(".")
    choice = group_schemas().get(group) if schema is Config else None
    if isinstance(choice, tuple) and leaf:  # a group whose options differ in keys
        others = [o for o, cls in choice[1].items() if leaf.partition(".")[0] in get_type_hints(cls) and o != option]
        if not others:  # a misspelling, maybe of another option's key (alpha.valu with alpha=auto)
            options = {f"{group}.{k}": o for o, cls in choice[1].items() for k in _schema_keys(cls)}
            close = difflib.get_close_matches(key, [*siblings, *options], n=1)
            if close and close[0] not in siblings and options[close[0]] != option:
                return ConfigError(
                    key, value, f"no such key; did you mean {close[0]}, a key of {group}={options[close[0]]}?"
                )
        if others:
            named = f"{group}={' / '.join(others)}"
            if option is None:
                return ConfigError(
                    key, value, f"a key of {named}, not of the {group} chosen (give {group}={others[0]})"
                )
            return ConfigError(
                key, value, f"a key of {named}, not of the chosen {group}={option} (give {group}={others[0]} instead)"
            )
    close = difflib.get_close_matches(key, siblings, n=1)
    if not close:
        everywhere = _schema_keys(schema)
        last = [k.rpartition(".")[2] for k in everywhere]
        close = [everywhere[last.index(m)] for m in difflib.get_close_matches(key.rpartition(".")[2], last, n=1)]
    where = f"{key.rpartition('.')[0]} has no such key" if "." in key else "no such key"
    return ConfigError(key, value, where + (f"; did you mean {close[0]}?" if close else ""))


def _node_keys(schema: type, prefix: str = "") -> dict[str, bool]:
    """Every dotted key of a schema that holds keys: ``{key: whether it is a free-form dict}``."""
    nodes = {}
    for name, hint in get_type_hints(schema).items():
        inner = get_args(hint)[0] if get_origin(hint) is list else hint
        if is_dataclass(inner):
            nodes[prefix + name] = False
            nodes.update(_node_keys(inner, f"{prefix}{name}."))
        elif get_origin(hint) is dict or hint is dict:
            nodes[prefix + name] = True
    return nodes


def misspelled_node(key: str, value: Any, schema: type, option: str | None = None) -> ConfigError | None:
    """The refusal of a key below a node the schema lacks (``env.kwarg.x``), naming the closest node
    at that level and the key under it (``+env.kwargs.x``: a free-form dict takes new keys with ``+``);
    None where no node is close. ``option``: the chosen option of the key's group, where known."""
    nodes, parts = _node_keys(schema), key.split(".")
    choice = group_schemas().get(parts[0]) if schema is Config else None
    if isinstance(choice, tuple) and option in choice[1]:  # the chosen option's own nodes (loss.renorm)
        nodes.update(_node_keys(choice[1][option], f"{parts[0]}."))
    for depth in range(1, len(parts)):
        node = ".".join(parts[:depth])
        if node in nodes:
            continue
        above = ".".join(parts[: depth - 1])
        level = [k for k in nodes if k.rpartition(".")[0] == above]
        close = difflib.get_close_matches(node, level, n=1)
        if not close:
            return None
        meant = ".".join([close[0], *parts[depth:]])
        plus = f" ({close[0]} takes new keys with +)" if nodes[close[0]] else ""
        where = f"{above} has no {parts[depth - 1]}" if above else f"no key {node}"
        return ConfigError(key, value, f"{where}; did you mean {'+' if plus else ''}{meant}?{plus}")
    return None


def unknown_key_error(key: str, value: Any, schema: type, option: str | None = None) -> ConfigError:
    """The refusal of ``key=value`` whose key ``schema`` lacks (Hydra's "Could not override"):
    the other options of its group that have it (``option``: the one chosen, where known), else
    the closest key at its level (of the chosen option's schema, where known), else anywhere."""
    parent, group = key.rpartition(".")[0], key.partition(".")[0]
    known = _schema_keys(schema)
    choice = group_schemas().get(group) if schema is Config else None
    if isinstance(choice, tuple) and option in choice[1]:  # the chosen option's keys, not the group's shared ones
        known = [k for k in known if k.partition(".")[0] != group] + _schema_keys(choice[1][option], f"{group}.")
    if parent and parent not in known and (wrong := misspelled_node(key, value, schema, option)) is not None:
        return wrong
    siblings = [k for k in known if k.rpartition(".")[0] == parent]
    return _unknown_key(key, value, siblings, option, schema)


def check_keys(cfg: DictConfig) -> None:
    """Every key of ``cfg`` is one of its schema's, the schema of each group's chosen option.

    Hydra refuses an unknown ``key=value``, but ``+key=value`` adds a key to any node (that is
    what ``+`` means in Hydra), so that a typo (``+total_step=3000``) or a key of another option
    (``+alpha.value=0.2`` with ``alpha=auto``) would be kept and never read. Free-form dicts
    (``env.kwargs``) take any key.

    Raises:
        ConfigError: naming the key, and the closest one the schema has.
    """

    schemas = group_schemas()

    def walk(node: Any, schema: type, prefix: str, option: str | None) -> None:
        hints = get_type_hints(schema)
        for key, value in node.items():
            dotted = prefix + str(key)
            if key not in hints:
                raise _unknown_key(dotted, value, [prefix + k for k in hints], option)
            hint = hints[key]
            if prefix == "" and key in schemas and isinstance(value, dict):
                choice = schemas[key]
                chosen = None if isinstance(choice, type) else value.get(choice[0])
                walk(value, group_schema(key, value), dotted + ".", chosen)
            elif is_dataclass(hint) and isinstance(value, dict):
                walk(value, hint, dotted + ".", None)
            elif get_origin(hint) is list and is_dataclass(get_args(hint)[0]) and isinstance(value, list):
                for i, item in enumerate(value):
                    if isinstance(item, dict):
                        walk(item, get_args(hint)[0], f"{dotted}[{i}].", None)

    walk(OmegaConf.to_container(cfg, resolve=False), Config, "", None)


def _leaves_of(node: Any, key: str) -> Iterable[tuple[str, Any]]:
    """``(dotted key, value)`` of each scalar in a container of dicts and lists."""
    if isinstance(node, dict):
        for name, value in node.items():
            yield from _leaves_of(value, f"{key}.{name}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaves_of(value, f"{key}[{i}]")
    else:
        yield key, node


def _check_env(cfg: DictConfig) -> None:
    if OmegaConf.is_missing(cfg.env, "id"):
        raise ConfigError("env.id", "???", "a gymnasium id, e.g. env.id=Hopper-v5 (required with env=gym)")
    import gymnasium as gym

    if cfg.env.id not in gym.registry:
        raise ConfigError("env.id", cfg.env.id, "an id registered in gymnasium (see gymnasium.registry)")
    if cfg.env.max_episode_steps is not None:
        _positive_int("env.max_episode_steps", cfg.env.max_episode_steps)
    # No env takes a NaN (a NaN weight makes every reward NaN: the run would end as "diverged"); inf it
    # may (Hopper's healthy_z_range ends at inf).
    for key, value in _leaves_of(OmegaConf.to_container(cfg.env.kwargs), "env.kwargs"):
        if isinstance(value, float) and math.isnan(value):
            raise ConfigError(key, value, "a number, not NaN")
    for key, instead in ENV_KWARGS_SET_BY_SACPIPE.items():
        if key in cfg.env.kwargs:
            raise ConfigError(
                f"env.kwargs.{key}", cfg.env.kwargs[key], f"not given here: sacpipe sets it; give {instead}"
            )


def _check_scale_mapping(name: str) -> None:
    """A name tensordict's ``mappings`` knows (it raises only as the actor is built, a traceback);
    for ``biased_softplus_{bias}[_{min_val}]``, a bias above its floor (else the std starts at the floor)."""
    from tensordict.nn.utils import biased_softplus, mappings

    allowed = "softplus, exp, relu, expln, none, biased_softplus_{bias} or biased_softplus_{bias}_{min_val}"
    try:
        mapping = mappings(name)
    except (NotImplementedError, ValueError):
        raise ConfigError("network.scale_mapping", name, allowed) from None
    if isinstance(mapping, biased_softplus) and name != "biased_softplus":
        bias = float(name.split("_")[2])
        if not (math.isfinite(bias) and 0 <= mapping.min_val < bias):
            raise ConfigError(
                "network.scale_mapping",
                name,
                f"a biased_softplus whose bias (the std at 0) is above its min_val "
                f"({mapping.min_val:g}), and min_val >= 0",
            )


def _check_wandb_project(project: str) -> None:
    """A project name wandb takes, by wandb's own rules (its settings refuse some characters and
    lengths when the logger is made)."""
    import wandb
    from wandb.errors import UsageError

    try:
        wandb.Settings(project=project)
    except UsageError as err:
        raise ConfigError("logger.project", project, f"a name wandb takes ({first_line(err)})") from None


def _check_device(device: str) -> None:
    if device == "cpu":
        return
    if device != "auto" and not (device == "cuda" or device.startswith("cuda:")):
        raise ConfigError("device", device, "auto, cpu, cuda or cuda:N")
    import torch

    if not torch.cuda.is_available():
        if device == "auto":
            return
        raise ConfigError("device", device, "auto or cpu: no CUDA GPU is available on this machine")
    index = device.partition(":")[2]
    if index and (not index.isdigit() or int(index) >= torch.cuda.device_count()):
        raise ConfigError("device", device, f"cuda:0 .. cuda:{torch.cuda.device_count() - 1}")
    _check_cuda_arch(device, int(index) if index else torch.cuda.current_device())


def _check_cuda_arch(device: str, index: int) -> None:
    """A GPU that this torch build has no kernels for fails only at its first kernel ("no kernel
    image is available"), deep inside the first update: refuse it before anything is built.
    Kernels built for sm_XY run on sm_XZ with Z >= Y; PTX for compute_XY compiles for any newer GPU."""
    import re

    import torch

    archs = torch.cuda.get_arch_list()
    if not archs:  # a build that does not say
        return
    major, minor = torch.cuda.get_device_capability(index)
    capability = 10 * major + minor
    sass = [int(m[1]) for a in archs if (m := re.match(r"sm_(\d+)", a))]
    ptx = [int(m[1]) for a in archs if (m := re.match(r"compute_(\d+)", a))]
    if any(s // 10 == major and s <= capability for s in sass) or any(p <= capability for p in ptx):
        return
    raise ConfigError(
        "device",
        device,
        f"cpu, or a torch build with kernels for {torch.cuda.get_device_name(index)} (sm_{major}{minor}); "
        f"this one has {', '.join(archs)}",
    )


def _uses_cuda(device: str) -> bool:
    import torch

    return device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())


def _check_compile(cfg: DictConfig) -> None:
    mode = cfg.compile_mode
    if mode is not None:
        _choice("compile_mode", mode, COMPILE_MODES)
        if not cfg.compile:
            raise ConfigError("compile_mode", mode, "null unless compile=true")
    if cfg.cudagraphs:
        if not _uses_cuda(cfg.device):
            raise ConfigError(
                "cudagraphs", True, "false: CUDA graphs need a CUDA device (device=cuda, or auto with a GPU)"
            )
        if mode in ("reduce-overhead", "max-autotune"):
            raise ConfigError(
                "compile_mode",
                mode,
                "default or max-autotune-no-cudagraphs with cudagraphs=true (this mode records its own)",
            )


def validate(cfg: DictConfig) -> None:
    """Check every value and cross-field rule of a composed config, group by group.

    Runs before any env, network or file is made, so that a bad value costs nothing.

    Raises:
        ConfigError: naming the first offending key, its value and what is allowed.
    """
    check_keys(cfg)
    _positive_int("total_steps", cfg.total_steps)
    _check_seed(cfg.seed)
    _check_env(cfg)
    _check_alpha(cfg)
    _check_loss(cfg)
    _check_network(cfg)
    _check_data(cfg)
    _check_records(cfg)
    _check_process(cfg)


def _check_alpha(cfg: DictConfig) -> None:
    """``alpha``: the option's own values."""
    if cfg.alpha.mode == "auto":
        _positive_float("alpha.init", cfg.alpha.init)
        _positive_float("alpha.lr", cfg.alpha.lr)
        te = cfg.alpha.target_entropy
        if te is not None and not math.isfinite(te):
            raise ConfigError("alpha.target_entropy", te, "a finite number, or null for -dim(A)")
    elif cfg.alpha.mode == "fixed":
        _positive_float("alpha.value", cfg.alpha.value)
    else:
        _choice("alpha.mode", cfg.alpha.mode, ("auto", "fixed"))


def _check_loss(cfg: DictConfig) -> None:
    """``loss``: the shared keys, then what the loss's own package checks."""
    _unit_interval("loss.gamma", cfg.loss.gamma, closed_low=True)
    if "tau" in cfg.loss:
        _unit_interval("loss.tau", cfg.loss.tau, closed_low=False)
    _choice("loss.loss_function", cfg.loss.loss_function, LOSS_FUNCTIONS)
    if cfg.loss.diagnostics and not losses()[cfg.loss.name].diagnostics:
        raise ConfigError("loss.diagnostics", True, f"false with loss={cfg.loss.name} (it reports no diagnostics)")
    if "num_qvalue_nets" in cfg.loss:
        _positive_int("loss.num_qvalue_nets", cfg.loss.num_qvalue_nets)
    check_loss = losses()[cfg.loss.name].check
    if check_loss is not None:  # what the loss's own package checks of its keys
        check_loss(cfg)


def _check_network(cfg: DictConfig) -> None:
    """``network`` and ``optim``."""
    if len(cfg.network.hidden_sizes) == 0:
        raise ConfigError("network.hidden_sizes", list(cfg.network.hidden_sizes), "a non-empty list of integers >= 1")
    for i, width in enumerate(cfg.network.hidden_sizes):
        _positive_int(f"network.hidden_sizes[{i}]", width)
    _choice("network.activation", cfg.network.activation, ACTIVATIONS)
    _positive_float("network.scale_lb", cfg.network.scale_lb)
    _check_scale_mapping(cfg.network.scale_mapping)

    _positive_float("optim.actor_lr", cfg.optim.actor_lr)
    _positive_float("optim.critic_lr", cfg.optim.critic_lr)
    _positive_int("optim.updates_per_step", cfg.optim.updates_per_step, zero=True)


def _check_data(cfg: DictConfig) -> None:
    """``buffer``, ``prefill``, ``schedule`` and ``collector``."""
    _positive_int("buffer.size", cfg.buffer.size)
    _positive_int("buffer.batch_size", cfg.buffer.batch_size)
    if cfg.buffer.batch_size > cfg.buffer.size:
        raise ConfigError("buffer.batch_size", cfg.buffer.batch_size, f"at most buffer.size ({cfg.buffer.size})")

    _positive_int("prefill.episodes", cfg.prefill.episodes, zero=True)
    _positive_int("prefill.steps", cfg.prefill.steps, zero=True)
    if cfg.prefill.episodes > 0 and cfg.prefill.steps == 0:
        raise ConfigError(
            "prefill.steps", 0, f"an integer >= 1 when prefill.episodes={cfg.prefill.episodes} (or prefill.episodes=0)"
        )
    if cfg.prefill.min_steps is not None:
        _positive_int("prefill.min_steps", cfg.prefill.min_steps, zero=True)
        if cfg.prefill.min_steps > 0 and cfg.prefill.steps == 0:
            raise ConfigError("prefill.steps", 0, f"an integer >= 1 when prefill.min_steps={cfg.prefill.min_steps}")

    if len(cfg.schedule.sessions) == 0:
        raise ConfigError("schedule.sessions", [], "a non-empty list of sessions")
    for i, session in enumerate(cfg.schedule.sessions):
        if session.episodes is not None:
            _positive_int(f"schedule.sessions[{i}].episodes", session.episodes)
        elif i < len(cfg.schedule.sessions) - 1:
            raise ConfigError(
                f"schedule.sessions[{i}].episodes", None, "a number of episodes (only the last session may run on)"
            )
        if session.max_episode_steps is not None:
            _positive_int(f"schedule.sessions[{i}].max_episode_steps", session.max_episode_steps)

    _choice("collector.kind", cfg.collector.kind, COLLECTOR_KINDS)
    _positive_int("collector.frames_per_batch", cfg.collector.frames_per_batch)


def _check_records(cfg: DictConfig) -> None:
    """``eval``, ``checkpoint`` and ``logger``."""
    _positive_int("eval.every", cfg.eval.every)
    _positive_int("eval.episodes", cfg.eval.episodes)
    if cfg.eval.max_episode_steps is not None:
        _positive_int("eval.max_episode_steps", cfg.eval.max_episode_steps)
    _positive_int("eval.video_every", cfg.eval.video_every)
    target = cfg.eval.get("target_return")
    if target is not None and not (isinstance(target, int | float) and math.isfinite(target)):
        raise ConfigError("eval.target_return", target, "a finite number, or null to train to total_steps")
    _positive_int("checkpoint.every", cfg.checkpoint.every)
    _positive_int("checkpoint.keep_last", cfg.checkpoint.keep_last)

    for i, backend in enumerate(cfg.logger.backends):
        _choice(f"logger.backends[{i}]", backend, LOGGER_BACKENDS)
    _positive_int("logger.every", cfg.logger.every)
    _choice("logger.mode", cfg.logger.mode, WANDB_MODES)
    if "wandb" in cfg.logger.backends:
        _check_wandb_project(cfg.logger.project)


def _check_process(cfg: DictConfig) -> None:
    """``threads``, ``device`` and the compile settings."""
    if cfg.threads is not None:
        _positive_int("threads", cfg.threads)
        if cfg.threads > THREADS_MAX:
            raise ConfigError("threads", cfg.threads, f"an integer in [1, {THREADS_MAX}], or null for one per core")
    _check_device(cfg.device)
    _check_compile(cfg)


def validate_evaluate(cfg: DictConfig) -> None:
    """The values of ``python -m sacpipe.evaluate``'s config (its types: :class:`~sacpipe.config.EvaluateConfig`).

    Raises:
        ConfigError: naming the key, the value and what is allowed.
    """
    for key in ("episodes", "video_width", "video_height", "fps"):
        _positive_int(key, cfg[key])
    steps = cfg.video_steps
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise ConfigError("video_steps", steps, "an integer >= 1, or null for the whole episode")
    if cfg.max_episode_steps is not None:
        _positive_int("max_episode_steps", cfg.max_episode_steps)
    _check_seed(cfg.seed)
    _choice("video_format", cfg.video_format, VIDEO_FORMATS)
    _check_device(cfg.device)
