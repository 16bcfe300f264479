"""The command line as a user runs it, with a tiny budget.

Tests about what a run writes train in-process (:func:`~tests.conftest.train_inprocess`, the
CLI's compose → validate → train path); the ones about the CLI itself run it.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from sacpipe.runs import SUMMARY_NUMBERS

from ..conftest import (
    CONF_DIR,
    SHORT_EPISODES,
    TINY,
    read_scalar,
    run_module,
    train_cli,
    train_inprocess,
    wandb_history,
)

ENVS = {
    "halfcheetah": ["env=halfcheetah", *SHORT_EPISODES],
    "inverted_pendulum": ["env=inverted_pendulum"],
    "inverted_pendulum_bullet": ["env=inverted_pendulum_bullet"],
    "gym": ["env=gym", "env.id=Pendulum-v1", *SHORT_EPISODES],
    # envs whose episodes end in falls; their own 1000-step limit
    "hopper": ["env=hopper"],
    "walker2d": ["env=walker2d"],
    "ant": ["env=ant"],
}
SUMMARY_KEYS = {"status", *SUMMARY_NUMBERS}
EPISODE_METRICS = ["index", "return", "length", "reward_per_step", "alpha", "entropy"]


def test_every_env_option_is_exercised():
    assert set(ENVS) == {p.stem for p in (CONF_DIR / "env").glob("*.yaml")}


@pytest.mark.parametrize("alpha", ["auto", "fixed"])
@pytest.mark.parametrize("env", list(ENVS))
def test_train_each_env_and_alpha(env, alpha, tmp_path: Path):
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, [*ENVS[env], f"alpha={alpha}", *TINY])

    assert summary.keys() >= SUMMARY_KEYS
    assert summary["status"] == "completed"
    assert summary["env_steps"] == 240
    assert summary["updates"] > 0 and summary["episodes"] > 0
    assert summary["env_steps_per_s"] > 0 and summary["updates_per_s"] > 0
    assert summary["best_eval_return"] >= summary["final_eval_return"]

    episodes = {m: read_scalar(run_dir, f"episode/{m}") for m in EPISODE_METRICS}
    assert len({len(rows) for rows in episodes.values()}) == 1  # one row per episode in every file
    assert len(episodes["return"]) == summary["episodes"]
    for (_, ret), (_, length), (_, rps) in zip(
        episodes["return"], episodes["length"], episodes["reward_per_step"], strict=True
    ):
        assert rps == pytest.approx(ret / length, rel=1e-5)
    alphas = [a for _, a in episodes["alpha"]]
    if alpha == "fixed":
        assert set(alphas) == {1.0}
    else:
        assert alphas[-1] != 1.0  # it was tuned

    evals = read_scalar(run_dir, "eval/return_mean")
    assert [s for s, _ in evals] == [120, 240]  # every eval.every steps and once at the end
    assert evals[-1][1] == pytest.approx(summary["final_eval_return"])
    assert read_scalar(run_dir, "train/loss_qvalue") and read_scalar(run_dir, "time/env_steps_per_s")

    ckpts = sorted(p.name for p in (run_dir / "checkpoints").iterdir() if not p.name.startswith("."))
    assert ckpts == ["checkpoint-000000000120", "checkpoint-000000000240"]
    resolved = (run_dir / "config.yaml").read_text()
    assert f"mode: {alpha}" in resolved


@pytest.mark.parametrize("overrides", [["loss=twin_q_torchrl"], ["collector.kind=torchrl"]])
def test_reference_and_optional_paths_train(overrides, tmp_path: Path):
    # TorchRL's SACLoss and TorchRL's Collector (the references of the fast path).
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, ["env=halfcheetah", *SHORT_EPISODES, *overrides, *TINY])
    assert summary["status"] == "completed" and summary["updates"] > 0 and summary["episodes"] >= 2
    assert [s for s, _ in read_scalar(run_dir, "eval/return_mean")] == [120, 240]
    assert read_scalar(run_dir, "train/loss_qvalue")


@pytest.mark.parametrize("env", ["inverted_pendulum_bullet", "halfcheetah"])
def test_value_sac_trains(env, tmp_path: Path):
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, [f"env={env}", "loss=value_sac", *SHORT_EPISODES, *TINY])
    assert summary["status"] == "completed" and summary["updates"] > 0
    assert read_scalar(run_dir, "train/loss_value") and read_scalar(run_dir, "train/state_value")
    loss_state = next((run_dir / "checkpoints" / "checkpoint-000000000240" / "components").glob("*-loss"))
    assert "target_value_network_params" in (loss_state / "state.json").read_text()


def test_sessions_set_episode_length_and_reset_alpha(tmp_path: Path):
    run_dir = tmp_path / "run"
    sessions = (
        "schedule.sessions=[{episodes:3,max_episode_steps:20,reset_alpha:true},"
        "{episodes:4,max_episode_steps:10,reset_alpha:true},{episodes:null,max_episode_steps:15}]"
    )
    summary = train_inprocess(run_dir, ["env=halfcheetah", sessions, *TINY, "total_steps=300", "alpha.lr=0.05"])
    lengths = [v for _, v in read_scalar(run_dir, "episode/length")]
    session = [int(v) for _, v in read_scalar(run_dir, "episode/session")]
    alphas = [v for _, v in read_scalar(run_dir, "episode/alpha")]
    assert session[:7] == [0, 0, 0, 1, 1, 1, 1] and set(session[7:]) == {2}
    assert lengths[:7] == [20] * 3 + [10] * 4 and set(lengths[7:]) == {15}
    assert alphas[3] > alphas[2] * 3  # reset toward alpha.init = 1 at session 1's start
    assert alphas[7] < alphas[6]  # session 2 does not reset
    assert summary["env_steps"] == 300 and summary["session"] == 2
    saved = json.loads(next((run_dir / "checkpoints").glob("*300/components/*schedule/state.json")).read_text())
    assert "episodes_done" in json.dumps(saved)  # the schedule position is checkpointed


def test_schedule_ends_the_run_when_its_sessions_are_done(tmp_path: Path):
    run_dir = tmp_path / "run"
    sessions = "schedule.sessions=[{episodes:2,max_episode_steps:25}]"
    summary = train_inprocess(run_dir, ["env=halfcheetah", sessions, *TINY])
    assert summary["episodes"] == 2 and summary["env_steps"] == 80 + 2 * 25  # prefill + 2 episodes
    assert summary["status"] == "completed" and summary["final_eval_return"] is not None


def test_same_seed_same_results(tmp_path: Path):
    args = ["env=inverted_pendulum", *TINY, "seed=7"]
    first = train_inprocess(tmp_path / "a", args)
    second = train_inprocess(tmp_path / "b", args)
    assert first["final_eval_return"] == second["final_eval_return"]
    for metric in ("episode/return", "train/loss_qvalue", "train/loss_actor", "eval/return_mean"):
        assert read_scalar(tmp_path / "a", metric) == read_scalar(tmp_path / "b", metric)
    other = train_inprocess(tmp_path / "c", ["env=inverted_pendulum", *TINY, "seed=8"])
    assert read_scalar(tmp_path / "c", "train/loss_qvalue") != read_scalar(tmp_path / "a", "train/loss_qvalue")
    assert other["status"] == "completed"


def test_evaluate_prints_return_and_writes_video(tiny_run: Path, tmp_path: Path):
    video = tmp_path / "cartpole.mp4"
    proc = run_module("sacpipe.evaluate", [f"checkpoint={tiny_run}", "episodes=3", "video=true", f"video_path={video}"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "3 episodes" in proc.stdout and "return" in proc.stdout
    assert video.stat().st_size > 1000
    import imageio.v2 as imageio

    frames = imageio.mimread(video, memtest=False)
    assert len(frames) >= 2 and frames[0].shape == (240, 320, 3)
    assert max(f.std() for f in frames) > 5  # something was drawn


def test_evaluate_gif(tiny_run: Path, tmp_path: Path):
    # A run inside a sweep's folder, whose name holds "=" and "," (Hydra syntax elsewhere).
    run_dir = tmp_path / "alpha=fixed,schedule=single" / "seed0"
    shutil.copytree(tiny_run, run_dir)
    gif = tmp_path / "episode.gif"
    proc = run_module(
        "sacpipe.evaluate",
        [
            f"checkpoint={run_dir}",
            "episodes=1",
            "video=true",
            "video_format=gif",
            f"video_path={gif}",
            "video_width=64",
            "video_height=48",
            "video_steps=3",
        ],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(run_dir) in proc.stdout
    assert gif.read_bytes()[:3] == b"GIF"
    frames = int(re.search(r"\((\d+) frames", proc.stdout).group(1))
    assert 2 <= frames <= 4  # the first frame and at most video_steps more
    from PIL import Image

    assert 1 <= Image.open(gif).n_frames <= frames  # (the GIF writer merges repeated frames)


def test_evaluate_is_deterministic(tiny_run: Path):
    outs = [run_module("sacpipe.evaluate", [f"checkpoint={tiny_run}", "episodes=2"]) for _ in range(2)]
    assert outs[0].returncode == 0, outs[0].stderr[-3000:]
    assert outs[0].stdout == outs[1].stdout


def test_wandb_offline_run_files(tmp_path: Path):
    run_dir = tmp_path / "run"
    summary = train_cli(run_dir, ["env=inverted_pendulum", *TINY, "logger=wandb"])
    assert summary["status"] == "completed"
    runs = list((run_dir / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, list((run_dir / "wandb").iterdir())
    data = list(runs[0].glob("run-*.wandb"))
    assert data and data[0].stat().st_size > 0
    rows = wandb_history(data[0])
    keys = set().union(*rows)
    assert {"episode/return", "eval/return_mean", "train/loss_qvalue"} <= keys
    evals = [row["eval/return_mean"] for row in rows if "eval/return_mean" in row]
    assert evals[-1] == pytest.approx(summary["final_eval_return"])
    assert read_scalar(run_dir, "episode/return")  # the CSV record is kept beside the dashboard
    # The run id is checkpointed, so that a resume continues this wandb run.
    newest = max((run_dir / "checkpoints").glob("checkpoint-*"))
    run_state = json.loads(next((newest / "components").glob("*-run_state")).joinpath("value.json").read_text())
    assert runs[0].name.endswith(f"-{run_state['wandb_id']}")


def test_tensorboard_event_files(tmp_path: Path):
    run_dir = tmp_path / "run"
    train_inprocess(run_dir, ["env=inverted_pendulum", *TINY, "logger=tensorboard"])
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list((run_dir / "tensorboard").rglob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    assert "eval/return_mean" in acc.Tags()["scalars"]


def test_logger_none_writes_no_metrics(tmp_path: Path):
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, ["env=inverted_pendulum", *TINY, "logger=none"])
    assert summary["status"] == "completed" and not (run_dir / "metrics").exists()
    assert json.loads((run_dir / "summary.json").read_text())["final_eval_return"] is not None


def start_training(run_dir: Path, total_steps: int, **popen):
    """``python -m sacpipe.main`` of a tiny pendulum run, returned once it trains (losses are logged)."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sacpipe.main",
            "env=inverted_pendulum",
            *TINY,
            f"total_steps={total_steps}",
            f"hydra.run.dir={run_dir}",
        ],
        cwd=Path(__file__).resolve().parents[2],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )
    deadline = time.time() + 120
    while not (run_dir / "metrics" / "scalars" / "train").exists() and time.time() < deadline:
        time.sleep(0.5)
    return proc


