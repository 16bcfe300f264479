"""eval.video=true: one deterministic episode filmed into RUN/videos/ and shown in the offline
wandb run and in TensorBoard, against env steps, without changing a number of the run."""

from __future__ import annotations

from pathlib import Path

import pytest

from sacpipe.envs import EnvError
from sacpipe.loggers import csv_texts

from ..conftest import TINY, compose_config, train_cli, train_inprocess, wandb_history, wandb_records

VIDEO = ["eval.video=true", "eval.video_every=2"]
LONGER = ["total_steps=360"]  # TINY's evaluations at 120 and 240, and the final one at 360


def test_videos_are_written_and_logged_to_wandb_and_tensorboard(tmp_path: Path):
    run_dir = tmp_path / "run"
    backends = ["logger=wandb", "logger.backends=[csv,wandb,tensorboard]"]
    train_cli(run_dir, ["env=inverted_pendulum", *TINY, *LONGER, *VIDEO, *backends])
    # Every 2nd evaluation (240, not 120) and at the end (360).
    videos = sorted((run_dir / "videos").iterdir())
    assert [p.name for p in videos] == ["eval-000000000240.mp4", "eval-000000000360.mp4"]
    import imageio.v2 as imageio

    frames = imageio.mimread(videos[0], memtest=False)
    assert len(frames) >= 2 and frames[0].shape == (240, 320, 3) and max(f.std() for f in frames) > 5

    data = next((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    shown = [row for row in wandb_history(data) if row.get("eval/video/_type") == "video-file"]
    assert [row["eval/step"] for row in shown] == [240, 360]  # plotted against env steps
    assert (data.parent / "files" / shown[0]["eval/video/path"]).stat().st_size > 1000
    metrics = {
        r.metric.name: r.metric.step_metric for r in wandb_records(data) if r.WhichOneof("record_type") == "metric"
    }
    assert metrics["eval/video"] == metrics["eval/return_mean"] == "eval/step"

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    event = next((run_dir / "tensorboard").rglob("events.out.tfevents.*"))
    acc = EventAccumulator(str(event.parent), size_guidance={"images": 0})
    acc.Reload()
    assert [(e.step, e.width, e.height) for e in acc.Images("eval/video")] == [(240, 320, 240), (360, 320, 240)]
    plain = tmp_path / "plain"
    train_inprocess(plain, ["env=inverted_pendulum", *TINY, *LONGER])
    assert csv_texts(run_dir) == csv_texts(plain)  # filming changed no number of the run


def test_a_renderer_that_cannot_start_is_one_line_before_training(monkeypatch, tmp_path: Path):
    from sacpipe import video
    from sacpipe.trainer import Trainer

    def no_display(*args, pixels=False, **kwargs):
        raise RuntimeError("Cannot initialize a EGL device display.\nmore lines")

    monkeypatch.setattr(video, "make_env", no_display)
    with pytest.raises(EnvError) as refused:
        Trainer(compose_config(["env=inverted_pendulum", *TINY, *VIDEO]), tmp_path)
    message = str(refused.value)
    assert "\n" not in message and message.startswith("eval.video=true: InvertedPendulum-v5 cannot render here")
    assert "RuntimeError: Cannot initialize a EGL device display." in message and "MUJOCO_GL=osmesa" in message


def test_a_stop_during_the_final_video_ends_interrupted_and_a_resume_films_it(monkeypatch, tmp_path: Path):
    import os
    import signal

    from sacpipe.evaluation import Evaluator

    shoot = Evaluator.shoot
    sent = []

    def stopped_while_filming(self, *args, **kwargs):
        if not sent:  # the first film is the final one: eval.video_every is past TINY's evaluations
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
        return shoot(self, *args, **kwargs)

    monkeypatch.setattr(Evaluator, "shoot", stopped_while_filming)
    run_dir = tmp_path / "run"
    overrides = ["env=inverted_pendulum", *TINY, "eval.video=true", "eval.video_every=100"]
    summary = train_inprocess(run_dir, overrides)
    assert summary["status"] == "interrupted" and summary["env_steps"] == 240  # not "completed" without its video
    assert not (run_dir / "videos").exists() or not list((run_dir / "videos").iterdir())
    from sacpipe.resume import resume_target, saved_config
    from sacpipe.trainer import train

    _, checkpoint = resume_target(run_dir)
    summary = train(saved_config(checkpoint), run_dir, resume_from=checkpoint)
    assert summary["status"] == "completed"
    assert [p.name for p in (run_dir / "videos").iterdir()] == ["eval-000000000240.mp4"]


def test_a_film_is_as_long_as_the_evaluation_episodes_not_the_training_ones():
    import torch

    from sacpipe.evaluation import Evaluator
    from sacpipe.networks import make_actor

    lengths = ["env.max_episode_steps=30", "eval.max_episode_steps=45"]
    cfg = compose_config(["env=halfcheetah", *lengths, "eval.video=true", "network.hidden_sizes=[16]"])
    evaluator = Evaluator(cfg.env, cfg.eval, seed=0, device=torch.device("cpu"))
    try:
        actor = make_actor(cfg.network, evaluator.env.observation_spec, evaluator.env.action_spec)
        frames, _ = evaluator.film.record(actor)
    finally:
        evaluator.close()
    assert frames.shape[0] == 1 + 45  # the first observation, then one frame per step: HalfCheetah never ends early
