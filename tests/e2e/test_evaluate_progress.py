"""python -m sacpipe.evaluate speaks while it works (a line per episode, the video's path before
it is filmed) and a Ctrl-C while filming leaves no video that passes for a whole one. In-process
(``evaluate`` is what ``python -m sacpipe.evaluate`` runs on the config it composes), on the shared
tiny run."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from sacpipe.evaluate import evaluate

from ..conftest import CONF_DIR

SMALL_VIDEO = ["video=true", "video_steps=3", "video_width=64", "video_height=48"]


def evaluate_cli(overrides: list[str]) -> None:
    """``python -m sacpipe.evaluate OVERRIDES`` (less Hydra's parsing of the command line)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="evaluate", overrides=overrides)
    evaluate(cfg)


def test_each_episode_and_the_video_path_are_said_as_they_come(tiny_run: Path, tmp_path: Path, capsys):
    video = tmp_path / "episode.mp4"
    evaluate_cli([f"checkpoint={tiny_run}", "episodes=2", *SMALL_VIDEO, f"video_path={video}"])
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert re.fullmatch(r"sacpipe: evaluating .*checkpoint-0+240 on InvertedPendulum-v5: 2 deterministic .*", lines[0])
    for number, line in enumerate(lines[1:3], 1):
        assert re.fullmatch(rf"sacpipe: episode {number}/2: return -?\d+\.\d\d in \d+ steps \(\d+\.\d s\)", line)
    assert lines[3] == f"sacpipe: video: filming one episode (at most 3 steps) into {video}"
    assert "2 episodes | return" in out and f"video: {video}" in out and video.stat().st_size > 500


def test_a_ctrl_c_while_the_video_is_written_leaves_no_video(tiny_run: Path, tmp_path: Path, capsys, monkeypatch):
    import imageio.v2 as imageio

    def killed_while_writing(path, frames, **kwargs):
        Path(path).write_bytes(b"\0" * 100)  # the container's start, no frames
        raise KeyboardInterrupt

    monkeypatch.setattr(imageio, "mimsave", killed_while_writing)
    video = tmp_path / "videos" / "episode.mp4"
    for before in (None, b"an older video"):
        if before is not None:
            video.write_bytes(before)
        with pytest.raises(SystemExit) as exit_:
            evaluate_cli([f"checkpoint={tiny_run}", "episodes=1", *SMALL_VIDEO, f"video_path={video}"])
        err = capsys.readouterr().err
        assert exit_.value.code == 130
        assert (
            err.splitlines()[-1]
            == f"sacpipe: interrupted while filming: no video written (nothing at {video} was changed)"
        )
        assert [p.name for p in video.parent.iterdir()] == ([] if before is None else [video.name])
        assert before is None or video.read_bytes() == before


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        (["video_path={tmp}/v.mp4"], "video_path={tmp}/v.mp4 films nothing without video=true"),  # was ignored
        ([*SMALL_VIDEO, "video_camera=nosuch"], "video_camera=nosuch: InvertedPendulum-v5 has no such camera"),
        (["video=true", "video_width=100000"], "video: InvertedPendulum-v5 could not be rendered"),  # after them
    ],
    ids=["video_path alone", "no such camera", "a frame too large"],
)
def test_a_video_that_cannot_be_made_is_refused_before_the_episodes(tiny_run: Path, tmp_path, capsys, overrides, says):
    with pytest.raises(SystemExit) as exit_:
        evaluate_cli([f"checkpoint={tiny_run}", "episodes=2", *(o.format(tmp=tmp_path) for o in overrides)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and says.format(tmp=tmp_path) in err.splitlines()[-1], err
    assert "episode 1/2" not in err and not list(tmp_path.iterdir())


def test_a_checkpoint_that_is_gone_is_called_missing_not_damaged(tiny_run: Path, tmp_path: Path):
    # A live run rotates its checkpoints away (checkpoint.keep_last): the one named is not there.
    from ..conftest import run_module

    gone = tiny_run / "checkpoints" / "checkpoint-000000000060"
    proc = run_module("sacpipe.evaluate", [f"checkpoint={gone}", "episodes=1"], timeout=120)
    assert proc.returncode == 2 and "damaged" not in proc.stderr, proc.stderr[-2000:]
    assert (
        f"no checkpoint at {gone}: {gone.parent} holds checkpoint-000000000120, checkpoint-000000000240" in proc.stderr
    )
    never = tmp_path / "nowhere" / "checkpoints" / "checkpoint-000000000100"
    proc = run_module("sacpipe.evaluate", [f"checkpoint={never}"], timeout=120)
    assert proc.returncode == 2 and "damaged" not in proc.stderr and f"no checkpoint at {never}" in proc.stderr


def test_evaluate_writes_what_it_measured_as_json(tiny_run: Path, tmp_path: Path, capsys):
    import json
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)  # its evaluations/ folder is written here, not in the shared run
    evaluate_cli([f"checkpoint={run}", "episodes=3", "seed=7"])
    out = capsys.readouterr().out
    path = run / "evaluations" / "checkpoint-000000000240.json"
    assert f"results: {path}" in out
    results = json.loads(path.read_text())
    assert results["env_step"] == 240 and results["episodes"] == 3 and results["seed"] == 7
    assert len(results["returns"]) == len(results["lengths"]) == 3 and all(n >= 1 for n in results["lengths"])
    assert results["return_mean"] == pytest.approx(sum(results["returns"]) / 3)
    assert f"return {results['return_mean']:.2f} ± {results['return_std']:.2f}" in out  # what stdout said
    assert results["max_episode_steps"] == 1000 and results["env_id"] == "InvertedPendulum-v5"
    target = tmp_path / "elsewhere" / "eval.json"
    evaluate_cli([f"checkpoint={run}", "episodes=1", "seed=7", f"out={target}"])
    assert "| 1 episode |" in capsys.readouterr().out  # not "1 episodes"
    assert json.loads(target.read_text())["returns"][0] == results["returns"][0]  # the same first episode


def test_evaluate_refuses_an_out_that_is_no_json_file_before_the_episodes(tiny_run: Path, tmp_path: Path, capsys):
    with pytest.raises(SystemExit) as stop:
        evaluate_cli([f"checkpoint={tiny_run}", f"out={tmp_path}"])
    assert stop.value.code == 2 and "name a .json file" in capsys.readouterr().err


def test_evaluate_takes_a_bare_run_path_and_out_as_plot_report_and_export_do(tiny_run: Path, tmp_path: Path):
    from ..conftest import run_module

    proc = run_module("sacpipe.evaluate", [str(tiny_run), "episodes=1", "--out", str(tmp_path / "e.json")])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| 1 episode |" in proc.stdout and (tmp_path / "e.json").is_file()
