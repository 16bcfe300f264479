"""Learning: SAC actually solves a small task, through the CLI, in CI."""

from __future__ import annotations

from pathlib import Path

import pytest

from ..conftest import read_scalar, train_cli

SOLVED = 950.0  # deterministic eval mean; the maximum is 1000 (1 per step, 1000 steps)


@pytest.mark.learning
def test_twin_q_solves_inverted_pendulum(tmp_path: Path):
    # Budget: experiment=inverted_pendulum, 15k env steps (prefill included), seed 0: an evaluation
    # of 5 deterministic episodes must average >= 950 by then. Measured here: seeds 0/1/2 first
    # reached 1000 at 10k/9k/14k steps with an earlier version (seed 0 now: 9k; suite times:
    # docs/GUIDE.md); seed 1 then dipped to 921 at 15k (SAC on this task is not monotone), which is
    # why the test asks for "solved within", not "solved at the end".
    run_dir = tmp_path / "run"
    # eval.target_return ends the run at the first eval that solves it (the rest of the budget
    # would only cost CI time).
    summary = train_cli(
        run_dir, ["experiment=inverted_pendulum", "progress=false", f"eval.target_return={SOLVED}"], timeout=1200
    )
    evals = read_scalar(run_dir, "eval/return_mean")
    solved_at = next((step for step, ret in evals if ret >= SOLVED), None)
    print(f"\nInvertedPendulum-v5: evals {evals}\nsolved at {solved_at} env steps, summary {summary}")
    assert solved_at is not None, evals  # solved within the budget
    assert summary["env_steps"] == solved_at <= 15_000 and summary["target_reached_at"] == solved_at
    assert summary["status"] == "completed" and summary["best_eval_return"] >= SOLVED
