"""Evaluate a checkpoint: ``python -m sacpipe.evaluate checkpoint=PATH episodes=10 [video=true]``.

Prints the mean and standard deviation of the deterministic return (the policy acts with its
squashed mean), after a line per episode on stderr (its return and length). ``video=true`` also
records one deterministic episode to MP4 (or GIF), saying where before it starts (a HalfCheetah
episode on film takes about a minute); MuJoCo renders offscreen on the CPU through EGL
(``MUJOCO_GL=egl`` is set unless already set). What it measured (each episode's return and length,
their mean and std, the checkpoint's env step and the settings) is written as JSON to
``RUN/evaluations/<checkpoint>.json``, or to ``out=FILE.json``. ``python -m sacpipe.evaluate RUN``,
a bare path as ``plot`` and ``report`` take it, is ``checkpoint=RUN``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import NoReturn

os.environ.setdefault("MUJOCO_GL", "egl")  # before gymnasium imports mujoco

import hydra
from omegaconf import DictConfig

from sacpipe.cli import hydra_cli
from sacpipe.messages import first_line, mujoco_gl_error, plural
from sacpipe.schemas import register_configs
from sacpipe.signals import fail, reraise_interrupt

register_configs()  # the schema conf/evaluate.yaml extends


def evaluate(cfg: DictConfig) -> None:
    """What ``python -m sacpipe.evaluate`` does with its composed config: a line per episode (its
    return and length) and the video's path as it is filmed on stderr, the results on stdout.

    A Ctrl-C ends it with exit status 130 and a line saying what was left undone; a video cut
    short is not written (:func:`sacpipe.video.write_video` writes it whole or not at all).
    """
    refuse_bad_settings(cfg)
    import torch

    try:  # MuJoCo checks MUJOCO_GL when TorchRL first imports it
        from sacpipe.checkpoint import CheckpointLoadError, find_checkpoint, load_components
    except RuntimeError as err:
        if (line := mujoco_gl_error(err)) is None:
            raise
        fail(line)
    from sacpipe.device import resolve_device
    from sacpipe.envs import EnvError, episode_limit, make_env
    from sacpipe.evaluation import eval_env_config, evaluate_policy
    from sacpipe.losses import make_policy
    from sacpipe.resume import saved_config

    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    try:
        path = find_checkpoint(cfg.checkpoint)
        train_cfg = saved_config(path)
        env_cfg = eval_env_config(train_cfg.env, train_cfg.eval, cfg.max_episode_steps)
        env = make_env(env_cfg, seed=cfg.seed, device=str(device))
        actor = make_policy(train_cfg.loss, train_cfg.network, env.observation_spec, env.action_spec).to(device)
        load_components(path, {"actor": actor}, map_location=device)
    except (CheckpointLoadError, EnvError) as err:
        fail(str(err))
    max_steps = episode_limit(env_cfg)
    render_env = film_env(cfg, env_cfg, device) if cfg.video else None

    say(
        f"evaluating {path} on {train_cfg.env.id}: {plural(cfg.episodes, 'deterministic episode')} "
        f"of at most {max_steps} steps"
    )
    returns, lengths = [], []
    try:
        for episode in range(1, cfg.episodes + 1):
            start = time.perf_counter()
            # one at a time: the same episodes, in the same order, as evaluate_policy(env, actor, cfg.episodes)
            ((value, length),) = evaluate_policy(env, actor, 1, max_steps)
            returns.append(value)
            lengths.append(int(length))
            say(
                f"episode {episode}/{cfg.episodes}: return {value:.2f} in {length} steps "
                f"({time.perf_counter() - start:.1f} s)"
            )
    except KeyboardInterrupt:
        fail(f"interrupted after {len(returns)} of {plural(cfg.episodes, 'episode')}: no result", code=130)
    env.close()
    results = results_record(cfg, path, train_cfg.env.id, max_steps, returns, lengths)
    print(
        f"{train_cfg.env.id} | {path} | {plural(cfg.episodes, 'episode')} | return {results['return_mean']:.2f} ± "
        f"{results['return_std']:.2f} (min {results['return_min']:.2f}, max {results['return_max']:.2f})",
        flush=True,
    )
    target = results_path(cfg, path)
    write_results(results, target)  # before filming, which a Ctrl-C or the renderer may end
    if render_env is not None:
        results["video"] = str(film(cfg, render_env, train_cfg.env.id, path, actor, max_steps).resolve())
        write_results(results, target, say=False)


def results_record(cfg: DictConfig, path: Path, env_id: str, max_steps: int, returns: list, lengths: list) -> dict:
    """What an evaluation measured, and how: the JSON file it writes."""
    import numpy as np

    from sacpipe import __version__
    from sacpipe.integrity import checkpoint_step

    values = np.array(returns, dtype=float)
    return {
        "checkpoint": str(path.resolve()),
        "env_step": checkpoint_step(path),
        "env_id": env_id,
        "episodes": cfg.episodes,
        "max_episode_steps": max_steps,
        "seed": cfg.seed,
        "policy": "deterministic (the squashed mean)",
        "returns": [float(v) for v in returns],
        "lengths": lengths,
        "return_mean": float(values.mean()),
        "return_std": float(values.std()),
        "return_min": float(values.min()),
        "return_max": float(values.max()),
        "length_mean": float(np.mean(lengths)),
        "video": None,
        "sacpipe_version": __version__,
    }


def results_path(cfg: DictConfig, checkpoint: Path) -> Path:
    """``out=``, or ``RUN/evaluations/<checkpoint>.json`` (a later evaluation of that checkpoint replaces it)."""
    from sacpipe.rundir import run_dir_of

    return Path(cfg.out) if cfg.out else run_dir_of(checkpoint) / "evaluations" / f"{checkpoint.name}.json"


def write_results(results: dict, target: Path, say: bool = True) -> None:
    """The results' JSON, whole or not at all; one line says where (stdout), or why not (status 1)."""
    from sacpipe.rundir import write_json

    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        write_json(target, results)
    except OSError as err:
        fail(f"cannot write the results to {err.filename or target}: {err.strerror or err}; give another out=", code=1)
    if say:
        print(f"results: {target}", flush=True)


