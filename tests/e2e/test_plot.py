"""python -m sacpipe.plot on real run directories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sacpipe.plot
from sacpipe.plot import load_run, moving_average, plot_runs
from sacpipe.plot import main as plot_main

from ..conftest import run_module
from ..fake_runs import config, write_run


def test_plot_writes_nonempty_figures(tiny_run: Path, tmp_path: Path):
    out = tmp_path / "figs"
    proc = run_module("sacpipe.plot", [str(tiny_run), "--out", str(out), "--window", "5"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import matplotlib.image as mpimg

    for name in ("return", "reward_per_step", "alpha", "eval_return"):
        png = out / f"{name}.png"
        assert str(png) in proc.stdout
        image = mpimg.imread(png)
        assert image.shape[0] >= 300 and image.shape[1] >= 600
        assert image[..., :3].std() > 0.02  # not a blank canvas: curves, axes and text were drawn


def test_plot_default_out_is_the_run_dir(tiny_run: Path):
    proc = run_module("sacpipe.plot", [str(tiny_run)], timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tiny_run / "figures" / "return.png").stat().st_size > 5000


def test_labels_name_what_differs(tiny_run: Path):
    from sacpipe.plot import run_labels

    a, b = load_run(tiny_run), load_run(tiny_run)
    b.config = {**a.config, "alpha": {"mode": "fixed", "value": 1.0}}
    assert run_labels([a, b]) == ["auto α (init 1)", "fixed α = 1"]
    assert "inverted_pendulum" in run_labels([a])[0]  # one run alone: all its facts
    assert run_labels([a, load_run(tiny_run)]) == [tiny_run.name] * 2  # nothing tells them apart


@pytest.fixture
def drawn(monkeypatch):
    """What each figure ``plot_runs`` draws shows: its legend's labels and the x of its dashed lines."""
    figures = {}

    def record(fig, ax, path, xlabel, ylabel, title, legend_size=9):
        dashed = [line.get_xdata()[0] for line in ax.lines if line.get_linestyle() == "--"]
        figures[path.stem] = {"labels": ax.get_legend_handles_labels()[1], "dashed": dashed, "title": title}
        finish(fig, ax, path, xlabel, ylabel, title, legend_size)

    finish = sacpipe.plot.finish_figure
    monkeypatch.setattr(sacpipe.plot, "finish_figure", record)
    return figures


def test_runs_of_a_sweep_over_a_plain_key_are_labelled_by_its_values(tmp_path: Path, drawn):
    # As a sweep writes them: the logger's group and total_steps differ too, but name no setting.
    short = write_run(tmp_path / "a", config(env__max_episode_steps=100, logger__group="s/a"), 100)
    long = write_run(tmp_path / "b", config(env__max_episode_steps=1000, logger__group="s/b", total_steps=9), 1000)
    plot_runs([short, long], tmp_path / "figures")
    assert drawn["return"]["labels"] == ["env.max_episode_steps=100", "env.max_episode_steps=1000"]
    assert drawn["eval_return"]["labels"] == []  # (these runs have no evals)


def test_common_keys_keep_their_wording_and_what_else_differs_is_named(tmp_path: Path, drawn):
    runs = [
        write_run(tmp_path / "fixed", config()),
        write_run(tmp_path / "auto_fast", config(alpha={"mode": "auto", "init": 0.1, "lr": 0.001})),
        write_run(tmp_path / "auto_slow", config(alpha={"mode": "auto", "init": 0.1, "lr": 0.0003}, seed=1)),
    ]
    plot_runs(runs, tmp_path / "figures")
    # alpha.lr tells the two auto runs apart; the fixed run, which has none, is told by its wording
    assert drawn["alpha"]["labels"] == [
        "fixed α = 1, seed 0",
        "auto α (init 0.1), alpha.lr=0.001, seed 0",
        "auto α (init 0.1), alpha.lr=0.0003, seed 1",
    ]


def test_session_lines_are_where_the_session_starts(tmp_path: Path, drawn):
    run = write_run(tmp_path / "run", config(), 100, episodes=5, sessions=[0, 0, 0, 1, 1])
    plot_runs([run], tmp_path / "steps", by_steps=True)
    assert drawn["return"]["dashed"] == [300]  # the end of the third episode, where the fourth starts
    plot_runs([run], tmp_path / "episodes")
    assert drawn["return"]["dashed"] == [4]  # the fourth episode


def test_a_sweep_folder_is_pointed_to_the_report(tmp_path: Path, capsys):
    sweep = tmp_path / "sweep"
    write_run(sweep / "alpha=auto" / "seed0", config(), summary={"status": "completed"})
    with pytest.raises(SystemExit) as exit_:
        plot_main([str(sweep)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert "is a sweep folder (1 run below it)" in err and f"python -m sacpipe.report {sweep}" in err
    assert f"python -m sacpipe.plot {sweep / 'alpha=auto' / 'seed0'}" in err
    assert "logger=none" not in err


def test_moving_average_is_trailing_mean():
    np.testing.assert_allclose(moving_average(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])


def test_episode_steps_are_the_env_steps_the_episodes_ended_at(tiny_run: Path, tmp_path: Path):
    run = load_run(tiny_run)
    lengths = run.episode["length"]
    assert len(run.episode_steps) == len(lengths) > 1
    # Consecutive episodes end one episode length apart: the x-axis of --x steps.
    np.testing.assert_array_equal(np.diff(run.episode_steps), lengths[1:])
    proc = run_module("sacpipe.plot", [str(tiny_run), "--out", str(tmp_path), "--x", "steps"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "reward_per_step.png").stat().st_size > 5000
