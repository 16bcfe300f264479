"""Videos of the policy: one deterministic episode, rendered offscreen, as MP4 or GIF.

``python -m sacpipe.evaluate video=true`` films a checkpoint; training with ``eval.video=true``
films the policy every ``eval.video_every``-th evaluation and at the end, into
``RUN/videos/eval-<env step>.mp4``, and logs it to wandb and TensorBoard through TorchRL's
``log_video`` (as CleanRL's ``capture_video`` and TorchRL's ``VideoRecorder`` do).

MuJoCo renders offscreen through EGL unless ``MUJOCO_GL`` says otherwise (``osmesa``: Mesa's
software renderer, ``apt-get install libosmesa6``); the backend is picked when the first render
context is made, so setting it here, after MuJoCo was imported, still takes effect.
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sacpipe.config import EnvConfig
from sacpipe.envs import EnvError, gym_of, make_env
from sacpipe.messages import first_line
from sacpipe.rundir import written_whole
from sacpipe.signals import EvaluationStopped, reraise_interrupt

WIDTH, HEIGHT, FPS = 320, 240, 30
CAMERA = "track"  # MuJoCo's camera that follows the agent, in the models that have one (HalfCheetah)


def render_kwargs(env_id: str, width: int, height: int, camera: str | None) -> dict:
    """``gymnasium.make`` kwargs for filming ``env_id``: the frame size, and for a MuJoCo env the
    camera ``camera`` names (gymnasium 1.x otherwise films from a free camera the agent runs out of)."""
    import gymnasium as gym

    kwargs = {"width": width, "height": height}
    if camera and "mujoco" in str(gym.spec(env_id).entry_point):
        kwargs["camera_name"] = camera
    return kwargs


def missing_camera(env, camera: str | None) -> list[str] | None:
    """The cameras of ``env``'s MuJoCo model when ``camera`` is none of them (gymnasium then
    films from its free camera without a word); None when it is one, or the env has no model."""
    model = getattr(gym_of(env).unwrapped, "model", None)
    if camera is None or model is None or not hasattr(model, "ncam"):
        return None
    import mujoco

    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    return None if camera in names else [name for name in names if name]


def write_video(frames: np.ndarray, path: Path, fps: int) -> None:
    """Write uint8 frames (T×H×W×3) as MP4 (imageio-ffmpeg) or GIF, by ``path``'s suffix.

    Written whole or not at all (:func:`sacpipe.rundir.written_whole`): a half-written MP4 looks
    like a video and plays nothing; a file already at ``path`` is then left as it was.
    """
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with written_whole(path) as partial:  # its suffix picks imageio's writer
            if path.suffix == ".gif":
                imageio.mimsave(partial, list(frames), duration=1000 / fps, loop=0)
            else:  # ffmpeg's own lines would say twice what the error below says once
                imageio.mimsave(partial, list(frames), fps=fps, macro_block_size=1, ffmpeg_log_level="quiet")
            if shutil.disk_usage(partial.parent).free < 64 * 1024:
                # ffmpeg, a child process, may end "successfully" with its file cut short by a full disk
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    except OSError as err:
        if err.errno != errno.ENOSPC and shutil.disk_usage(path.parent).free < frames.nbytes // 10:
            # ffmpeg writes in a child process: its ENOSPC reaches this one as a broken pipe
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
        raise


class EpisodeFilm:
    """Films one deterministic episode of ``env`` at a time, from the same start each time (the
    render env is reseeded), on an env of its own: the run's other envs and RNGs are untouched,
    so a run with videos trains exactly as one without.

    The render env is made, and one frame rendered, when this is built, so that a machine that
    cannot render says so in one line before training starts.

    Raises:
        EnvError: if the env cannot render here (no EGL or OSMesa, a renderer that fails to start).
    """

    def __init__(self, env: EnvConfig, *, seed: int, device: str, max_steps: int) -> None:
        os.environ.setdefault("MUJOCO_GL", "egl")
        self.seed, self.max_steps = seed, max_steps
        hook = sys.unraisablehook  # a half-made GL context complains from its __del__: one line is enough
        sys.unraisablehook = lambda _: None
        try:
            try:
                self.env = make_env(
                    env, device=device, pixels=True, render_kwargs=render_kwargs(env.id, WIDTH, HEIGHT, CAMERA)
                )
                self.env.set_seed(seed)
                self.env.reset()
                return
            except EnvError:
                raise
            except Exception as err:  # the renderers' errors (EGL, OSMesa, pybullet) share no base class
                reraise_interrupt(err)
                reason = first_line(err)
        finally:
            sys.unraisablehook = hook
        raise EnvError(
            f"eval.video=true: {env.id} cannot render here (MUJOCO_GL={os.environ['MUJOCO_GL']}: {reason}); "
            "set MUJOCO_GL=egl, or MUJOCO_GL=osmesa (apt-get install libosmesa6), or train with eval.video=false"
        )

    @torch.no_grad()
    def record(
        self, policy: TensorDictModuleBase, should_stop: Callable[[], bool] | None = None
    ) -> tuple[torch.Tensor, float]:
        """One episode: its frames (T×H×W×3 uint8, the first observation's included) and its return.

        Raises:
            EvaluationStopped: if ``should_stop`` asked for a stop (a HalfCheetah episode takes ~50 s here).
        """

        def after_step(env, td) -> None:
            if should_stop is not None and should_stop():
                raise EvaluationStopped

        self.env.set_seed(self.seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = self.env.rollout(self.max_steps, policy, break_when_any_done=True, callback=after_step)
        frames = torch.cat([rollout["pixels"][:1], rollout["next", "pixels"]]).cpu()
        return frames, rollout["next", "reward"].sum().item()

    def close(self) -> None:
        self.env.close()
