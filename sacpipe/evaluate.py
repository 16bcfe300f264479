"""Evaluate a checkpoint: ``python -m sacpipe.evaluate checkpoint=PATH episodes=10 [video=true]``.

Prints the mean and standard deviation of the deterministic return (the policy acts with its
squashed mean). ``video=true`` also records one deterministic episode to MP4 (or GIF); MuJoCo
renders offscreen on the CPU through EGL (``MUJOCO_GL=egl`` is set unless already set).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before gymnasium imports mujoco

import hydra
from omegaconf import DictConfig

from sacpipe.cli import fail, quote_path_overrides
from sacpipe.config import register_configs

register_configs()  # the schema conf/evaluate.yaml extends


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from sacpipe.config import ConfigError
    from sacpipe.validation import validate_evaluate

    try:
        validate_evaluate(cfg)
    except ConfigError as err:
        fail(f"invalid config: {err}")
    import numpy as np
    import torch

    try:  # MuJoCo checks MUJOCO_GL when TorchRL first imports it
        from sacpipe.checkpoint import CheckpointLoadError, find_checkpoint, load_components
    except RuntimeError as err:
        if "MUJOCO_GL" not in str(err):
            raise
        fail(f"{err}: unset it (sacpipe then uses egl), or set egl, osmesa or glfw")
    from sacpipe.device import resolve_device
    from sacpipe.envs import EnvError, episode_limit, make_env
    from sacpipe.evaluation import evaluate_policy
    from sacpipe.networks import make_actor
    from sacpipe.resume import saved_config

    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    try:
        path = find_checkpoint(cfg.checkpoint)
        train_cfg = saved_config(path)
        env = make_env(train_cfg.env, seed=cfg.seed, device=str(device))
        actor = make_actor(train_cfg.network, env.observation_spec, env.action_spec).to(device)
        load_components(path, {"actor": actor}, map_location=device)
    except (CheckpointLoadError, EnvError) as err:
        fail(str(err))
    max_steps = episode_limit(train_cfg.env)

    returns = np.array(evaluate_policy(env, actor, cfg.episodes, max_steps))
    env.close()
    print(
        f"{train_cfg.env.id} | {path} | {cfg.episodes} episodes | "
        f"return {returns.mean():.2f} ± {returns.std():.2f} (min {returns.min():.2f}, max {returns.max():.2f})"
    )

    if cfg.video:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        from sacpipe.rundir import run_dir_of
        from sacpipe.video import VIDEO_DIR, render_kwargs, write_video

        try:
            render_env = make_env(
                train_cfg.env,
                seed=cfg.seed,
                device=str(device),
                pixels=True,
                render_kwargs=render_kwargs(train_cfg.env.id, cfg.video_width, cfg.video_height, cfg.video_camera),
            )
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                rollout = render_env.rollout(cfg.video_steps or max_steps, actor, break_when_any_done=True)
            render_env.close()
        except Exception as err:  # the renderer's own errors (EGL/OSMesa, camera, size) share no base class
            sys.unraisablehook = lambda unraisable: None  # the half-made renderer's finalizers fail alike at exit
            reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            fail(
                f"video: {train_cfg.env.id} could not be rendered (MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
                f"video_camera={cfg.video_camera}, {cfg.video_width}x{cfg.video_height}): {reason}; "
                "try MUJOCO_GL=egl or osmesa, another video_camera or size, or video=false"
            )
        frames = torch.cat([rollout["pixels"][:1], rollout["next", "pixels"]]).cpu().numpy()
        default = run_dir_of(path) / VIDEO_DIR / f"eval.{cfg.video_format}"
        video_path = Path(cfg.video_path) if cfg.video_path else default
        try:
            write_video(frames, video_path, cfg.fps)
        except OSError as err:
            fail(f"video_path={video_path}: cannot write the video ({err.strerror or err}); give another video_path")
        print(
            f"video: {video_path} ({len(frames)} frames, return of these {len(frames) - 1} steps "
            f"{rollout['next', 'reward'].sum().item():.2f})"
        )


if __name__ == "__main__":
    sys.argv = quote_path_overrides(sys.argv)
    try:
        main()
    except KeyboardInterrupt:
        sys.exit(130)
