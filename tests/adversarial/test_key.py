"""The checkpoint key: checked before a run trains (not at its first checkpoint, 50k env steps in),
held to what ssh holds a private key to, and a key that cannot be read is one line at load too."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from sacpipe.checkpoint import CheckpointLoadError, checkpoints_in, verify_checkpoint
from sacpipe.integrity import KEY_ENV, check_key

from ..conftest import TINY, run_module


def regular(path: Path, size: int = 32, mode: int = 0o600) -> Path:
    path.write_bytes(os.urandom(size))
    path.chmod(mode)
    return path


def bad_keys(tmp: Path) -> dict[str, tuple[Path, str]]:
    """Each kind of wrong key file, and what the refusal must say of it."""
    (tmp / "folder").mkdir()
    (tmp / "link").symlink_to(regular(tmp / "target"))
    (tmp / "loop").symlink_to(tmp / "loop")
    return {
        "directory": (tmp / "folder", "is a directory"),
        "symlink": (tmp / "link", "is a symbolic link"),
        "link loop": (tmp / "loop", "is a symbolic link"),
        "short": (regular(tmp / "short", 10), "holds 10 bytes, a sacpipe key 32"),
        "any file": (regular(tmp / "passwd", 1221, 0o644), "holds 1221 bytes"),
        "readable by others": (regular(tmp / "open", 32, 0o644), "open to others (mode 0644): chmod 600"),
        "writable by the group": (regular(tmp / "group", 32, 0o620), "open to others (mode 0620)"),
    }


@pytest.mark.parametrize(
    "kind", ["directory", "symlink", "link loop", "short", "any file", "readable by others", "writable by the group"]
)
def test_a_key_file_unfit_to_sign_with_is_refused_naming_it(kind, tmp_path, monkeypatch):
    path, said = bad_keys(tmp_path)[kind]
    monkeypatch.setenv(KEY_ENV, str(path))
    with pytest.raises(CheckpointLoadError, match=re.escape(said)) as refused:
        check_key()  # what a run does before it trains
    message = str(refused.value)
    assert str(path) in message
    assert f"chmod 600 {path}" in message if "open to others" in said else f"set {KEY_ENV} to a key file" in message
    assert "remove" not in message  # a file the user named is never to be removed


def test_a_key_of_another_user_is_refused(tmp_path, monkeypatch):
    if os.geteuid() != 0:
        pytest.skip("giving a file to another user needs root")
    key = regular(tmp_path / "theirs")
    os.chown(key, 65534, 65534)
    monkeypatch.setenv(KEY_ENV, str(key))
    with pytest.raises(CheckpointLoadError, match="belongs to uid 65534, not to you"):
        check_key()


def test_a_key_that_cannot_be_made_is_refused_naming_it(monkeypatch):
    monkeypatch.delenv(KEY_ENV, raising=False)
    monkeypatch.setenv("HOME", "/proc")  # no folder can be made there, not even by root
    with pytest.raises(
        CheckpointLoadError, match=r"cannot make the checkpoint key /proc/.config/sacpipe/checkpoint.key"
    ):
        check_key()


def test_a_run_checks_its_key_before_it_trains(tmp_path, monkeypatch):
    (tmp_path / "folder").mkdir()
    run_dir = tmp_path / "run"
    monkeypatch.setenv(KEY_ENV, str(tmp_path / "folder"))
    proc = run_module("sacpipe.main", ["env=inverted_pendulum", *TINY, f"hydra.run.dir={run_dir}"])
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"sacpipe: the checkpoint key {tmp_path / 'folder'} is a directory: set {KEY_ENV} to a key file of your own "
        "(head -c 32 /dev/urandom > FILE; chmod 600 FILE)"
    ]
    assert not run_dir.exists()  # refused before anything was written


@pytest.mark.parametrize("kind", ["directory", "link loop", "short"])
def test_a_key_that_cannot_be_read_at_load_is_one_clear_error(kind, tiny_run, tmp_path, monkeypatch):
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run, symlinks=True)
    path, said = bad_keys(tmp_path)[kind]
    monkeypatch.setenv(KEY_ENV, str(path))
    with pytest.raises(CheckpointLoadError, match=re.escape(said)) as refused:
        verify_checkpoint(checkpoints_in(run / "checkpoints")[-1])
    assert "damaged" not in str(refused.value)


def test_a_key_without_read_permission_is_one_clear_error(tmp_path, monkeypatch):
    if os.geteuid() == 0:
        pytest.skip("root reads a file whatever its mode")
    key = regular(tmp_path / "key", 32, 0o000)
    monkeypatch.setenv(KEY_ENV, str(key))
    with pytest.raises(CheckpointLoadError, match=r"cannot read the checkpoint key .*Permission denied"):
        check_key()


def test_a_key_the_user_names_that_does_not_exist_is_refused_not_made(tmp_path, monkeypatch):
    missing = tmp_path / "typo.key"
    monkeypatch.setenv(KEY_ENV, str(missing))
    run_dir = tmp_path / "run"
    proc = run_module("sacpipe.main", ["env=inverted_pendulum", *TINY, f"hydra.run.dir={run_dir}"])
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert f"{KEY_ENV}={missing} names no file" in proc.stderr
    assert not missing.exists() and not run_dir.exists()  # no key made in its place, no run folder


def test_a_relative_key_is_the_one_where_the_command_started(tmp_path, monkeypatch):
    import subprocess
    import sys

    key = regular(tmp_path / "key")
    run_dir = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != KEY_ENV} | {KEY_ENV: "key", "MUJOCO_GL": "egl"}
    args = ["env=inverted_pendulum", *TINY, "hydra.job.chdir=true", f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(
        [sys.executable, "-m", "sacpipe.main", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not (run_dir / "key").exists()  # not a new key inside the job's folder
    monkeypatch.setenv(KEY_ENV, str(key))
    verify_checkpoint(checkpoints_in(run_dir / "checkpoints")[-1])  # signed with the user's own key
