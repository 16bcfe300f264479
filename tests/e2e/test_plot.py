"""python -m sacpipe.plot on real run directories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sacpipe.plot import config_facts, load_run, moving_average
from sacpipe.runs import labels

from ..conftest import run_module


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


def test_plot_bad_paths_fail_clearly(tmp_path: Path):
    proc = run_module("sacpipe.plot", [str(tmp_path / "missing")], timeout=60)
    assert proc.returncode == 2 and "no such run directory" in proc.stderr and "Traceback" not in proc.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = run_module("sacpipe.plot", [str(empty)], timeout=60)
    assert proc.returncode == 2 and "no episode metrics" in proc.stderr and "Traceback" not in proc.stderr


def test_labels_name_what_differs(tiny_run: Path):
    a, b = load_run(tiny_run), load_run(tiny_run)
    b.config = {**a.config, "alpha": {"mode": "fixed", "value": 1.0}}
    assert labels([config_facts(a.config), config_facts(b.config)], ["a", "b"], ", ") == [
        "auto α (init 1.0)",
        "fixed α = 1.0",
    ]
    assert "inverted_pendulum" in labels([config_facts(a.config)], ["a"], ", ")[0]  # one run alone: all its facts
    assert labels([config_facts(a.config)] * 2, ["a", "b"], ", ") == ["a", "b"]  # nothing tells them apart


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
