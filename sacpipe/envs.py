"""Environments: gymnasium envs behind TorchRL's wrapper and transforms.

Every env sacpipe steps (the collector's, the prefill's, the evaluator's) comes from
:func:`make_env`, so they share one set of transforms:

* ``DoubleToFloat``: MuJoCo observations are float64; the networks run in float32.
* ``StepCounter``: counts steps and truncates at ``max_episode_steps`` (``truncated``, not
  ``terminated``, so a time limit bootstraps and a fall does not).
* ``RewardSum``: the episode return, read off at ``("next", "done")``.
"""

from __future__ import annotations

import functools
import inspect
import sys

import gymnasium as gym
import torch
from omegaconf import OmegaConf
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, RewardSum, StepCounter, TransformedEnv

from sacpipe.config import EnvConfig
from sacpipe.messages import first_line
from sacpipe.signals import reraise_interrupt


class EnvError(ValueError):
    """An env that sacpipe cannot train on (e.g. a discrete action space)."""


# What a constructor's parameter takes from a config, by its annotation: Hydra reads ``2`` as an
# int, which a float parameter takes; a bool is an int to Python but never a number here.
_SCALARS = {float: (int, float), int: (int,), bool: (bool,), str: (str,)}
_BY_NAME = {t.__name__: t for t in _SCALARS}  # annotations as strings (``from __future__ import annotations``)
_ARTICLE = {float: "a", int: "an", bool: "a", str: "a"}


def _expected(parameter: inspect.Parameter) -> tuple[type, tuple[type, ...]] | None:
    """The type a parameter takes and the Python types that pass for it; None: not checked (a
    union, a container, a class, or no annotation and a default of no scalar type)."""
    annotation = parameter.annotation
    if annotation is inspect.Parameter.empty:
        kind = type(parameter.default)
        if kind is int:  # an unannotated 0 is as often a float's default: a number, not a bool
            return float, _SCALARS[float]
        return (kind, _SCALARS[kind]) if kind in _SCALARS else None
    kind = _BY_NAME.get(annotation) if isinstance(annotation, str) else annotation
    return (kind, _SCALARS[kind]) if kind in _SCALARS else None


def check_kwargs(env_id: str, kwargs: dict) -> None:
    """Refuse an ``env.kwargs`` value whose type the env's constructor does not take.

    gymnasium passes keyword arguments through unchecked, so ``forward_reward_weight=abc`` made
    HalfCheetah and failed at its first step, deep in the reward computation. Only parameters
    annotated as a plain float, int, bool or str (or, unannotated, defaulting to one) are
    checked; unknown keys, and envs whose constructor cannot be inspected, are left to
    ``gymnasium.make``, which reports them itself.

    Raises:
        EnvError: naming the key, the value given and the type the constructor takes.
    """
    try:
        entry_point = gym.spec(env_id).entry_point
        if not isinstance(entry_point, str):  # a callable entry point: checked when it is called
            return
        parameters = inspect.signature(gym.envs.registration.load_env_creator(entry_point)).parameters
    except Exception as err:  # no such env, a missing dependency, no signature: gymnasium.make says why
        reraise_interrupt(err)
        return
    for key, value in kwargs.items():
        parameter = parameters.get(key)
        expected = None if parameter is None else _expected(parameter)
        if expected is None or (value is None and parameter.default is None):
            continue
        kind, accepted = expected
        if (isinstance(value, bool) and kind is not bool) or not isinstance(value, accepted):
            raise EnvError(
                f"env.kwargs.{key}={value!r}: {env_id} takes {_ARTICLE[kind]} {kind.__name__} here "
                f"(its default is {parameter.default!r})"
            )


def step_counter(env: TransformedEnv) -> StepCounter:
    """The env's ``StepCounter``: its ``max_steps`` is the episode length (sessions change it)."""
    return next(t for t in env.transform if isinstance(t, StepCounter))


