"""Typed configuration: dataclass schemas in Hydra's ConfigStore, and their validation.

The schemas mirror the packages modules and the ``conf/`` groups (``env``, ``alpha``, ``loss``,
``logger``), plus plain nodes for the networks, optimizer, replay buffer, prefill, collector,
evaluation and checkpoints. OmegaConf checks types when Hydra composes the config
(``total_steps=abc`` fails there); :func:`validate` checks values and cross-field rules, before
anything is built, and raises :class:`ConfigError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import copy
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, is_dataclass
from typing import Any, get_args, get_origin, get_type_hints

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf


class ConfigError(ValueError):
    """A config value that is not allowed.

    Args:
        key: dotted config key, e.g. ``"buffer.batch_size"``.
        value: the offending value.
        allowed: what would be accepted, in words.
    """

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is not allowed: {allowed}")


# --------------------------------------------------------------------------- groups


@dataclass
class EnvConfig:
    """A gymnasium environment with a continuous (Box) action space."""

    name: str = MISSING  # short label used in run names and reports
    id: str = MISSING  # gymnasium id, e.g. "HalfCheetah-v5"
    max_episode_steps: int | None = None  # time-limit truncation; None: the env's own
    kwargs: dict[str, Any] = field(default_factory=dict)  # extra gymnasium.make() arguments


@dataclass
class AlphaConfig:
    """The SAC temperature α; ``mode`` selects the subclass."""

    mode: str = MISSING


@dataclass
class AutoAlphaConfig(AlphaConfig):
    """α learned by the study's eq. 9 (SAC v2's dual objective)."""

    mode: str = "auto"
    init: float = 1.0  # α at the start of training
    target_entropy: float | None = None  # None: -dim(A), as in the SAC v2 paper
    lr: float = 3e-4  # learning rate of log α (its own Adam parameter group)


@dataclass
class FixedAlphaConfig(AlphaConfig):
    """α held constant (the study's α = 1 runs)."""

    mode: str = "fixed"
    value: float = 1.0


@dataclass
class LossConfig:
    """Shared by every SAC loss variant; ``name`` selects the factory in ``sacpipe.losses``."""

    name: str = MISSING
    gamma: float = 0.99  # discount
    tau: float = 0.005  # soft (Polyak) target update rate
    loss_function: str = "l2"  # critic regression: "l2" as in the SAC papers, or "smooth_l1", "l1"
    # Also log what a collapse diagnosis needs: the regression targets, TD errors, the policy's
    # log-std and each network's gradient norm (an extra actor forward and a norm per update).
    diagnostics: bool = False


@dataclass
class TwinQLossConfig(LossConfig):
    """SAC v2 (twin Q, no value network): TorchRL's ``SACLoss``."""

    name: str = "twin_q"
    num_qvalue_nets: int = 2


@dataclass
class ValueSACLossConfig(LossConfig):
    """The study's SAC (v1): a soft value network V(s) and its moving-average target, twin Q."""

    name: str = "value_sac"
    num_qvalue_nets: int = 2


@dataclass
class LoggerConfig:
    """Metric sinks. ``backends`` lists TorchRL loggers: ``csv``, ``wandb``, ``tensorboard``.

    The CSV backend is the run's own record (read by plots and reports); ``logger=wandb`` and
    ``logger=tensorboard`` keep it and add a dashboard; ``logger=none`` writes no metrics at all.
    """

    name: str = MISSING
    backends: list[str] = field(default_factory=list)
    every: int = 1000  # env steps between loss / throughput records
    project: str = "sacpipe"  # wandb project
    group: str | None = None  # wandb group; None: no group
    mode: str = "offline"  # wandb mode: "offline" (default, no network) or "online"


@dataclass
class SessionConfig:
    """One training session: episodes of at most ``max_episode_steps`` steps (study, sec. 4.2-4.3)."""

    episodes: int | None = None  # episodes in this session; None: until total_steps
    max_episode_steps: int | None = None  # None: env.max_episode_steps (or the env's own limit)
    reset_alpha: bool = False  # set α back to alpha.init (and its Adam state) when the session starts


@dataclass
class ScheduleConfig:
    """Sessions run one after another on the same agent and replay buffer; total_steps caps them."""

    name: str = MISSING
    sessions: list[SessionConfig] = field(default_factory=lambda: [SessionConfig()])


# --------------------------------------------------------------------------- plain nodes


@dataclass
class NetworkConfig:
    """Actor and critic MLPs. Input and output sizes come from the env specs, never from here."""

    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    activation: str = "relu"  # relu, tanh, elu, silu
    scale_mapping: str = "biased_softplus_1.0"  # NormalParamExtractor mapping to the policy std
    scale_lb: float = 1e-4  # lower bound of the policy std (pre-tanh)
    # Hidden-layer matmuls of Q and V, and of the policy in the losses (acting stays fp32): float32
    # or bfloat16; output layers always fp32. bf16 forward+backward is ~17% faster here, but two of three
    # HalfCheetah seeds trailed fp32 after ~150k env steps (docs/BENCHMARKS.md): fp32 is the default.
    critic_dtype: str = "float32"
    actor_dtype: str = "float32"


@dataclass
class OptimConfig:
    """Adam for the actor and the critics (α has its own lr in the alpha group)."""

    # 1e-3 as in Tianshou's MuJoCo SAC, measured on HalfCheetah in docs/RESULTS.md (the study's: 3e-4)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    updates_per_step: int = 1  # gradient updates per collected env step (UTD ratio)
    fused: bool = True  # torch's fused Adam kernel (same update rule, one kernel for all tensors)


@dataclass
class BufferConfig:
    size: int = 1_000_000  # replay capacity, in transitions
    batch_size: int = 256


@dataclass
class PrefillConfig:
    """Uniform-random-policy episodes stored before training (study, sec. 4.2)."""

    # 10 full 1000-step episodes, 10k steps (docs/RESULTS.md); the study's: 50 episodes of 500 steps
    episodes: int = 10
    steps: int = 1000  # at most this many steps per prefill episode


@dataclass
class CollectorConfig:
    kind: str = "lean"  # lean: sacpipe.collector.StepCollector; torchrl: TorchRL's Collector
    frames_per_batch: int = 1  # env steps per collector batch; updates follow each batch


@dataclass
class EvalConfig:
    every: int = 5000  # env steps between deterministic evaluations (and one at the end)
    episodes: int = 5
    target_return: float | None = None  # end the run (completed) at the first evaluation whose mean reaches it
    # Film one deterministic episode every video_every-th evaluation and at the end: RUN/videos/, and the
    # wandb / TensorBoard dashboards (sacpipe/video.py; MuJoCo renders through EGL unless MUJOCO_GL says otherwise)
    video: bool = False
    video_every: int = 10


@dataclass
class CheckpointConfig:
    every: int = 50_000  # env steps between checkpoints (and one at the end)
    keep_last: int = 2


@dataclass
class Config:
    """The whole experiment. ``conf/config.yaml``'s defaults list picks the group options."""

    env: EnvConfig = MISSING
    alpha: AlphaConfig = MISSING
    loss: LossConfig = MISSING
    logger: LoggerConfig = MISSING
    schedule: ScheduleConfig = MISSING
    network: NetworkConfig = field(default_factory=NetworkConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    prefill: PrefillConfig = field(default_factory=PrefillConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    total_steps: int = 1_000_000  # env steps of the whole run, prefill included
    seed: int = 0
    device: str = "auto"  # auto (CUDA when available), cpu, cuda, cuda:N
    threads: int | None = None  # torch CPU threads; None: torch's default (one per core)
    # torch.compile of the whole update (loss, backward, Adam step, target update), as in TorchRL's sota
    # SAC script. Slower than eager on this project's CPU (docs/BENCHMARKS.md).
    compile: bool = False
    compile_mode: str | None = None  # null: "reduce-overhead" on CUDA ("default" with cudagraphs), "default" on CPU
    cudagraphs: bool = False  # CUDA only: replay the whole update as one CUDA graph (tensordict's CudaGraphModule)
    progress: bool = True  # tqdm progress bar
    resume: str | None = None  # a run directory (or one of its checkpoints) to continue; see sacpipe.resume


def setting_name(override_dirname: str, max_length: int = 150) -> str:
    """A sweep job's setting folder: its overrides without the seed, ``default`` when none; a
    name too long for a file system keeps its first characters and a hash of the rest (the full
    overrides stay in the job's ``.hydra/overrides.yaml``)."""
    name = override_dirname.replace("/", "_") or "default"
    if len(name) > max_length:
        import hashlib

        name = f"{name[: max_length - 13]}..{hashlib.sha1(name.encode()).hexdigest()[:10]}"
    return name


def run_dir_for(resume: str | None, fresh: str) -> str:
    """Hydra's output folder for one run: ``fresh`` for a new run; for ``resume=RUN`` a folder
    inside that run (``RUN/resumes/<time>``) that holds this invocation's ``.hydra`` record, the
    run itself going on in ``RUN``. A ``resume=`` that names no folder (a file, a missing path) gets
    ``fresh``, which Hydra can create, so that sacpipe can refuse it in one line."""
    if not resume:
        return fresh
    from datetime import datetime

    from sacpipe.checkpoint import run_dir_of
    from sacpipe.rundir import RESUMES_DIR

    run_dir = run_dir_of(resume)
    if not run_dir.is_dir():
        return fresh
    return str(run_dir / RESUMES_DIR / datetime.now().strftime("%Y-%m-%d_%H-%M-%S"))


# Each config group's schema; where its options differ in keys, one per option, named by the
# group's own key (alpha.mode, loss.name). register_configs stores each as schema_<group>[_<option>].
GROUP_SCHEMAS: dict[str, type | tuple[str, dict[str, type]]] = {
    "env": EnvConfig,
    "alpha": ("mode", {"auto": AutoAlphaConfig, "fixed": FixedAlphaConfig}),
    "loss": ("name", {"twin_q": TwinQLossConfig, "twin_q_torchrl": TwinQLossConfig, "value_sac": ValueSACLossConfig}),
    "logger": LoggerConfig,
    "schedule": ScheduleConfig,
}


def group_schema(group: str, node: Mapping) -> type:
    """The schema of the option a ``group`` node holds (``alpha`` with ``mode: fixed``: FixedAlphaConfig)."""
    schema = GROUP_SCHEMAS[group]
    if isinstance(schema, type):
        return schema
    key, options = schema
    return options.get(node.get(key), next(iter(options.values())))


def schema_names() -> dict[str, type]:
    """The name of each schema in Hydra's ConfigStore: ``schema_config`` (the whole config), and
    ``schema_<group>`` or ``schema_<group>_<option>``, which the group files in ``conf/`` extend
    (``- /schema_env@_here_``). They are top-level configs, not group options, so that Hydra never
    offers them as ``env=...`` choices."""
    names = {"schema_config": Config}
    for group, schema in GROUP_SCHEMAS.items():
        options = {"": schema} if isinstance(schema, type) else schema[1]
        names.update({"_".join(filter(None, ("schema", group, o))): cls for o, cls in options.items()})
    return names


def with_schema_defaults(saved: dict) -> DictConfig:
    """A run's saved config with every key that sacpipe's schema has and the config lacks, at its
    schema default.

    A checkpoint written before a key existed holds no value for it; the code that wrote it
    behaved as the key's default does (the rule for adding a key: its default keeps the old
    behaviour), so resuming or comparing such a run takes the default. Keys the config has are
    never changed.
    """
    base = OmegaConf.to_container(OmegaConf.structured(Config))
    for group in GROUP_SCHEMAS:
        node = saved.get(group)
        if isinstance(node, dict):
            base[group] = OmegaConf.to_container(OmegaConf.structured(group_schema(group, node)))
        else:
            base.pop(group, None)

    def fill(target: dict, defaults: dict) -> dict:
        for key, value in defaults.items():
            if key not in target:
                target[key] = value
            elif isinstance(value, dict) and isinstance(target[key], dict):
                fill(target[key], value)
        return target

    return OmegaConf.create(fill(copy.deepcopy(saved), base))


def register_configs() -> None:
    """Store the schemas so that the YAML files in ``conf/`` are type-checked against them, and
    register the resolvers the output layout uses (``sacpipe_setting``, ``sacpipe_run_dir``)."""
    if not OmegaConf.has_resolver("sacpipe_setting"):
        OmegaConf.register_new_resolver("sacpipe_setting", setting_name)
    if not OmegaConf.has_resolver("sacpipe_run_dir"):
        # cached: Hydra resolves the run folder more than once, and a resume's folder names the time
        OmegaConf.register_new_resolver("sacpipe_run_dir", run_dir_for, use_cache=True)
    cs = ConfigStore.instance()
    for name, schema in schema_names().items():
        cs.store(name=name, node=schema)


# --------------------------------------------------------------------------- validation

ACTIVATIONS = ("relu", "tanh", "elu", "silu")
LOGGER_BACKENDS = ("csv", "wandb", "tensorboard")
LOSS_FUNCTIONS = ("l2", "smooth_l1", "l1")
COMPUTE_DTYPES = ("float32", "bfloat16")
COLLECTOR_KINDS = ("lean", "torchrl")
WANDB_MODES = ("offline", "online")
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


SEED_MAX = 2**32 - 1  # np.random.seed's largest
THREADS_MAX = 1024  # torch's thread pool crashed the process (SIGSEGV) at threads=100000; 4096 ran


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


def _choice(key: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(key, value, "one of " + ", ".join(allowed))


def _schema_keys(schema: type, prefix: str = "") -> list[str]:
    """Every dotted key of a schema (a free-form dict's own keys excluded)."""
    keys = []
    for name, hint in get_type_hints(schema).items():
        keys.append(prefix + name)
        inner = get_args(hint)[0] if get_origin(hint) is list else hint
        if is_dataclass(inner):
            keys += _schema_keys(inner, f"{prefix}{name}.")
    return keys


def _unknown_key(key: str, value: Any, siblings: list[str], option: str | None) -> ConfigError:
    """The refusal of a key the schema lacks: another option of its group that has it, or the
    closest key (at the same level, else anywhere by its last part)."""
    group, _, leaf = key.partition(".")
    if option is not None:
        choice = GROUP_SCHEMAS[group]
        others = [o for o, cls in choice[1].items() if leaf in get_type_hints(cls) and o != option]
        if others:
            return ConfigError(key, value, f"a key of {group}={' / '.join(others)}, not of the chosen {group}={option}")
    close = difflib.get_close_matches(key, siblings, n=1)
    if not close:
        everywhere = _schema_keys(Config)
        last = [k.rpartition(".")[2] for k in everywhere]
        close = [everywhere[last.index(m)] for m in difflib.get_close_matches(key.rpartition(".")[2], last, n=1)]
    where = f"{key.rpartition('.')[0]} has no such key" if "." in key else "no such key"
    return ConfigError(key, value, where + (f"; did you mean {close[0]}?" if close else ""))


def check_keys(cfg: DictConfig) -> None:
    """Every key of ``cfg`` is one of its schema's, the schema of each group's chosen option.

    Hydra refuses an unknown ``key=value``, but ``+key=value`` adds a key to any node (that is
    what ``+`` means in Hydra), so that a typo (``+total_step=3000``) or a key of another option
    (``+alpha.value=0.2`` with ``alpha=auto``) would be kept and never read. Free-form dicts
    (``env.kwargs``) take any key.

    Raises:
        ConfigError: naming the key, and the closest one the schema has.
    """

    def walk(node: Any, schema: type, prefix: str, option: str | None) -> None:
        hints = get_type_hints(schema)
        for key, value in node.items():
            dotted = prefix + str(key)
            if key not in hints:
                raise _unknown_key(dotted, value, [prefix + k for k in hints], option)
            hint = hints[key]
            if prefix == "" and key in GROUP_SCHEMAS and isinstance(value, dict):
                choice = GROUP_SCHEMAS[key]
                chosen = None if isinstance(choice, type) else value.get(choice[0])
                walk(value, group_schema(key, value), dotted + ".", chosen)
            elif is_dataclass(hint) and isinstance(value, dict):
                walk(value, hint, dotted + ".", None)
            elif get_origin(hint) is list and is_dataclass(get_args(hint)[0]) and isinstance(value, list):
                for i, item in enumerate(value):
                    if isinstance(item, dict):
                        walk(item, get_args(hint)[0], f"{dotted}[{i}].", None)

    walk(OmegaConf.to_container(cfg, resolve=False), Config, "", None)


def _check_env(cfg: DictConfig) -> None:
    if OmegaConf.is_missing(cfg.env, "id"):
        raise ConfigError("env.id", "???", "a gymnasium id, e.g. env.id=Hopper-v5 (required with env=gym)")
    import gymnasium as gym

    if cfg.env.id not in gym.registry:
        raise ConfigError("env.id", cfg.env.id, "an id registered in gymnasium (see gymnasium.registry)")
    if cfg.env.max_episode_steps is not None:
        _positive_int("env.max_episode_steps", cfg.env.max_episode_steps)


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
    """Check every value and cross-field rule of a composed config.

    Runs before any env, network or file is made, so that a bad value costs nothing.

    Raises:
        ConfigError: naming the first offending key, its value and what is allowed.
    """
    check_keys(cfg)
    _positive_int("total_steps", cfg.total_steps)
    _positive_int("seed", cfg.seed, zero=True)
    if cfg.seed > SEED_MAX:
        raise ConfigError("seed", cfg.seed, f"an integer in [0, {SEED_MAX}] (numpy's seed range)")
    _check_env(cfg)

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

    _unit_interval("loss.gamma", cfg.loss.gamma, closed_low=True)
    _unit_interval("loss.tau", cfg.loss.tau, closed_low=False)
    _choice("loss.loss_function", cfg.loss.loss_function, LOSS_FUNCTIONS)
    if cfg.loss.diagnostics and cfg.loss.name == "twin_q_torchrl":
        raise ConfigError(
            "loss.diagnostics", True, "false with loss=twin_q_torchrl (only sacpipe's losses report diagnostics)"
        )
    if "num_qvalue_nets" in cfg.loss:
        _positive_int("loss.num_qvalue_nets", cfg.loss.num_qvalue_nets)

    if len(cfg.network.hidden_sizes) == 0:
        raise ConfigError("network.hidden_sizes", list(cfg.network.hidden_sizes), "a non-empty list of integers >= 1")
    for i, width in enumerate(cfg.network.hidden_sizes):
        _positive_int(f"network.hidden_sizes[{i}]", width)
    _choice("network.activation", cfg.network.activation, ACTIVATIONS)
    _positive_float("network.scale_lb", cfg.network.scale_lb)
    _choice("network.critic_dtype", cfg.network.critic_dtype, COMPUTE_DTYPES)
    _choice("network.actor_dtype", cfg.network.actor_dtype, COMPUTE_DTYPES)

    _positive_float("optim.actor_lr", cfg.optim.actor_lr)
    _positive_float("optim.critic_lr", cfg.optim.critic_lr)
    _positive_int("optim.updates_per_step", cfg.optim.updates_per_step, zero=True)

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
    _positive_int("eval.every", cfg.eval.every)
    _positive_int("eval.episodes", cfg.eval.episodes)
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

    if cfg.threads is not None:
        _positive_int("threads", cfg.threads)
        if cfg.threads > THREADS_MAX:
            raise ConfigError("threads", cfg.threads, f"an integer in [1, {THREADS_MAX}], or null for one per core")
    _check_device(cfg.device)
    _check_compile(cfg)
