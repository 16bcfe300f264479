"""Learning: the study's validation (sec. 4.1) in CI: value-network SAC with α = 1 balances
pybullet's inverted pendulum."""

from __future__ import annotations

from pathlib import Path

import pytest

from ..conftest import read_scalar, train_cli

SOLVED = 950.0  # deterministic eval mean; the maximum is 1000 (1 per step, 1000 steps)
BUDGET = 34_000  # env steps, prefill included; measured, see below


@pytest.mark.learning
def test_value_sac_with_alpha_1_solves_the_bullet_pendulum(tmp_path: Path):
    # The study's setting through the CLI: env=inverted_pendulum_bullet loss=value_sac alpha=fixed
    # alpha.value=1 (the experiment=inverted_pendulum_bullet preset: lr 1e-3, eval every 2k steps).
    # Measured here with these settings (seed 0, 1 thread), numpy and Python's RNGs seeded too
    # since the resume work: deterministic eval 342 at 20k, 247 at 22k, first 1000 at 24k, where
    # eval.target_return ends the run (368 s in the suite). The current code: 413 at 20k, first
    # 1000 at 22k (suite times: docs/GUIDE.md). Before numpy was seeded,
    # the same preset first reached 1000 at 30k (and again at every eval 34k-40k): BUDGET = 34k
    # keeps that margin.
    run_dir = tmp_path / "run"
    overrides = [
        "experiment=inverted_pendulum_bullet",
        "env=inverted_pendulum_bullet",
        "loss=value_sac",
        "alpha=fixed",
        "alpha.value=1",
        f"total_steps={BUDGET}",
        f"eval.target_return={SOLVED}",  # stop at the first eval that solves it
        "threads=1",
        "progress=false",
    ]
    summary = train_cli(run_dir, overrides, timeout=1500)
    evals = read_scalar(run_dir, "eval/return_mean")
    solved_at = next((step for step, ret in evals if ret >= SOLVED), None)
    print(f"\nInvertedPendulumBullet: evals {evals}\nsolved at {solved_at} env steps, summary {summary}")
    assert solved_at is not None, evals  # return 1000 (mean >= 950) reached within the budget
    assert summary["env_steps"] == solved_at <= BUDGET and summary["status"] == "completed"
