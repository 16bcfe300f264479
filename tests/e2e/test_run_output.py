"""What a run tells its user: where it writes, one line per evaluation, a closing line, in the
terminal and in the run's log file, also with ``progress=false``; the bar after a resume."""

from __future__ import annotations

import json
import logging
import re
import sys
from pathlib import Path

import pytest

from ..conftest import TINY, compose_config, run_module, train_inprocess

EVAL_LINE = re.compile(
    r"sacpipe: env step (\d+)/240: eval return (-?[\d.]+) ± [\d.]+, α [\d.e-]+, \d+ env steps/s, \d+:\d\d:\d\d left"
)


def test_a_run_says_where_it_writes_each_eval_and_how_it_ended(tmp_path: Path):
    run_dir = tmp_path / "run"
    proc = run_module("sacpipe.main", ["env=inverted_pendulum", *TINY, f"hydra.run.dir={run_dir}"])  # progress=false
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("sacpipe: ")]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert lines[0] == f"sacpipe: training inverted_pendulum_twin_q_auto_seed0 for 240 env steps in {run_dir}"
    assert (
        lines[1]
        == f"sacpipe: prefill: {summary['prefill_steps']} random env steps in {summary['prefill_episodes']} episodes"
    )
    evals = [EVAL_LINE.fullmatch(line) for line in lines[2:-1]]
    assert all(evals) and [int(m[1]) for m in evals] == [120, 240], lines
    assert float(evals[-1][2]) == round(summary["final_eval_return"], 1)
    assert re.fullmatch(
        rf"sacpipe: completed at env step 240/240: final eval return {summary['final_eval_return']:.1f}, "
        rf"best {summary['best_eval_return']:.1f}, wall 0:00:\d\d, {re.escape(str(run_dir))}",
        lines[-1],
    )
    logged = [line.partition(" - ")[2] for line in (run_dir / "main.log").read_text().splitlines()]
    assert logged == [line.removeprefix("sacpipe: ") for line in lines]  # the same lines, time-stamped


def test_the_bar_of_a_resumed_run_shows_its_last_eval(tmp_path: Path, capsys, monkeypatch):
    from tqdm import tqdm

    from sacpipe.trainer import train

    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    capsys.readouterr()
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # the bar is drawn on a terminal only
    cfg = compose_config(["env=inverted_pendulum", *TINY, "total_steps=300", "progress=true"])
    train(cfg, run_dir, resume_from=run_dir / summary["last_checkpoint"])
    first_postfix = re.search(r"eval=([^\]\s]+)\]", capsys.readouterr().err)
    assert first_postfix and first_postfix[1] == tqdm.format_num(round(summary["final_eval_return"], 1))


