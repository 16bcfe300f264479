"""pybullet's ``InvertedPendulumBulletEnv-v0`` as a gymnasium-native env.

The study validated SAC on pybullet's inverted pendulum. pybullet's own ``pybullet_envs`` needs the
unmaintained ``gym`` package and fails to import beside NumPy 2 and gymnasium, so this module
drives pybullet directly and reproduces that task (``pybullet_envs/gym_pendulum_envs.py`` and
``robot_pendula.py`` of pybullet 3.2):

* the MJCF model ``pybullet_data/mjcf/inverted_pendulum.xml`` (a cart on a slider, a pole on a hinge);
* observation ``(x, ẋ, cos θ, sin θ, θ̇)`` (5-dim, float32); action ``a ∈ [−1, 1]`` applied as slider
  torque ``100·a``; reward 1 per step; termination when ``|θ| > 0.2``;
* gravity 9.8, time step 0.0165 s, one physics step per action, 5 solver iterations;
* reset: the cart back at rest at 0, θ uniform in [−0.1, 0.1], θ̇ = 0; at most 1000 steps
  (the registered time limit).

Each env owns its physics client (``pybullet.DIRECT``: headless), so several envs in one process
do not interfere. ``import sacpipe`` registers it as ``sacpipe/InvertedPendulumBullet-v0``.
"""

from __future__ import annotations

import ctypes
import os
import sys
from contextlib import contextmanager
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np


@contextmanager
def _quiet_stdio():
    """Silence fds 1 and 2: pybullet's C code prints its build time on import and ``argv[0]=`` on
    every connection, which would interleave with the progress bar and logs."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    libc.fflush(None)
    saved = [os.dup(fd) for fd in (1, 2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in (1, 2):
        os.dup2(devnull, fd)
    try:
        yield
    finally:
        libc.fflush(None)
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


with _quiet_stdio():
    import pybullet
    import pybullet_data
    from pybullet_utils.bullet_client import BulletClient


TORQUE_SCALE = 100.0  # slider torque per unit of action
THETA_LIMIT = 0.2  # |θ| beyond this ends the episode
TIME_STEP = 0.0165  # seconds per physics step, one per action
GRAVITY = 9.8
INIT_THETA = 0.1  # θ starts uniform in [−INIT_THETA, INIT_THETA]


class InvertedPendulumBulletEnv(gym.Env):
    """Keep a pole upright by pushing its cart; 1 reward per step until the pole tips over."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": round(1 / TIME_STEP)}

    def __init__(self, render_mode: str | None = None, width: int = 320, height: int = 240) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' is supported (headless)")
        self.render_mode, self.width, self.height = render_mode, width, height
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32)

        with _quiet_stdio():
            self._p = BulletClient(connection_mode=pybullet.DIRECT)
        self._p.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self._p.setGravity(0, 0, -GRAVITY)
        self._p.setDefaultContactERP(0.9)
        self._p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=5, numSubSteps=1)
        path = os.path.join(pybullet_data.getDataPath(), "mjcf", "inverted_pendulum.xml")
        flags = pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        bodies = self._p.loadMJCF(path, flags=flags)
        self._body, self._slider, self._hinge = self._find_joints(bodies)
        self._initial_state = self._p.saveState()
        self._theta = 0.0

    def _find_joints(self, bodies) -> tuple[int, int, int]:
        joints = {}
        for body in bodies:
            for j in range(self._p.getNumJoints(body)):
                # pybullet_envs turns the default joint motors off like this before torque control.
                self._p.setJointMotorControl2(
                    body, j, pybullet.POSITION_CONTROL, positionGain=0.1, velocityGain=0.1, force=0
                )
                joints[self._p.getJointInfo(body, j)[1].decode()] = (body, j)
        (body, slider), (_, hinge) = joints["slider"], joints["hinge"]
        return body, slider, hinge

    def _observation(self) -> np.ndarray:
        self._theta, theta_dot = self._p.getJointState(self._body, self._hinge)[:2]
        x, vx = self._p.getJointState(self._body, self._slider)[:2]
        return np.array([x, vx, np.cos(self._theta), np.sin(self._theta), theta_dot], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._p.restoreState(self._initial_state)
        theta = self.np_random.uniform(-INIT_THETA, INIT_THETA)
        self._p.resetJointState(self._body, self._hinge, targetValue=theta, targetVelocity=0)
        self._p.setJointMotorControl2(self._body, self._hinge, pybullet.TORQUE_CONTROL, force=0)
        return self._observation(), {}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if not np.isfinite(action).all():
            raise ValueError(f"non-finite action {action}")
        torque = TORQUE_SCALE * float(np.clip(action[0], -1.0, 1.0))
        self._p.setJointMotorControl2(self._body, self._slider, pybullet.TORQUE_CONTROL, force=torque)
        self._p.stepSimulation()
        obs = self._observation()
        terminated = bool(abs(self._theta) > THETA_LIMIT)
        return obs, 1.0, terminated, False, {}

    def sacpipe_state(self) -> dict:
        """The joints' positions and velocities: all an episode in progress depends on (for an
        exact resume mid-episode; see ``sacpipe.envs.sim_state``)."""
        return {
            name: list(self._p.getJointState(self._body, joint)[:2])
            for name, joint in (("slider", self._slider), ("hinge", self._hinge))
        }

    def sacpipe_load_state(self, state: dict) -> None:
        self._p.restoreState(self._initial_state)
        for name, joint in (("slider", self._slider), ("hinge", self._hinge)):
            position, velocity = state[name]
            self._p.resetJointState(self._body, joint, targetValue=position, targetVelocity=velocity)
        self._p.setJointMotorControl2(self._body, self._hinge, pybullet.TORQUE_CONTROL, force=0)
        self._theta = state["hinge"][0]

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        view = self._p.computeViewMatrix(
            cameraEyePosition=[0, -2.2, 0.8], cameraTargetPosition=[0, 0, 0.3], cameraUpVector=[0, 0, 1]
        )
        proj = self._p.computeProjectionMatrixFOV(fov=60, aspect=self.width / self.height, nearVal=0.1, farVal=10)
        _, _, rgba, _, _ = self._p.getCameraImage(
            self.width, self.height, viewMatrix=view, projectionMatrix=proj, renderer=pybullet.ER_TINY_RENDERER
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3]

    def close(self) -> None:
        if getattr(self, "_p", None) is not None:
            self._p.disconnect()
            self._p = None
