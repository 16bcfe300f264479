"""The report's statistics against rliable's definitions, on fixed numbers, and what it says about them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sacpipe.report import report
from sacpipe.rundir import CSV_DIR, SUMMARY_FILE
from sacpipe.stats import (
    RELIABLE_SEEDS,
    improvement_estimate,
    interval_estimate,
    iqm,
    performance_profile,
    probability_of_improvement,
    stratified_resamples,
)


def test_iqm_is_the_25_percent_trimmed_mean_over_all_runs_and_tasks():
    assert iqm([100.0, -100.0, 1, 2, 3, 4, 5, 6]) == 3.5  # drops -100, 1 and 6, 100
    # 4 runs × 2 tasks: the 8 scores pooled, as rliable's aggregate_iqm does (not per task)
    assert iqm([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [3.0, 13.0]]) == pytest.approx((2 + 3 + 10 + 11) / 4)
    assert iqm([1.0, 2.0, 9.0]) == 4.0  # 3 runs: a quarter of 3 rounds down to none trimmed


def test_stratified_resamples_draw_each_task_from_its_own_runs():
    scores = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    resamples = stratified_resamples(scores, 500, np.random.default_rng(0))
    assert resamples.shape == (500, 3, 2)
    assert set(np.unique(resamples[..., 0])) == {0.0, 1.0, 2.0}
    assert set(np.unique(resamples[..., 1])) == {10.0, 11.0, 12.0}


def test_a_two_seed_interval_is_only_the_two_values_range():
    point, low, high = interval_estimate([10.0, 20.0], "mean")
    assert (point, low, high) == (15.0, 10.0, 20.0)
    point, low, high = interval_estimate([10.0], "iqm")
    assert point == 10.0 and np.isnan(low) and np.isnan(high)


def test_interval_estimate_is_reproducible_and_covers_the_estimate():
    values = [1.0, 4.0, 2.0, 8.0, 5.0, 7.0]
    first = interval_estimate(values, "iqm", reps=2000)
    assert first == interval_estimate(values, "iqm", reps=2000)
    point, low, high = first
    assert point == iqm(values) == 4.5 and 1.0 <= low < point < high <= 8.0


def test_probability_of_improvement():
    assert probability_of_improvement([5.0, 6.0, 7.0], [1.0, 2.0]) == 1.0
    assert probability_of_improvement([1.0, 2.0], [5.0, 6.0, 7.0]) == 0.0
    assert probability_of_improvement([1.0, 2.0], [1.0, 2.0]) == 0.5
    assert probability_of_improvement([1.0, 3.0], [2.0]) == 0.5
    assert probability_of_improvement([2.0, 3.0], [2.0]) == 0.75  # a tie counts a half
    assert improvement_estimate([5.0, 6.0, 7.0], [1.0, 2.0], reps=1000) == (1.0, 1.0, 1.0)


def test_performance_profile_is_the_fraction_of_runs_above_tau():
    profile = performance_profile([1.0, 2.0, 3.0, 4.0], [0.0, 2.0, 3.5, 4.0])
    np.testing.assert_array_equal(profile, [1.0, 0.5, 0.25, 0.0])


def fake_sweep(root: Path, finals: dict[str, list[float]]) -> Path:
    """A sweep folder of completed runs with the given final eval returns (and an eval curve)."""
    for setting, values in finals.items():
        for seed, value in enumerate(values):
            run = root / setting / f"seed{seed}"
            (run / CSV_DIR / "scalars" / "eval").mkdir(parents=True)
            (run / CSV_DIR / "scalars" / "eval" / "return_mean.csv").write_text(f"100,{value / 2}\n200,{value}\n")
            summary = {"status": "completed", "final_eval_return": value, "best_eval_return": value, "env_steps": 200}
            (run / SUMMARY_FILE).write_text(json.dumps(summary))
    return root


def test_report_warns_when_fewer_than_five_seeds_back_an_interval(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [100.0, 120.0], "alpha=fixed": [float(v) for v in range(5)]})
    text = report(sweep).read_text()
    printed = capsys.readouterr().out
    for out in (text, printed):
        assert f"fewer than {RELIABLE_SEEDS} seeds" in out and "alpha=auto (2)" in out
        assert "alpha=fixed" not in out.split("Warning:")[1].split("\n")[0]  # 5 seeds: not warned about
    row = next(line for line in text.splitlines() if line.startswith("| alpha=auto |"))
    assert "| 110.0 [100.0, 120.0] |" in row  # the IQM of 2 seeds and its interval: their range


def test_report_of_two_settings_gives_the_probability_of_improvement(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [100.0, 110.0, 120.0], "alpha=fixed": [1.0, 2.0, 3.0]})
    text = report(sweep).read_text()
    assert "P(alpha=auto > alpha=fixed) = 1.00 [95% CI 1.00, 1.00]" in text
    assert "(3 vs 3 seeds)" in capsys.readouterr().out
    assert (sweep / "performance_profile.png").stat().st_size > 10_000