def hangup_as_at_a_terminal() -> None:
    """The child's SIGHUP at its default, whatever this process's is (a test run under nohup ignores it)."""
    import signal

    signal.signal(signal.SIGHUP, signal.SIG_DFL)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGHUP"], ids=["ctrl-c", "terminal-closed"])
def test_ctrl_c_marks_the_run_interrupted(tmp_path: Path, sig: str):
    import signal

    run_dir = tmp_path / "run"
    proc = start_training(run_dir, 100000, preexec_fn=hangup_as_at_a_terminal)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert f"continue with: python -m sacpipe.main resume={run_dir}\n" in err  # the command, exactly
    assert f"continue with: python -m sacpipe.main resume={run_dir}\n" in (run_dir / "main.log").read_text()
    assert f"sacpipe: interrupted at env step {summary['env_steps']}/100000: " in err  # the closing line
    assert 0 < summary["env_steps"] < 100000
    newest = max(p.name for p in (run_dir / "checkpoints").glob("checkpoint-*"))
    assert int(newest.split("-")[1]) == summary["env_steps"]  # a checkpoint at the stop


def test_a_run_started_under_nohup_outlives_its_terminal(tmp_path: Path):
    import signal

    run_dir = tmp_path / "run"
    proc = start_training(run_dir, 1200, preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    proc.send_signal(signal.SIGHUP)  # its terminal closes: nohup said to train on
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "completed"


def test_a_hangup_behind_another_stop_asks_for_nothing_more():
    import signal

    from sacpipe.trainer import RunStop

    stop = RunStop((signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    stop(signal.SIGTERM, None)
    stop(signal.SIGHUP, None)  # systemd sends SIGTERM, then SIGHUP: the checkpoint is still written
    assert stop.requested and stop.signal_name == "SIGTERM"
    with pytest.raises(KeyboardInterrupt):
        stop(signal.SIGINT, None)  # a second Ctrl-C or SIGTERM still stops at once


@pytest.mark.parametrize("resume", ["RUN", "RUN,RUN"])
def test_a_sweep_of_resumes_is_refused_in_one_line_before_any_folder(resume: str, tiny_run: Path, tmp_path: Path):
    sweep = tmp_path / "sweep"
    value = resume.replace("RUN", str(tiny_run))
    proc = run_module("sacpipe.main", ["--multirun", f"resume={value}", "total_steps=480", f"hydra.sweep.dir={sweep}"])
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "with --multirun: resume= continues one run" in proc.stderr
    assert not sweep.exists()  # no new default run trained, nothing made
    assert json.loads((tiny_run / "summary.json").read_text())["env_steps"] == 240  # the run as it was


def test_a_wandb_run_writes_nothing_outside_its_folder_but_the_users_key(tmp_path: Path, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    summary = train_cli(tmp_path / "run", ["env=inverted_pendulum", *TINY, "logger=wandb"])
    assert summary["status"] == "completed"
    written = sorted(p.relative_to(home).as_posix() for p in home.rglob("*") if p.is_file())
    assert written == [".config/sacpipe/checkpoint.key"], written  # wandb's debug logs are in RUN/wandb
