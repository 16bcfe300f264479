"""What a user trips over: the messages and files of the small paths (a live run resumed before its
first checkpoint, a misspelled node, the closing line, the bar in a log file, the run folder's name,
the threads line, long legends)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from omegaconf import OmegaConf

from sacpipe.records import closing_line
from sacpipe.rundir import RUN_ID_FILE, RunLock

from ..conftest import TINY, run_module
from .test_sweeps import compose_hydra


def test_resume_of_a_live_run_before_its_first_checkpoint_says_it_is_in_use(tmp_path: Path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / RUN_ID_FILE).write_text(json.dumps({"run_id": "abc"}))  # what a run has written by then
    with RunLock(run_dir):
        RunLock.claim(run_dir)
        proc = run_module("sacpipe.main", [f"resume={run_dir}"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f"in use by another sacpipe process (pid {os.getpid()})" in proc.stderr, proc.stderr
    assert "no sacpipe run at" not in proc.stderr


def test_a_key_under_a_misspelled_node_names_the_node_meant():
    from sacpipe.config import Config
    from sacpipe.validation import unknown_key_error

    said = str(unknown_key_error("env.kwarg.x", 1, Config))
    assert "did you mean +env.kwargs.x? (env.kwargs takes new keys with +)" in said, said
    said = str(unknown_key_error("loss.renrm.eps", 1, Config, option="crossq"))
    assert "did you mean loss.renorm.eps?" in said, said
    said = str(unknown_key_error("loss.renorm.epss", 1, Config, option="crossq"))
    assert "did you mean loss.renorm.eps?" in said, said


def test_a_key_of_another_option_names_that_option():
    from sacpipe.config import Config
    from sacpipe.validation import unknown_key_error

    said = str(unknown_key_error("loss.renorm.eps", 1, Config, option="twin_q"))
    assert "a key of loss=crossq" in said, said
    said = str(unknown_key_error("alpha.valu", 1, Config, option="auto"))
    assert "did you mean alpha.value, a key of alpha=fixed?" in said, said


def summary(**changes) -> dict:
    base = {
        "status": "completed",
        "env_steps": 1000,
        "final_eval_return": 950.0,
        "best_eval_return": 1000.0,
        "wall_time_s": 5.0,
        "target_reached_at": None,
        "last_checkpoint_step": 1000,
    }
    return {**base, **changes}


def test_the_closing_line_names_the_target_that_ended_the_run_and_says_when_there_was_no_eval():
    line = closing_line(summary(target_reached_at=1000), 4000, Path("RUN"), target=900.0)
    assert line.startswith("completed: eval.target_return=900 reached at env step 1000/4000: final eval return 950.0")
    line = closing_line(summary(status="interrupted", final_eval_return=None, best_eval_return=None), 4000, Path("R"))
    assert "no eval yet" in line and "none" not in line
    line = closing_line(summary(status="interrupted", final_eval_return=None), 4000, Path("R"))
    assert "no final eval, best eval return 1000.0" in line


def test_a_bar_into_a_log_file_writes_no_carriage_returns(tmp_path: Path):
    run_dir = tmp_path / "run"
    proc = run_module("sacpipe.main", ["env=inverted_pendulum", *TINY, "progress=true", f"hydra.run.dir={run_dir}"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "\r" not in proc.stderr and "completed at env step 240/240" in proc.stderr


def test_a_run_folder_is_named_after_its_loss_as_the_run_is():
    cfg = compose_hydra(["env=hopper", "loss=crossq", "seed=3"])
    folder = Path(OmegaConf.to_container(cfg.hydra.run, resolve=True)["dir"]).name
    assert folder.endswith("_hopper_crossq_auto_seed3"), folder


def test_the_threads_line_is_not_printed_where_threads_are_resolved(monkeypatch, capsys):
    from sacpipe import main

    monkeypatch.setattr(main, "auto_threads", lambda: 1)
    monkeypatch.setattr(main, "usable_cores", lambda: 2)
    cfg = OmegaConf.create({"threads": None})
    line = main.resolve_threads(cfg)
    assert cfg.threads == 1 and line.startswith("sacpipe: threads=1: other work keeps 1 of 2 cores busy")
    assert capsys.readouterr().err == ""  # told once the run is accepted, by train_job


def test_a_long_legend_stays_inside_the_figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sacpipe.plot import add_legend

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for i in range(8):
        setting = "alpha=auto,buffer.batch_size=256,env=halfcheetah,optim.actor_lr=0.0003,optim.critic_lr=0.0003"
        ax.plot([0, 1], [0, i], label=f"{setting},prefill.episodes=50,prefill.steps=500,schedule=paper_auto {i}")
    legend = add_legend(ax, 7)
    fig.set_size_inches(8, 4.5 + legend.get_window_extent().height / fig.dpi)
    fig.tight_layout()
    fig.canvas.draw()
    box, frame = legend.get_window_extent(), fig.bbox
    plt.close(fig)
    assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1, (box, frame)


def test_evaluate_reads_hydras_value_flags_an_explicit_checkpoint_and_out_as_a_user_means_them():
    from sacpipe.cli import quote_path_overrides
    from sacpipe.evaluate import bare_path_as_checkpoint

    assert bare_path_as_checkpoint(["e", "--cfg", "job", "RUN"]) == ["e", "--cfg", "job", "checkpoint=RUN"]
    assert bare_path_as_checkpoint(["e", "checkpoint=RUN", "video"]) == ["e", "checkpoint=RUN", "video"]
    assert bare_path_as_checkpoint(["e", "RUN", "--out=a.json"]) == ["e", "checkpoint=RUN", "out=a.json"]
    assert quote_path_overrides(["out=sw/alpha=fixed,x=1/e.json"]) == ["out='sw/alpha=fixed,x=1/e.json'"]


def test_an_empty_out_is_refused_not_taken_as_the_current_folder(capsys):
    import pytest

    from sacpipe.evaluate import bare_path_as_checkpoint
    from sacpipe.export import main as export_main

    with pytest.raises(SystemExit) as stop:
        bare_path_as_checkpoint(["e", "RUN", "--out"])
    assert stop.value.code == 2 and "--out needs a file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        export_main(["RUN", "out="])
    assert stop.value.code == 2 and "--out needs a folder" in capsys.readouterr().err


def test_sacpipes_sweeper_is_hydras_basic_one_for_a_stopped_job():
    from sacpipe.sweep import basic_sweeper

    assert basic_sweeper("hydra_plugins.sacpipe_sweeps.sweeper.SacpipeSweeper")
    assert basic_sweeper("hydra._internal.core_plugins.basic_sweeper.BasicSweeper")
    assert not basic_sweeper("hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper")
