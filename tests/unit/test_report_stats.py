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

from ..fake_runs import completed, config, write_run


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


@pytest.fixture
def drawn(monkeypatch):
    """What each figure of the report shows: its lines' points, x label, title and x range."""
    import sacpipe.report

    figures = {}

    def record(fig, ax, path, xlabel, ylabel, title, legend_size=9):
        lines = [(list(line.get_xdata()), list(line.get_ydata())) for line in ax.lines]
        figures[path.stem] = {"lines": lines, "xlabel": xlabel, "title": title}
        finish(fig, ax, path, xlabel, ylabel, title, legend_size)

    finish = sacpipe.report.finish_figure
    monkeypatch.setattr(sacpipe.report, "finish_figure", record)
    return figures


def length_sweep(root: Path, seeds: int = 2) -> Path:
    """Two settings of 2000 env steps: 100-step and 1000-step episodes."""
    for length in (100, 1000):
        for seed in range(seeds):
            write_run(
                root / f"env.max_episode_steps={length}" / f"seed{seed}",
                config(env__max_episode_steps=length, seed=seed),
                episode_length=length,
                episodes=2000 // length,
                evals=[(1000, 10.0 + seed), (2000, 20.0 + seed + length / 100)],
                summary=completed(20.0 + seed + length / 100),
            )
    return root


def test_reward_per_step_is_drawn_against_env_steps(tmp_path: Path, drawn):
    report(length_sweep(tmp_path / "sweep"))
    figure = drawn["reward_per_step"]
    assert figure["xlabel"].startswith("env steps")
    (short_x, _), (long_x, _) = figure["lines"]
    assert long_x == [1000, 2000] and short_x[0] == 100 and short_x[-1] == 2000  # one axis, not 2 points beside 20
    report(tmp_path / "sweep", by_steps=False)
    assert drawn["reward_per_step"]["lines"][1][0] == [1, 2] and drawn["reward_per_step"]["xlabel"] == "episode"


def test_the_performance_profile_shows_the_lowest_setting_above_every_tau_at_first(tmp_path: Path, drawn):
    report(length_sweep(tmp_path / "sweep"))
    lowest = min(s["final_eval_return"] for s in map(json.loads, map(Path.read_text, tmp_path.rglob(SUMMARY_FILE))))
    for taus, fractions in drawn["performance_profile"]["lines"]:
        assert taus[0] < lowest and fractions[0] == 1.0  # every seed of every setting is above the first τ


def test_one_seed_titles_promise_no_interval(tmp_path: Path, drawn):
    report(length_sweep(tmp_path / "sweep", seeds=1))
    for name in ("eval_return", "performance_profile"):
        assert "95%" not in drawn[name]["title"] and "one seed" in drawn[name]["title"], drawn[name]["title"]
    report(length_sweep(tmp_path / "two", seeds=2))
    assert "95%" in drawn["eval_return"]["title"] and "one seed" not in drawn["eval_return"]["title"]


def test_a_nan_final_return_is_missing_not_a_score(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [100.0, 110.0, float("nan")], "alpha=fixed": [1.0, 2.0]})
    text = report(sweep).read_text()
    err = capsys.readouterr().err
    for out in (text, err):
        assert "alpha=auto/seed2: final eval return is NaN; best eval return is NaN" in out, out
    assert "P(alpha=auto > alpha=fixed) = 1.00 [95% CI 1.00, 1.00]" in text and "(2 vs 2 seeds)" in text
    row = next(line for line in text.splitlines() if line.startswith("| alpha=auto |"))
    assert "| 105.0 [100.0, 110.0] |" in row


def test_settings_of_different_envs_are_not_compared(tmp_path: Path, capsys):
    sweep = tmp_path / "sweep"
    for env_id, value in (("HalfCheetah-v5", 3000.0), ("Hopper-v5", 1000.0)):
        for seed in range(2):
            write_run(sweep / f"env={env_id}" / f"seed{seed}", summary=completed(value + seed, env_id))
    text = report(sweep).read_text()
    err = capsys.readouterr().err
    assert "P(" not in text
    for out in (text, err):
        assert "env=HalfCheetah-v5 runs on HalfCheetah-v5, env=Hopper-v5 on Hopper-v5" in out, out
        assert "not comparable" in out