def test_a_run_says_what_its_prefill_takes_and_when_each_session_starts(tmp_path: Path):
    run_dir = tmp_path / "run"
    sessions = "schedule.sessions=[{episodes:2,max_episode_steps:20,reset_alpha:true},{episodes:null}]"
    overrides = ["env=inverted_pendulum", *TINY, "prefill.min_steps=150", "eval.every=60", sessions]
    proc = run_module("sacpipe.main", [*overrides, f"hydra.run.dir={run_dir}"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("sacpipe: ")]
    prefill = next(line for line in lines if line.startswith("sacpipe: prefill: "))
    steps = int(prefill.split()[2])
    assert 150 <= steps < 240 and f"the prefill took {steps / 240:.0%} of the budget (total_steps=240)" in proc.stderr
    assert f"{steps // 60} evaluations due every 60 env steps fell inside the prefill" in proc.stderr
    assert f"sacpipe: session 1/2 starts at env step {steps}: 2 episodes of 20 steps, α reset to alpha.init" in lines
    assert any(line.startswith("sacpipe: session 2/2 starts at env step ") for line in lines)
    assert "name: custom 2 x 20 α-reset, rest x env" in (run_dir / "config.yaml").read_text()


def test_a_prefill_that_takes_the_whole_budget_is_said_before_it_runs(tmp_path: Path):
    cfg_overrides = ["env=halfcheetah", *TINY, "total_steps=60"]  # a prefill of 2 x 40 = 80 steps at least
    proc = run_module("sacpipe.main", [*cfg_overrides, f"hydra.run.dir={tmp_path / 'run'}"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    warned = proc.stderr.index("the prefill (80 random env steps at least) takes the whole budget (total_steps=60)")
    assert warned < proc.stderr.index("sacpipe: prefill: 60 random env steps")


def test_evaluations_play_their_own_episode_length_whatever_training_uses(tmp_path: Path):
    from sacpipe.evaluation import evaluate_policy
    from sacpipe.runs import read_scalar
    from sacpipe.trainer import Trainer

    run_dir = tmp_path / "run"
    overrides = ["env=halfcheetah", *TINY, "env.max_episode_steps=30", "eval.max_episode_steps=80"]
    trainer = Trainer(compose_config(overrides), run_dir)
    try:
        summary = trainer.run()
        (played,) = evaluate_policy(trainer.evaluator.env, trainer.actor, 1, max_steps=10_000)
    finally:
        trainer.close()
    assert summary["status"] == "completed" and summary["eval_episode_steps"] == 80
    assert played.length == 80  # HalfCheetah never ends an episode: the eval env's own limit cut it
    _, lengths = read_scalar(run_dir, "episode/length")
    assert len(lengths) >= 5 and set(lengths) == {30.0}  # training's episodes
    proc = run_module("sacpipe.evaluate", [f"checkpoint={run_dir}", "episodes=1"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "episode of at most 80 steps" in proc.stderr and "in 80 steps" in proc.stderr, proc.stderr[-2000:]


@pytest.mark.parametrize(
    ("total", "warning"),
    [
        (80 + 2 * 20 + 1, None),  # the open last session starts
        (
            80 + 30,
            "session 1 of 2 would be cut short at env step 110, and session 2 of 2 would never start (total_steps=121 ",
        ),
        (80 + 40, "session 2 of 2 would never start (total_steps=121 runs every session"),
    ],
)
def test_a_budget_too_small_for_the_schedule_is_said_after_the_prefill(tmp_path: Path, caplog, total, warning):
    sessions = "schedule.sessions=[{episodes:2,max_episode_steps:20},{episodes:null}]"  # after TINY's 2 x 40 prefill
    with caplog.at_level(logging.INFO, logger="sacpipe"):
        train_inprocess(tmp_path / "run", ["env=halfcheetah", *TINY, sessions, f"total_steps={total}"])
    said = [r.getMessage() for r in caplog.records if r.name.startswith("sacpipe")]
    warned = [i for i, line in enumerate(said) if "too few for the schedule" in line]
    assert len(warned) == (warning is not None), said
    if warned:
        assert warning in said[warned[0]]
        assert warned[0] > next(i for i, line in enumerate(said) if line.startswith("prefill: "))


def test_a_buffer_smaller_than_the_prefill_is_said_before_it(tmp_path: Path, caplog):
    overrides = ["env=halfcheetah", *TINY, "buffer.size=64", "total_steps=100"]  # TINY's prefill: 2 x 40
    with caplog.at_level(logging.INFO, logger="sacpipe"):
        train_inprocess(tmp_path / "run", overrides)
    said = [r.getMessage() for r in caplog.records if r.name.startswith("sacpipe")]
    warned = said.index(
        "buffer.size=64 is smaller than the prefill (80 random env steps at least): its first steps are "
        "overwritten before training starts; give buffer.size=80 or more, or a smaller prefill"
    )
    assert warned < next(i for i, line in enumerate(said) if line.startswith("prefill: "))


def test_a_budget_smaller_than_a_batch_is_said_before_the_prefill(tmp_path: Path, caplog):
    overrides = ["env=halfcheetah", *TINY, "prefill.episodes=1", "prefill.steps=10", "total_steps=20"]
    with caplog.at_level(logging.INFO, logger="sacpipe"):
        summary = train_inprocess(tmp_path / "run", overrides)  # TINY's batches are of 32
    said = [r.getMessage() for r in caplog.records if r.name.startswith("sacpipe")]
    warned = said.index(
        "total_steps=20 is fewer than buffer.batch_size=32: the buffer never holds a batch, nothing will be trained"
    )
    assert warned < next(i for i, line in enumerate(said) if line.startswith("prefill: ")) and summary["updates"] == 0
