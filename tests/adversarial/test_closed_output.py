"""Output whose reader goes away (``| head``, a pipe to a tee that died, a closed terminal): a run
trains on to its end, and a command ends quietly with the status a closed pipe gives (141)."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sacpipe.terminal import SIGPIPE_STATUS, TerminalStream

from ..conftest import ROOT, TINY


def start(module: str, args: list[str], **streams) -> subprocess.Popen:
    env = dict(os.environ, HYDRA_FULL_ERROR="0", WANDB_SILENT="true")
    return subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, env=env, **streams)


def test_a_run_whose_terminal_pipe_closes_trains_to_its_end(tmp_path: Path):
    run_dir = tmp_path / "run"
    args = ["env=inverted_pendulum", *TINY, "progress=true", f"hydra.run.dir={run_dir}"]
    proc = start("sacpipe.main", args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert proc.stderr.readline().startswith(b"sacpipe: training ")  # it has started; its reader now goes
    proc.stderr.close()
    assert proc.wait(timeout=300) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == 240, summary
    assert "completed at env step 240/240" in (run_dir / "main.log").read_text()  # the log file has it all


@pytest.mark.parametrize("module", ["sacpipe.main", "sacpipe.evaluate"])
def test_help_into_a_closed_pipe_ends_quietly(module: str):
    proc = start(module, ["--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # before it writes a line: like `| head -0`
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == SIGPIPE_STATUS, err
    assert "Broken pipe" not in err and "Traceback" not in err, err  # was "cannot make the output folder: ..."


@pytest.mark.parametrize("fd", [1, 2], ids=["stdout", "stderr"])
def test_a_command_started_with_a_closed_stream_keeps_its_status(fd: int, tmp_path: Path):
    proc = start("sacpipe.report", [str(tmp_path / "missing")], preexec_fn=lambda: os.close(fd))
    assert proc.wait(timeout=120) == 2  # no run there: its refusal's status, not a crash on a None stream


class FullDisk:
    """A stream on a full disk for one write, then with room again."""

    def __init__(self) -> None:
        self.lines, self.full = [], True

    def write(self, text: str) -> int:
        if self.full:
            self.full = False
            raise OSError(errno.ENOSPC, "No space left on device")
        self.lines.append(text)
        return len(text)


def test_a_write_error_that_is_not_a_reader_gone_loses_that_write_only():
    disk = FullDisk()
    stream = TerminalStream(disk)
    stream.write("lost\n")
    stream.write("kept\n")
    assert disk.lines == ["kept\n"] and not stream.gone


def test_the_stream_compares_as_the_one_it_wraps():
    # tqdm clears a bar before a log line only when both write to one stream (compared, and in a set)
    wrapped = TerminalStream.of(sys.stderr)
    assert wrapped == sys.stderr and sys.stderr == wrapped and wrapped in {sys.stdout, sys.stderr}
    assert TerminalStream.of(wrapped) is wrapped and wrapped != sys.stdout and wrapped == TerminalStream(sys.stderr)
    assert TerminalStream(wrapped).stream is sys.stderr  # never two wrappers deep: they would compare unequal


def test_the_bars_stream_goes_quiet_once_its_reader_is_gone(tmp_path: Path):
    read, write = os.pipe()
    os.close(read)
    stream = open(write, "w", buffering=1)  # noqa: SIM115 (closed below)
    bar = TerminalStream(stream)
    assert bar.write("step 1\n") == len("step 1\n") and bar.gone  # EPIPE: no error, and nothing more tried
    bar.flush()
    stream.write("a last line\n")  # its descriptor now leads to /dev/null: Python's own writes pass too
    stream.close()
