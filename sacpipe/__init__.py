"""sacpipe: Soft Actor-Critic pipelines built from TorchRL parts and driven by Hydra configs."""

import logging
import os
import signal
import sys

from sacpipe.integrity import absolute_key_env
from sacpipe.messages import told_mujoco_gl
from sacpipe.signals import SWEEP_STOP_ENV, interrupted_while_loading


def _sacpipe_command() -> bool:
    """Whether this process is ``python -m sacpipe.X`` (not another package's ``-m`` that imports sacpipe)."""
    argv = getattr(sys, "orig_argv", [])
    return "-m" in argv[:-1] and argv[argv.index("-m") + 1].split(".")[0] == "sacpipe"


# `python -m sacpipe.X`: Ctrl-C in the second or so that torch, gymnasium and Hydra take to load
# would print a KeyboardInterrupt traceback from inside an import; it ends the command in one
# line instead, until the entry point hands SIGINT back to Python (sacpipe.signals.loaded). SIGTERM
# and SIGHUP, whose default action ends a process without a word, do the same, and a command then
# takes them as a Ctrl-C (a hangup ignored from the start, as under nohup, stays ignored). Python
# sets sys.argv[0] to "-m" only while it locates the module; an import of sacpipe in a program,
# or from another package's module run with -m, leaves the handlers alone.
if sys.argv[:1] == ["-m"] and _sacpipe_command():
    for _signum, _default in (
        (signal.SIGINT, signal.default_int_handler),  # SIG_IGN in a background job: left so
        (signal.SIGTERM, signal.SIG_DFL),
        (signal.SIGHUP, signal.SIG_DFL),
    ):
        if signal.getsignal(_signum) is _default:
            signal.signal(_signum, interrupted_while_loading)
    sys.excepthook = told_mujoco_gl(sys.excepthook)

# A parallel sweep's worker (sacpipe.signals.SWEEP_STOP_ENV): a stop signal stops the sweep from here on.
if os.environ.get(SWEEP_STOP_ENV):
    from sacpipe.sweep import hold_sweep_signals

    hold_sweep_signals()

absolute_key_env()  # before a job changes its working directory

import gymnasium as gym  # noqa: E402

__version__ = "0.1.0"

# TorchRL logs at INFO by default, e.g. a coloured "Initialized LazyTensorStorage ..." line per replay
# buffer; a run prints its own lines. RL_LOGGING_LEVEL=INFO (TorchRL's variable) brings them back.
# TorchRL passes the variable to setLevel as it is, so a lowercase or unknown one failed every
# command, --help too: a name in any case is taken, anything else said in one line and dropped.
_level = os.environ.get("RL_LOGGING_LEVEL", "WARNING").strip().upper()
if _level not in ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"):
    print(
        f"sacpipe: RL_LOGGING_LEVEL={os.environ['RL_LOGGING_LEVEL']} is not a logging level (DEBUG, INFO, "
        "WARNING, ERROR, CRITICAL): TorchRL logs at WARNING",
        file=sys.stderr,
    )
    _level = "WARNING"
os.environ["RL_LOGGING_LEVEL"] = _level  # read when torchrl is first imported
logging.getLogger("torchrl").setLevel(_level)  # in case it already was

# sacpipe's own envs, registered by id without importing them (pybullet loads on first make).
BULLET_PENDULUM_ID = "sacpipe/InvertedPendulumBullet-v0"
if BULLET_PENDULUM_ID not in gym.registry:
    gym.register(
        id=BULLET_PENDULUM_ID,
        entry_point="sacpipe.bullet_pendulum:InvertedPendulumBulletEnv",
        max_episode_steps=1000,
    )