def refuse_bad_settings(cfg: DictConfig) -> None:
    """Refuse, in one line before anything loads, a missing checkpoint, a bad value, and a video
    setting that would fail after the episodes."""
    from omegaconf import OmegaConf

    from sacpipe.config import ConfigError
    from sacpipe.validation import validate_evaluate

    missing = [str(key) for key in cfg if OmegaConf.is_missing(cfg, key) or cfg[key] == ""]
    if missing:
        fail(
            f"{missing[0]}= is missing: name the run to evaluate (its folder, its checkpoints/ folder or one "
            "checkpoint), e.g. python -m sacpipe.evaluate checkpoint=outputs/runs/DATE/RUN episodes=10"
        )
    try:
        validate_evaluate(cfg)
    except ConfigError as err:
        fail(f"invalid config: {err}")
    if cfg.video_path and not cfg.video:
        fail(f"video_path={cfg.video_path} films nothing without video=true: give both, or neither")
    if cfg.out and (Path(cfg.out).suffix != ".json" or Path(cfg.out).is_dir()):  # before the episodes, not after
        fail(f"out={cfg.out}: name a .json file for the results, e.g. out=cheetah_eval.json")
    if cfg.video and cfg.video_path:  # refused before the episodes, not after them
        video_path = Path(cfg.video_path)
        if video_path.suffix not in (".mp4", ".gif") or video_path.is_dir():
            fail(f"video_path={video_path}: name an .mp4 or .gif file (its suffix picks the format), e.g. cheetah.mp4")


def film_env(cfg: DictConfig, env_cfg: DictConfig, device):
    """The env that films the episode, made before the episodes are played, so that a renderer
    that cannot start, a frame size it cannot make or a camera the model lacks is said before
    them, not after (a HalfCheetah episode takes seconds, twenty of them minutes)."""
    from sacpipe.envs import make_env
    from sacpipe.video import CAMERA, missing_camera, render_kwargs

    try:
        render_env = make_env(
            env_cfg,
            seed=cfg.seed,
            device=str(device),
            pixels=True,
            render_kwargs=render_kwargs(env_cfg.id, cfg.video_width, cfg.video_height, cfg.video_camera),
        )
    except Exception as err:  # the renderer's own errors (EGL/OSMesa, camera, size) share no base class
        unrenderable(cfg, env_cfg.id, err)
    cameras = missing_camera(render_env, cfg.video_camera)
    if cameras is not None and cfg.video_camera != CAMERA:  # gymnasium would film from its free camera
        render_env.close()
        fail(
            f"video_camera={cfg.video_camera}: {env_cfg.id} has no such camera (its cameras: "
            f"{', '.join(cameras) or 'none'}); name one of them, or video_camera=null for the env's default view"
        )
    return render_env


