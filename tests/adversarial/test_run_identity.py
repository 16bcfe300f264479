"""A run's identity: every run has an id (RUN/run.json, its checkpoints' run state, summary.json), and a
checkpoint of another run, copied into a run's checkpoints/, is never loaded by a resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from sacpipe.checkpoint import checkpoint_run_id, checkpoints_in
from sacpipe.resume import ResumeError
from sacpipe.rundir import read_run_id

from ..conftest import TINY, read_scalar, train_inprocess
from ..e2e.test_resume import resume_here

PENDULUM = ["env=inverted_pendulum", *TINY]


@pytest.fixture
def two_runs(tmp_path: Path) -> tuple[Path, Path]:
    """Run A (seed 0) to 240 env steps, run B (seed 1) stopped at 120."""
    a, b = tmp_path / "a", tmp_path / "b"
    train_inprocess(a, [*PENDULUM, "seed=0"])
    train_inprocess(b, [*PENDULUM, "seed=1", "total_steps=120"])
    return a, b


def test_every_run_has_one_id_in_its_folder_checkpoints_and_summary(two_runs):
    a, b = two_runs
    ids = {read_run_id(a), read_run_id(b)}
    assert len(ids) == 2 and None not in ids
    for run in (a, b):
        summary = json.loads((run / "summary.json").read_text())
        assert summary["run_id"] == read_run_id(run)
        assert {checkpoint_run_id(c) for c in checkpoints_in(run / "checkpoints")} == {read_run_id(run)}


def test_another_runs_checkpoint_copied_in_is_never_resumed_from(two_runs, capsys):
    a, b = two_runs
    shutil.copytree(a / "checkpoints" / "checkpoint-000000000240", b / "checkpoints" / "checkpoint-000000000240")
    capsys.readouterr()
    from sacpipe.resume import resume_target

    _, checkpoint = resume_target(b)
    said = capsys.readouterr().err
    assert checkpoint.name == "checkpoint-000000000120", said  # B's own, not A's newer one
    assert "checkpoint-000000000240 is a checkpoint of another run" in said and read_run_id(a) in said
    summary = resume_here(b, ["total_steps=360"], checkpoint=checkpoint)
    assert summary["status"] == "completed" and summary["seed"] == 1 and summary["run_id"] == read_run_id(b)
    assert [s for s, _ in read_scalar(b, "eval/return_mean")] == [120, 240, 360]  # one lineage, none missing
    assert (b / "checkpoints" / "checkpoint-000000000240.abandoned").is_dir()  # A's, set aside by name


def test_another_runs_checkpoint_named_is_refused(two_runs):
    a, b = two_runs
    foreign = b / "checkpoints" / "checkpoint-000000000240"
    shutil.copytree(a / "checkpoints" / "checkpoint-000000000240", foreign)
    from sacpipe.resume import resume_target

    with pytest.raises(ResumeError, match=r"checkpoint-000000000240 is a checkpoint of another run"):
        resume_target(foreign)


def test_a_copied_run_is_the_same_run_and_its_summary_names_its_own_checkpoint(two_runs, tmp_path: Path):
    a, _ = two_runs
    copy = tmp_path / "copy"
    shutil.copytree(a, copy)
    summary = json.loads((copy / "summary.json").read_text())
    assert summary["last_checkpoint"] == "checkpoints/checkpoint-000000000240"  # relative: not a's folder
    resumed = resume_here(copy, ["total_steps=360"])
    assert resumed["status"] == "completed" and resumed["run_id"] == read_run_id(a)
