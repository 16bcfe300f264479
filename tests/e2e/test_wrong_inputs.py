"""Wrong input to sacpipe.report, sacpipe.plot and sacpipe.evaluate: each ends in one line on
stderr that names what is wrong and what to do, exit status 2, never a traceback.

In-process (each module's ``main(argv)``, and for evaluate what it runs on its composed config),
on run folders written by hand; one evaluate through the CLI.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from sacpipe.plot import main as plot_main
from sacpipe.report import main as report_main
from sacpipe.rundir import SUMMARY_FILE

from ..conftest import CONF_DIR, run_module
from ..fake_runs import completed, config, write_run

ROOT_READS_ALL = pytest.mark.skipif(os.geteuid() == 0, reason="root reads a chmod 000 file")


@pytest.fixture
def places(tmp_path: Path) -> dict[str, Path]:
    """A run, a sweep of it, an empty folder, a file and a path that does not exist."""
    run = write_run(tmp_path / "run", config(), evals=[(1000, 5.0)], summary=completed(5.0))
    sweep = tmp_path / "sweep"
    write_run(sweep / "alpha=fixed" / "seed0", config(), evals=[(1000, 5.0)], summary=completed(5.0))
    (tmp_path / "empty").mkdir()
    (tmp_path / "a_file").write_text("x")
    return {
        "run": run,
        "sweep": sweep,
        "empty": tmp_path / "empty",
        "file": tmp_path / "a_file",
        "missing": tmp_path / "x",
    }


def one_line_refusal(main, argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


# (arguments, with {run}, {sweep}, ... for the places above; what the line says)
REPORT_CASES = {
    "missing": (["{missing}"], "is not a directory (it does not exist): give a sweep's folder"),
    "a file": (["{file}"], "is not a directory (a file): give a sweep's folder"),
    "no runs": (["{empty}"], "no runs below"),
    "--at word": (["{run}", "--at", "abc"], "--at='abc': give comma-separated env steps (integers >= 1)"),
    "--at negative": (["{run}", "--at=-5"], "--at='-5': give comma-separated env steps (integers >= 1)"),
    "--at zero": (["{run}", "--at", "100,0"], "--at='100,0': give"),
    "--at overflow": (["{run}", "--at", "1e400"], "--at='1e400': give"),
    "--at fraction": (["{run}", "--at", "100,1.5"], "--at='100,1.5': give"),  # was env step 1
    "--window word": (["{run}", "--window", "abc"], "argument --window: invalid int value: 'abc' ("),
    "--window zero": (["{run}", "--window", "0"], "--window=0: give an integer >= 1"),
    "--x": (["{run}", "--x", "sideways"], "argument --x: invalid choice: 'sideways'"),
    "unknown flag": (["{run}", "--foo"], "unrecognized arguments: --foo (python -m sacpipe.report --help lists"),
    "no folder": ([], "the following arguments are required: sweep_dir ("),
}
PLOT_CASES = {
    "missing": (["{missing}"], "no such run directory: give a run's folder"),
    "a file": (["{file}"], "a file, not a run directory: give a run's folder"),
    "no run": (["{empty}"], "no run here (no config.yaml or summary.json)"),
    "--window word": (["{run}", "--window", "1.5"], "argument --window: invalid int value: '1.5' ("),
    "--window zero": (["{run}", "--window", "0"], "--window=0 is not allowed: an integer >= 1"),
    "--x": (["{run}", "--x", "sideways"], "argument --x: invalid choice: 'sideways'"),
    "unknown flag": (["{run}", "--foo"], "unrecognized arguments: --foo (python -m sacpipe.plot --help lists"),
    "no folder": ([], "the following arguments are required: run_dirs ("),
}


@pytest.mark.parametrize("case", list(REPORT_CASES))
def test_report_refuses(case, places, capsys):
    args, says = REPORT_CASES[case]
    assert says in one_line_refusal(report_main, [a.format(**places) for a in args], capsys)


@pytest.mark.parametrize("case", list(PLOT_CASES))
def test_plot_refuses(case, places, capsys):
    args, says = PLOT_CASES[case]
    assert says in one_line_refusal(plot_main, [a.format(**places) for a in args], capsys)


def test_report_at_the_same_step_twice_gives_one_column(places, capsys):
    report_main([str(places["run"]), "--at", "1e2,100", "--out", str(places["empty"])])
    header = (places["empty"] / "report.md").read_text().splitlines()
    assert sum(line.count("eval @ 100:") for line in header) == 1, header


def test_report_names_a_summary_edited_to_hold_a_word_for_a_number(places, capsys):
    summary = places["run"] / SUMMARY_FILE
    summary.write_text(summary.read_text().replace('"final_eval_return": 5.0', '"final_eval_return": "abc"'))
    err = one_line_refusal(report_main, [str(places["run"]), "--out", str(places["empty"])], capsys)
    assert "summary.json is damaged (final_eval_return is 'abc', not a number)" in err


@ROOT_READS_ALL
@pytest.mark.parametrize(
    ("main", "name"),
    [(report_main, SUMMARY_FILE), (report_main, "metrics/scalars/eval/return_mean.csv"), (plot_main, "config.yaml")],
    ids=["report-summary", "report-csv", "plot-config"],
)
def test_an_unreadable_file_is_named_as_unreadable(main, name, places, capsys):
    (places["run"] / name).chmod(0)
    err = one_line_refusal(main, [str(places["run"]), "--out", str(places["empty"])], capsys)
    assert f"{places['run'] / name}: cannot read it (Permission denied): give this user read access" in err


def test_a_run_that_logged_nothing_is_said_and_plotted_empty(places, tmp_path: Path, capsys):
    logged_none = tmp_path / "logger_none"
    logged_none.mkdir()
    (logged_none / "config.yaml").write_text("seed: 0\n")
    assert "was it run with logger=none? The figures need the CSV record" in one_line_refusal(
        plot_main, [str(logged_none)], capsys
    )
    for csv in (places["run"] / "metrics").rglob("*.csv"):
        csv.write_text("")  # a run that has not ended an episode
    plot_main([str(places["run"]), "--out", str(tmp_path / "figures")])
    assert (
        capsys.readouterr().err.strip() == f"sacpipe: {places['run']}: no episode has ended yet: its curves are empty"
    )


def test_a_run_before_its_first_episode_is_plotted_empty_not_refused(places, tmp_path: Path, capsys):
    """A long-episode run early on has eval and train rows but no episode CSV at all yet."""
    shutil.rmtree(places["run"] / "metrics" / "scalars" / "episode")
    plot_main([str(places["run"]), "--out", str(tmp_path / "figures")])
    err = capsys.readouterr().err
    assert err.strip() == f"sacpipe: {places['run']}: no episode has ended yet: its curves are empty", err
    assert (tmp_path / "figures" / "eval_return.png").is_file()


def evaluate_with(overrides: list[str]) -> None:
    """What ``python -m sacpipe.evaluate OVERRIDES`` runs, on the config it composes."""
    from hydra import compose, initialize_config_dir

    from sacpipe.evaluate import evaluate

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        evaluate(compose(config_name="evaluate", overrides=overrides))


EVALUATE_CASES = {
    "checkpoint empty": (["checkpoint="], "checkpoint= is missing: name the run to evaluate"),
    "checkpoint missing": (["checkpoint={missing}"], "no checkpoint at"),
    "checkpoint a file": (["checkpoint={file}"], "no checkpoint at"),
    "checkpoint no run": (["checkpoint={empty}"], "no checkpoint at"),
    "checkpoint a run without one": (["checkpoint={run}"], "no checkpoint at"),
    "video_path a folder": (["checkpoint={run}", "video=true", "video_path={empty}"], "name an .mp4 or .gif file"),
    "video_path no suffix": (["checkpoint={run}", "video=true", "video_path={missing}"], "name an .mp4 or .gif"),
}


@pytest.mark.parametrize("case", list(EVALUATE_CASES))
def test_evaluate_refuses(case, places, capsys):
    overrides, says = EVALUATE_CASES[case]
    assert says in one_line_refusal(evaluate_with, [o.format(**places) for o in overrides], capsys)


def test_evaluate_refuses_an_unknown_flag(capsys):
    from sacpipe.evaluate import cli

    err = one_line_refusal(cli, ["sacpipe.evaluate", "checkpoint=RUN", "--episodes", "3"], capsys)
    assert "unknown option --episodes: sacpipe.evaluate takes key=value settings" in err


def test_evaluate_without_a_checkpoint_names_it_and_an_example():
    proc = run_module("sacpipe.evaluate", [], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "MissingMandatoryValue" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "sacpipe: checkpoint= is missing: name the run to evaluate (its folder, its checkpoints/ folder or one "
        "checkpoint), e.g. python -m sacpipe.evaluate checkpoint=outputs/runs/DATE/RUN episodes=10"
    ]
