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


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    if cfg.episodes < 1:
        fail(f"episodes={cfg.episodes!r} is not allowed: an integer >= 1")
    if cfg.video_steps is not None and cfg.video_steps < 1:
        fail(f"video_steps={cfg.video_steps!r} is not allowed: an integer >= 1, or null for the whole episode")
    if cfg.video_format not in ("mp4", "gif"):
        fail(f"video_format={cfg.video_format!r} is not allowed: mp4 or gif")
    import numpy as np
    import torch

    from sacpipe.checkpoint import CheckpointLoadError, find_checkpoint, load_components
    from sacpipe.envs import episode_limit, make_env
    from sacpipe.evaluation import evaluate_policy
    from sacpipe.networks import make_actor
    from sacpipe.resume import saved_config
    from sacpipe.trainer import resolve_device

    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    try:
        path = find_checkpoint(cfg.checkpoint)
        train_cfg = saved_config(path)
        env = make_env(train_cfg.env, seed=cfg.seed, device=str(device))
        actor = make_actor(train_cfg.network, env.observation_spec, env.action_spec).to(device)
        load_components(path, {"actor": actor}, map_location=device)
    except CheckpointLoadError as err:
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

        from sacpipe.video import render_kwargs, write_video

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
        frames = torch.cat([rollout["pixels"][:1], rollout["next", "pixels"]]).cpu().numpy()
        default = path.parent.parent / "videos" / f"eval.{cfg.video_format}"
        video_path = Path(cfg.video_path) if cfg.video_path else default
        write_video(frames, video_path, cfg.fps)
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