def test_settings_evaluated_on_episodes_of_different_lengths_are_not_compared(tmp_path: Path, capsys):
    text = report(length_sweep(tmp_path / "sweep")).read_text()  # their configs say 100 and 1000 steps
    err = capsys.readouterr().err
    assert "P(" not in text
    listed = (
        "do not all evaluate on episodes of one length (env.max_episode_steps=100 evaluates on 100-step episodes, "
        "env.max_episode_steps=1000 on 1000-step episodes)"
    )
    for out in (text, err):
        assert listed in out and "not comparable" in out, out
    for summary in (tmp_path / "sweep").rglob(SUMMARY_FILE):  # both evaluated on 1000 steps (eval.max_episode_steps)
        summary.write_text(json.dumps(json.loads(summary.read_text()) | {"eval_episode_steps": 1000}))
    text = report(tmp_path / "sweep").read_text()
    assert "one length" not in text and "P(env.max_episode_steps=100 > env.max_episode_steps=1000)" in text


def test_a_run_on_the_envs_own_length_is_told_apart_from_a_shorter_one(tmp_path: Path):
    sweep = tmp_path / "sweep"  # runs whose summaries predate eval_episode_steps: their configs say
    for length in (None, 100):
        for seed in range(2):
            run = sweep / f"env.max_episode_steps={length}" / f"seed{seed}"
            write_run(run, config(env__max_episode_steps=length, seed=seed), summary=completed(10.0 + seed))
    text = report(sweep).read_text()
    listed = (
        "env.max_episode_steps=100 evaluates on 100-step episodes, env.max_episode_steps=None on 1000-step episodes"
    )
    assert listed in text and "P(" not in text, text


def _row(text: str, head: str, first: str) -> dict[str, str]:
    """The table row of ``text`` starting ``| first |``, under the table whose header starts ``| head |``, by column."""
    lines = text.splitlines()
    top = next(i for i, line in enumerate(lines) if line.startswith(f"| {head} |"))
    header = [cell.strip() for cell in lines[top].strip("|").split("|")]
    row = next(line for line in lines[top + 2 :] if line.startswith(f"| {first} |"))
    return dict(zip(header, (cell.strip() for cell in row.strip("|").split("|")), strict=True))


def test_checkpoints_give_the_iqm_with_its_interval_and_each_seeds_value(tmp_path: Path, capsys):
    finals = [100.0, 200.0, 300.0, 400.0, 1000.0]
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": finals})
    text = report(sweep, [100, 150]).read_text()
    row = _row(text, "setting", "alpha=auto")
    for step, cell in ((100, "eval @ 100: IQM [95% CI]"), (150, "eval @ 150: IQM [95% CI]")):
        value, low, high = interval_estimate([v / 2 for v in finals], "iqm")  # both read the eval at 100
        assert row[cell] == f"{value:.1f} [{low:.1f}, {high:.1f}]", (step, row)
    assert row["eval @ 100: IQM [95% CI]"].startswith("150.0 ")  # the middle three's mean, not the mean (200)
    for seed, value in enumerate(finals):
        own = _row(text.split("## Each seed")[1], "setting", f"alpha=auto | seed{seed}")
        assert (own["eval @ 100"], own["eval @ 150"], own["final eval"]) == (f"{value / 2:.1f}",) * 2 + (
            f"{value:.1f}",
        )


def test_a_checkpoint_some_seeds_missed_names_how_many_and_a_nan_eval_is_missing(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [10.0, 20.0, 30.0, 40.0, 50.0]})
    (sweep / "alpha=auto" / "seed0" / CSV_DIR / "scalars" / "eval" / "return_mean.csv").write_text("100,5.0\n200,nan\n")
    text = report(sweep, [200]).read_text()
    assert _row(text, "setting", "alpha=auto")["eval @ 200: IQM [95% CI]"].endswith("(n=4)")  # seed 0's is NaN
    assert _row(text.split("## Each seed")[1], "setting", "alpha=auto | seed0")["eval @ 200"] == "–"  # not its 5.0
    assert "fewer than 5 seeds behind the 95% CIs of alpha=auto (4)" in text  # 4 behind that interval