def unrenderable(cfg: DictConfig, env_id: str, err: Exception) -> NoReturn:
    """End the command with the line that says why ``env_id`` could not be filmed."""
    reraise_interrupt(err)
    sys.unraisablehook = lambda unraisable: None  # the half-made renderer's finalizers fail alike at exit
    fail(
        f"video: {env_id} could not be rendered (MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
        f"video_camera={cfg.video_camera}, {cfg.video_width}x{cfg.video_height}): {first_line(err)}; "
        "try MUJOCO_GL=egl or osmesa, another video_camera or size, or video=false"
    )


def film(cfg: DictConfig, render_env, env_id: str, path: Path, actor, max_steps: int) -> Path:
    """One deterministic episode of ``actor`` on ``render_env`` to ``cfg.video_path`` (default
    ``RUN/videos/eval.<format>``)."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from sacpipe.rundir import VIDEO_DIR, run_dir_of
    from sacpipe.video import write_video

    default = run_dir_of(path) / VIDEO_DIR / f"eval.{cfg.video_format}"
    video_path = Path(cfg.video_path) if cfg.video_path else default
    steps = cfg.video_steps or max_steps
    say(f"video: filming one episode (at most {steps} steps) into {video_path}")
    try:
        try:
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                rollout = render_env.rollout(steps, actor, break_when_any_done=True)
            render_env.close()
        except Exception as err:  # the renderer can still fail on a later frame
            unrenderable(cfg, env_id, err)
        frames = torch.cat([rollout["pixels"][:1], rollout["next", "pixels"]]).cpu().numpy()
        try:
            write_video(frames, video_path, cfg.fps)
        except OSError as err:
            fail(f"video_path={video_path}: cannot write the video ({err.strerror or err}); give another video_path")
    except KeyboardInterrupt:
        fail(f"interrupted while filming: no video written (nothing at {video_path} was changed)", code=130)
    print(
        f"video: {video_path} ({len(frames)} frames, return of these {len(frames) - 1} steps "
        f"{rollout['next', 'reward'].sum().item():.2f})"
    )
    return video_path


def say(line: str) -> None:
    """A progress line on stderr (stdout keeps the results)."""
    print(f"sacpipe: {line}", file=sys.stderr, flush=True)


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


HYDRA_VALUE_FLAGS = {  # Hydra's flags that take the next argument as their value
    *("-cp", "--config-path", "-cn", "--config-name", "-cd", "--config-dir", "--experimental-rerun"),
    *("-c", "--cfg", "-p", "--package", "-i", "--info"),
}


def bare_path_as_checkpoint(argv: list[str]) -> list[str]:
    """``evaluate RUN`` as ``evaluate checkpoint=RUN``: the first argument that is neither a flag, a
    flag's value nor a ``key=value`` setting (a path holding ``=``, as a sweep job's folder does,
    is taken as a path where it exists); and ``--out FILE`` (as ``export`` takes it) as ``out=FILE``."""
    converted, previous = [argv[0]], ""
    taken = any(arg.startswith("checkpoint=") for arg in argv[1:])  # a bare word then is no second one
    args = iter(argv[1:])
    for arg in args:
        if arg == "--out" or arg.startswith("--out="):
            value = arg.partition("=")[2] if "=" in arg else next(args, "")
            if not value:
                fail("--out needs a file for the results, e.g. --out cheetah_eval.json")
            converted.append(f"out={value}")
            continue
        bare = not arg.startswith("-") and previous not in HYDRA_VALUE_FLAGS
        if bare and not taken and ("=" not in arg or Path(arg).exists()) and not arg.startswith("checkpoint="):
            arg, taken = f"checkpoint={arg}", True
        converted.append(arg)
        previous = arg
    return converted


def cli(argv: list[str]) -> None:
    """``python -m sacpipe.evaluate ARGS``: ``key=value`` overrides (and Hydra's own flags)."""
    from sacpipe.config import EvaluateConfig

    argv = bare_path_as_checkpoint(argv)
    try:
        hydra_cli(main, argv, EvaluateConfig, "sacpipe.evaluate", "checkpoint=RUN episodes=10", "the evaluation")
    except KeyboardInterrupt:
        fail("interrupted", code=130)


if __name__ == "__main__":
    from sacpipe.cli import command

    command(lambda: cli(sys.argv))