@functools.cache
def quiet_mujoco_deprecations() -> None:
    """Drop MuJoCo's ``settotalmass`` deprecation warning and pass every other MuJoCo warning on.

    gymnasium's ``half_cheetah.xml`` sets ``<compiler settotalmass="14"/>``, which mujoco >= 3
    deprecates: each HalfCheetah env built printed one warning (three in a run) and appended it to
    ``./MUJOCO_LOG.TXT``, about a file no sacpipe user can change. MuJoCo has one process-wide
    warning handler, so the other warnings are printed to stderr here, as MuJoCo prints them,
    without the log file.
    """
    try:
        import mujoco
    except ImportError as err:
        reraise_interrupt(err)
        return

    def warn(message: str) -> None:
        if "settotalmass" not in message:
            print(f"MuJoCo WARNING: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(warn)


def make_env(
    cfg: EnvConfig,
    *,
    seed: int | None = None,
    device: str = "cpu",
    pixels: bool = False,
    render_kwargs: dict | None = None,
) -> TransformedEnv:
    """Build one TorchRL env from an ``env`` config node.

    Args:
        cfg: the ``env`` node (gymnasium id, episode length, extra ``gymnasium.make`` kwargs).
        seed: seeds the env's first reset (and its action-space sampler) when given.
        device: where the env's tensors live.
        pixels: also return the rendered frame as ``"pixels"`` (uint8, H×W×3), for videos.
        render_kwargs: extra ``gymnasium.make`` kwargs for rendering (``width``, ``height``).

    Raises:
        EnvError: if gymnasium cannot make the env with these arguments (or one has a type its
            constructor does not take), if ``env.kwargs`` fail its first (seeded) reset, or its
            action space is not a continuous ``Box``.
    """
    kwargs = dict(cfg.kwargs)
    kwargs.update(render_kwargs or {})
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    quiet_mujoco_deprecations()
    check_kwargs(cfg.id, kwargs)
    given = ", ".join(f"{key}={value!r}" for key, value in kwargs.items()) or "no arguments"
    try:
        gym_env = gym.make(cfg.id, render_mode="rgb_array" if pixels else None, **kwargs)
    except Exception as err:  # the env's own checks of its arguments: TypeError, ValueError, OSError, ...
        reraise_interrupt(err)
        raise EnvError(
            f"{cfg.id} cannot be made with {given}: {first_line(err)} "
            "(check env.kwargs and env.max_episode_steps against the env's constructor)"
        ) from None
    if not isinstance(gym_env.action_space, gym.spaces.Box):
        gym_env.close()
        raise EnvError(
            f"env.id={cfg.id!r} has a {type(gym_env.action_space).__name__} action space; "
            "SAC here needs a continuous (Box) one"
        )
    env = TransformedEnv(
        GymWrapper(gym_env, device=device, from_pixels=pixels, pixels_only=False),
        Compose(DoubleToFloat(), StepCounter(max_steps=episode_limit(cfg)), RewardSum()),
    )
    if seed is not None:
        try:
            env.set_seed(seed)  # a reset: arguments the constructor took can still fail it
        except Exception as err:  # e.g. reset_noise_scale=-5: numpy's "high - low < 0"
            reraise_interrupt(err)
            if pixels or not cfg.kwargs:  # a renderer's failure, or not the user's arguments: as it is
                raise
            env.close()
            raise EnvError(
                f"{cfg.id} made with {given} fails at its first reset: {first_line(err)} (check env.kwargs)"
            ) from None
    return env


def with_episode_limit(cfg: EnvConfig, steps: int) -> EnvConfig:
    """The ``env`` node with episodes of at most ``steps`` steps (a collector's, an evaluation's)."""
    return OmegaConf.merge(cfg, {"max_episode_steps": steps})


def episode_limit(cfg: EnvConfig, default: int = 100_000) -> int:
    """The longest an episode of this env can run: ``max_episode_steps``, else the gymnasium
    spec's time limit, else ``default`` (a cap for rollouts of envs without one)."""
    if cfg.max_episode_steps is not None:
        return cfg.max_episode_steps
    return gym.spec(cfg.id).max_episode_steps or default


# --------------------------------------------------------------------------- env state (exact resume)


def _time_limit(env: gym.Env):
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return env
        env = env.env
    return None


def gym_of(env: TransformedEnv) -> gym.Env:
    """The gymnasium env inside an env from :func:`make_env` (TorchRL's ``GymWrapper`` keeps it as
    ``_env`` and offers no accessor): for its RNG and physics state."""
    return env.base_env._env


def rng_state(env: gym.Env) -> dict:
    """The env's random generator state (what its unseeded resets draw from)."""
    return env.unwrapped.np_random.bit_generator.state


def set_rng_state(env: gym.Env, state: dict) -> None:
    env.unwrapped.np_random.bit_generator.state = state


def sim_state(env: gym.Env) -> dict | None:
    """Everything that determines an episode in progress, or None when the env offers no way to
    set it: MuJoCo's full integration state (``mj_getState``: positions, velocities, actuator
    activations, warm start, time) or an env's own ``sacpipe_state()``, its RNG, and the
    ``TimeLimit`` wrapper's step count."""
    base = env.unwrapped
    if hasattr(base, "sacpipe_state"):
        physics = {"custom": base.sacpipe_state()}
    elif hasattr(base, "model") and hasattr(base, "data"):
        import mujoco
        import numpy as np

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buffer = np.empty(mujoco.mj_stateSize(base.model, spec))
        mujoco.mj_getState(base.model, base.data, buffer, spec)
        physics = {"mujoco": torch.from_numpy(buffer)}
    else:
        return None
    limit = _time_limit(env)
    return {**physics, "rng": rng_state(env), "elapsed": None if limit is None else limit._elapsed_steps}


def set_sim_state(env: gym.Env, state: dict) -> None:
    """Put a freshly reset env back into :func:`sim_state`'s ``state``."""
    base = env.unwrapped
    if "custom" in state:
        base.sacpipe_load_state(state["custom"])
    else:
        import mujoco

        # No mj_forward: the next mj_step computes it, as it does in an uninterrupted run.
        mujoco.mj_setState(base.model, base.data, state["mujoco"].numpy(), mujoco.mjtState.mjSTATE_INTEGRATION)
    set_rng_state(env, state["rng"])
    limit = _time_limit(env)
    if limit is not None and state["elapsed"] is not None:
        limit._elapsed_steps = state["elapsed"]
