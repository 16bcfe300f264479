"""sacpipe: Soft Actor-Critic pipelines built from TorchRL parts and driven by Hydra configs."""

import logging
import os

import gymnasium as gym

__version__ = "0.1.0"

# TorchRL logs at INFO by default, e.g. a coloured "Initialized LazyTensorStorage ..." line per replay
# buffer; a run prints its own lines. RL_LOGGING_LEVEL=INFO (TorchRL's variable) brings them back.
os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")  # read when torchrl is first imported
logging.getLogger("torchrl").setLevel(os.environ["RL_LOGGING_LEVEL"])  # in case it already was

# sacpipe's own envs, registered by id without importing them (pybullet loads on first make).
BULLET_PENDULUM_ID = "sacpipe/InvertedPendulumBullet-v0"
if BULLET_PENDULUM_ID not in gym.registry:
    gym.register(
        id=BULLET_PENDULUM_ID,
        entry_point="sacpipe.bullet_pendulum:InvertedPendulumBulletEnv",
        max_episode_steps=1000,
    )
