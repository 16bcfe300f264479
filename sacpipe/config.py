"""Typed configuration: dataclass schemas in Hydra's ConfigStore, and their validation.

The schemas mirror the packages modules and the ``conf/`` groups (``env``, ``alpha``, ``loss``,
``logger``), plus plain nodes for the networks, optimizer, replay buffer, prefill, collector,
evaluation and checkpoints. OmegaConf checks types when Hydra composes the config
(``total_steps=abc`` fails there); :func:`validate` checks values and cross-field rules, before
anything is built, and raises :class:`ConfigError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING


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
    loss_function: str = "l2"  # critic regression: "l2" as in the SAC papers, or "smooth_l1", "l1"
    # Also log what a collapse diagnosis needs: the regression targets, TD errors, the policy's
    # log-std and each network's gradient norm (an extra actor forward and a norm per update).
    diagnostics: bool = False


@dataclass
class TargetLossConfig(LossConfig):
    """A loss with moving-average target networks (TorchRL's ``SoftUpdate``)."""

    tau: float = 0.005  # soft (Polyak) target update rate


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
    # wandb's system charts (CPU, memory), whose monitor writes a debug log in ~/.cache/wandb/logs; off, a run
    # writes nothing outside its folder
    system_metrics: bool = False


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


@dataclass
class OptimConfig:
    """Adam for the actor and the critics (α has its own lr in the alpha group)."""

    # 1e-3 as in Tianshou's MuJoCo SAC, measured on HalfCheetah in docs/RESULTS.md (the study's: 3e-4)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3  # also V's; Adam's betas: what the loss declares (torch's default unless it names others)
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
    # The prefill goes on with more random episodes until it holds at least this many env steps:
    # null = episodes x steps, so that where a random episode falls early (Hopper: ~20 steps) the
    # prefill still stores what HalfCheetah's does (10k steps, as rl-zoo3's learning_starts);
    # 0 = exactly `episodes` episodes, however short (the study's count).
    min_steps: int | None = None


@dataclass
class CollectorConfig:
    kind: str = "lean"  # lean: sacpipe.collector.StepCollector; torchrl: TorchRL's Collector
    frames_per_batch: int = 1  # env steps per collector batch; updates follow each batch


@dataclass
class EvalConfig:
    every: int = 5000  # env steps between deterministic evaluations (and one at the end)
    episodes: int = 5
    # Steps per evaluation episode (and film): None: env.max_episode_steps, else the env's own limit. Set it
    # where runs that train on different episode lengths are compared on one task (sweeps/episode_length.yaml).
    max_episode_steps: int | None = None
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
class EvaluateConfig:
    """``python -m sacpipe.evaluate`` (``conf/evaluate.yaml``): the env and networks are the run's own."""

    checkpoint: str = MISSING  # a checkpoint directory, a run's checkpoints/ folder, or a run directory
    episodes: int = 10
    max_episode_steps: int | None = None  # steps per episode (and film); None: as the run's evaluations
    seed: int = 12345
    device: str = "auto"
    video: bool = False
    video_path: str | None = None  # default: <checkpoint>/../../videos/eval.mp4 (or .gif)
    video_format: str = "mp4"  # one of VIDEO_FORMATS
    video_steps: int | None = None  # env steps recorded (None: the whole episode; a GIF for docs: e.g. 150)
    video_width: int = 320
    video_height: int = 240
    # A MuJoCo camera by name (track follows the agent); None, and track where the model has none: the env's default.
    video_camera: str | None = "track"
    fps: int = 30
    out: str | None = None  # the results as JSON; None: RUN/evaluations/<checkpoint>.json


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


# --------------------------------------------------------------------------- allowed values
# Each choice's allowed values, here only: validation checks them, the modules that implement them read them.

ACTIVATIONS = {"relu": "ReLU", "tanh": "Tanh", "elu": "ELU", "silu": "SiLU"}  # name: its torch.nn class
LOGGER_BACKENDS = ("csv", "wandb", "tensorboard")
LOSS_FUNCTIONS = ("l2", "smooth_l1", "l1")
COLLECTOR_KINDS = ("lean", "torchrl")
WANDB_MODES = ("offline", "online")
VIDEO_FORMATS = ("mp4", "gif")
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
# gymnasium.make arguments that sacpipe passes itself, each with the key that sets it: in env.kwargs
# too, they would reach gymnasium.make twice in the lean collector ("multiple values for keyword
# argument", after the prefill), and set the torchrl collector's episodes apart from the evaluation's.
ENV_KWARGS_SET_BY_SACPIPE = {
    "max_episode_steps": "env.max_episode_steps=N (or a session's max_episode_steps)",
    "render_mode": "eval.video=true (sacpipe renders only to film an episode)",
}


SEED_MAX = 2**32 - 1  # np.random.seed's largest
THREADS_MAX = 1024  # torch's thread pool crashed the process (SIGSEGV) at threads=100000; 4096 ran