def test_a_checkpoint_no_run_reached_is_said(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [1.0, 2.0]})
    text = report(sweep, [50, 200, 5000]).read_text()
    err = capsys.readouterr().err
    for note in (
        "no run got to env step 5,000: the furthest eval is at 200.",
        "no eval at or before env step 50: the first is at 100.",
    ):
        assert note in text and note in err
    assert "env step 200" not in err  # reached: in no note


def test_seeds_that_ended_at_different_env_steps_are_noted_and_each_seeds_steps_shown(tmp_path: Path, capsys):
    sweep = tmp_path / "sweep"
    for seed, end in ((0, 2000), (1, 2000), (2, 3000)):  # seed 2's job was resumed past the others
        evals = [(s, float(s)) for s in range(1000, end + 1, 1000)]
        write_run(sweep / "alpha=auto" / f"seed{seed}", config(), evals=evals, summary=completed(end, env_steps=end))
    text = report(sweep).read_text()
    note = "alpha=auto's seeds ended at different env steps (2,000, 3,000): its final eval returns pool unlike budgets"
    assert note in text and note in capsys.readouterr().err
    row = next(line for line in text.splitlines() if "| seed2 |" in line)
    assert "| 3,000 |" in row  # the seed's env steps, in the "Each seed" table


def test_a_run_without_eval_records_is_named_not_dropped_silently(tmp_path: Path, capsys):
    sweep = tmp_path / "sweep"
    for seed in range(2):
        evals = [(1000, 5.0), (2000, 6.0)] if seed == 0 else None  # seed 1: metrics/ eval CSV gone
        write_run(sweep / "alpha=auto" / f"seed{seed}", config(), evals=evals, summary=completed(6.0, env_steps=2000))
    text = report(sweep).read_text()
    said = "seed1: no eval records (its metrics/ is missing or its eval CSV empty), though it ran 2,000 env steps"
    assert said in text and said in capsys.readouterr().err


def test_one_seed_per_setting_gives_no_interval_and_the_warning(tmp_path: Path, capsys):
    sweep = fake_sweep(tmp_path / "sweep", {"alpha=auto": [100.0], "alpha=fixed": [1.0]})
    text = report(sweep).read_text()
    assert "P(alpha=auto > alpha=fixed) = 1.00 (no interval: 1 seed)" in text and "(1 vs 1 seeds)" in text
    assert "95% CI 1.00, 1.00" not in text
    warning = next(line for line in text.splitlines() if line.startswith("Warning:"))
    assert "alpha=auto (1)" in warning and "alpha=fixed (1)" in warning and "no interval at all" in warning


def test_the_default_columns_are_at_steps_the_runs_were_evaluated_at(tmp_path: Path, capsys):
    # evals every 500 to 1,500: a quarter and a half of the furthest (375, 750) have none of their own
    root = tmp_path / "sweep"
    for seed in range(2):
        run = root / "alpha=auto" / f"seed{seed}"
        (run / CSV_DIR / "scalars" / "eval").mkdir(parents=True)
        rows = "".join(f"{step},{step / 10 + seed}\n" for step in (500, 1000, 1500))
        (run / CSV_DIR / "scalars" / "eval" / "return_mean.csv").write_text(rows)
        summary = {
            "status": "completed",
            "final_eval_return": 150.0 + seed,
            "best_eval_return": 150.0,
            "env_steps": 1500,
        }
        (run / SUMMARY_FILE).write_text(json.dumps(summary))
    text = report(root).read_text()
    header = next(line for line in text.splitlines() if line.startswith("| setting |"))
    assert "eval @ 500: IQM" in header and "eval @ 1,500: IQM" in header
    assert "eval @ 375" not in header and "eval @ 750" not in header
    assert "no eval at or before" not in text + capsys.readouterr().err  # no step the user never asked for
