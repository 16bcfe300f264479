"""A real full disk: a small tmpfs mounted for the test (root only; skipped where it cannot mount).

A file system with some space but too little for a checkpoint is what RLIMIT_FSIZE cannot fake:
a write through a memory-mapped page that the disk cannot back ends the process with SIGBUS.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from sacpipe.checkpoint import checkpoints_in, verify_checkpoint

from ..conftest import TINY, run_module

HALFCHEETAH = ["env=halfcheetah", "env.max_episode_steps=60", *TINY, "buffer.size=5000", "checkpoint.every=1000"]


@pytest.fixture
def small_disk(tmp_path: Path):
    """A tmpfs of 3 MB at ``tmp_path/disk``; ``resize(mb)`` changes its size."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")

    def resize(mb: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={mb}m", str(mount)], check=True)

    try:
        yield mount, resize
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_checkpoint_that_does_not_fit_stops_the_run_in_one_line(small_disk, tmp_path: Path):
    mount, resize = small_disk
    run_dir = mount / "run"
    # checkpoints at 1000 and 2000 fit in 3 MB (~0.8 and ~0.9 MB), the one at 3000 does not
    proc = run_module("sacpipe.main", [*HALFCHEETAH, "total_steps=3000", f"hydra.run.dir={run_dir}"], timeout=200)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])  # not 135 (SIGBUS)
    assert "Traceback" not in proc.stderr
    (line,) = [x for x in proc.stderr.splitlines() if "cannot write a checkpoint" in x]
    assert "No space left on device" in line and "MB needed" in line and "checkpoint-000000002000 is intact" in line
    kept = checkpoints_in(run_dir / "checkpoints")
    assert [p.name for p in kept] == ["checkpoint-000000001000", "checkpoint-000000002000"]
    verify_checkpoint(kept[-1])  # the last good one is whole
    assert not any(p.name.startswith(".") for p in (run_dir / "checkpoints").iterdir())  # no stage, no reservation
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["last_checkpoint"].endswith("checkpoint-000000002000")

    # Once there is space, resume= continues from 2000 (that a resume is exact: tests/e2e/test_resume.py).
    resize(20)
    resumed = run_module("sacpipe.main", [f"resume={run_dir}"], timeout=200)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "from checkpoint-000000002000" in resumed.stderr
    again = json.loads((run_dir / "summary.json").read_text())
    assert again["status"] == "completed" and again["env_steps"] == 3000 and again["resumes"] == 1


def fill(mount: Path, leave: int) -> None:
    """Fill the file system at ``mount`` but for ``leave`` bytes."""
    stat = os.statvfs(mount)
    (mount / "filler").write_bytes(b"\0" * (stat.f_bavail * stat.f_frsize - leave))


@pytest.mark.parametrize("logger", ["csv", "tensorboard", "wandb"])
def test_every_logger_on_a_full_disk_stops_the_run_in_one_line(small_disk, logger):
    mount, _ = small_disk
    fill(mount, 96 * 1024)  # room for the run's start, not for its metrics
    run_dir = mount / "run"
    overrides = [*HALFCHEETAH, "total_steps=2000", "checkpoint.every=100000", "logger.every=10", f"logger={logger}"]
    proc = run_module("sacpipe.main", [*overrides, f"hydra.run.dir={run_dir}"], timeout=200)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("sacpipe: cannot write") and "No space left on device" in last, last


def test_a_full_tmpdir_is_told_as_such_and_the_checkpoint_kept(small_disk, tiny_run, tmp_path, monkeypatch):
    """A resume verifies into a private copy under TMPDIR; when it does not fit, that is said, and
    the good checkpoint is neither called damaged nor passed over for an older one."""
    mount, _ = small_disk
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run, symlinks=True)
    fill(mount, 16 * 1024)
    monkeypatch.setenv("TMPDIR", str(mount))
    proc = run_module("sacpipe.main", [f"resume={run}", "total_steps=480"], timeout=200)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    (line,) = proc.stderr.strip().splitlines()[-1:]
    assert f"cannot make the verified copy of the checkpoint in {mount}: No space left on device" in line, line
    assert "MB needed" in line and "TMPDIR" in line
    assert "damaged" not in proc.stderr and "the older" not in proc.stderr, proc.stderr
    assert json.loads((run / "summary.json").read_text())["env_steps"] == 240  # the run as it was


def test_a_video_on_a_full_disk_stops_the_run_in_one_line_and_leaves_no_cut_video(small_disk):
    mount, _ = small_disk
    fill(mount, 160 * 1024)  # room for the run's start and a few small files, not for a video
    run_dir = mount / "run"
    overrides = [*HALFCHEETAH, "total_steps=500", "checkpoint.every=100000", "eval.every=250", "eval.video=true"]
    proc = run_module("sacpipe.main", [*overrides, "eval.video_every=1", f"hydra.run.dir={run_dir}"], timeout=200)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "[out#0" not in proc.stderr, proc.stderr[-3000:]  # no ffmpeg lines
    last = proc.stderr.strip().splitlines()[-1]
    assert re.fullmatch(r"sacpipe: cannot write .*/videos/eval-\d+\.mp4: No space left on device; .*", last), last
    assert not list((run_dir / "videos").iterdir())  # neither a cut video nor a partial file


def test_report_and_plot_on_a_full_disk_leave_no_empty_figure_and_keep_the_older(small_disk, tiny_run, capsys):
    from sacpipe.plot import main as plot_main
    from sacpipe.report import main as report_main

    mount, _ = small_disk
    run = mount / "run"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns("checkpoints", "figures", "*.png", "report.md"))

    def refused() -> None:
        for main in (report_main, plot_main):
            with pytest.raises(SystemExit) as exit_:
                main([str(run)])
            assert exit_.value.code == 2 and "No space left on device" in capsys.readouterr().err
        assert not list(run.rglob(".*partial*"))

    fill(mount, 0)
    refused()
    assert not [*run.rglob("*.png"), *run.glob("report.md")]  # before: an empty PNG where the figure goes
    (mount / "filler").unlink()
    report_main([str(run)])
    plot_main([str(run)])
    written = {p: p.read_bytes() for p in [*run.rglob("*.png"), run / "report.md"]}
    assert len(written) >= 6 and all(written.values())
    fill(mount, 0)
    refused()
    assert {p: p.read_bytes() for p in written} == written
