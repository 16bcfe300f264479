"""A sweep is checked whole before its first job trains, ``--dry-run`` lists its jobs, and a sweep that
ends well says so (sacpipe/sweep_plan.py, hydra_plugins/sacpipe_sweeps/sweeper.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ..conftest import run_module
from .test_sweeps import SWEEP_TINY


@pytest.mark.parametrize(
    "swept, job, says",
    [
        ("buffer.size=1000,8", "#1 of 2 (buffer.size=8)", "buffer.batch_size=16 is not allowed: at most buffer.size"),
        ("alpha=fixed,atuo", "#1 of 2 (alpha=atuo)", "alpha=atuo is not an option of alpha"),
        ("env=hopper,nope", "#1 of 2 (env=nope)", "env=nope is not an option of env"),
        ("seed=0,abc", "#1 of 2 (seed=abc)", "seed=abc is not allowed"),
        (
            "total_step=5,6",
            "#0 of 2 (total_step=5)",
            "total_step='5' is not allowed: no such key; did you mean total_steps?",
        ),
    ],
)
def test_a_bad_value_among_the_swept_ones_stops_the_sweep_before_any_job_and_leaves_nothing(
    tmp_path: Path, swept: str, job: str, says: str
):
    # the good job comes first where it can: before, it trained, and the bad one failed after it
    sweep_dir = tmp_path / "sweep"
    proc = run_module("sacpipe.main", ["--multirun", *SWEEP_TINY, swept, f"hydra.sweep.dir={sweep_dir}"], timeout=120)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert f"sacpipe: invalid config: sweep job {job}: {says}" in proc.stderr, proc.stderr[-3000:]
    assert "no job was run" in proc.stderr and "Launching" not in proc.stderr + proc.stdout
    assert not sweep_dir.exists()  # not even multirun.yaml


def test_a_refused_sweep_under_joblib_leaves_no_folder(tmp_path: Path):
    sweep_dir = tmp_path / "sweep"
    args = ["--multirun", "hydra/launcher=joblib", *SWEEP_TINY, "seed=0,abc", f"hydra.sweep.dir={sweep_dir}"]
    proc = run_module("sacpipe.main", args, timeout=120)
    assert proc.returncode == 2 and "sweep job #1 of 2 (seed=abc)" in proc.stderr, proc.stderr[-3000:]
    assert not sweep_dir.exists()


def test_two_jobs_that_would_share_a_folder_are_refused_before_either_runs(tmp_path: Path):
    # total_steps is no part of a job's folder name; a sweep file's params are not on the command line
    sweep_dir = tmp_path / "sweep"
    tiny = [o for o in SWEEP_TINY if not o.startswith("total_steps=")]
    args = ["--multirun", *tiny, "+hydra.sweeper.params.total_steps='160,200'", f"hydra.sweep.dir={sweep_dir}"]
    proc = run_module("sacpipe.main", args, timeout=120)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "sweep job #0 of 2 (total_steps=160) and #1 (total_steps=200) would share the folder" in proc.stderr
    assert not sweep_dir.exists()


def test_a_dry_run_lists_the_jobs_and_their_folders_and_runs_none(tmp_path: Path):
    sweep_dir = tmp_path / "sweep"
    base = ["--multirun", *SWEEP_TINY, f"hydra.sweep.dir={sweep_dir}"]
    done = run_module("sacpipe.main", [*base, "alpha=auto", "seed=0"], timeout=300)  # one job run, to show its state
    assert done.returncode == 0, done.stderr[-3000:]
    assert "sacpipe: sweep done, 1 completed: python -m sacpipe.report" in done.stderr  # a sweep that ends well says so
    before = sorted(p.relative_to(sweep_dir) for p in sweep_dir.rglob("*"))
    proc = run_module("sacpipe.main", [*base, "seed=0,1", "alpha=fixed,auto", "--dry-run"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == f"sacpipe: dry run, nothing run or written: 4 jobs in {sweep_dir}"
    folders = [line.strip().split(": ", 1) for line in lines[2::2]]
    assert len(folders) == 4 and len({folder for folder, _ in folders}) == 4
    assert all(Path(folder).parent.parent == sweep_dir and folder.endswith(("seed0", "seed1")) for folder, _ in folders)
    states = [state for _, state in folders]
    assert states.count("new run") == 3, states  # the job run above holds a completed run (its alpha: auto)
    assert any(state.startswith("holds a run completed at env step 160") for state in states), states
    assert "Launching" not in proc.stdout + proc.stderr and "sweep done" not in proc.stderr
    assert sorted(p.relative_to(sweep_dir) for p in sweep_dir.rglob("*")) == before  # nothing written


def test_a_dry_run_of_one_run_validates_it_and_makes_no_folder(tmp_path: Path):
    run_dir = tmp_path / "run"
    proc = run_module("sacpipe.main", [*SWEEP_TINY, f"hydra.run.dir={run_dir}", "--dry-run"], timeout=120)
    assert (
        proc.returncode == 0
        and proc.stdout.strip() == f"sacpipe: dry run, nothing run or written: one run, in {run_dir}"
    )
    assert not run_dir.exists()
    proc = run_module("sacpipe.main", [*SWEEP_TINY, "buffer.size=8", f"hydra.run.dir={run_dir}", "--dry-run"])
    assert proc.returncode == 2 and "buffer.batch_size=16 is not allowed" in proc.stderr and not run_dir.exists()
