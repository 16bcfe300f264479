"""Attacks on a run folder and its checkpoints: a second process, symlinks, edited and damaged
files. Each must end in a refusal naming the file (or a fallback to an older checkpoint that says
why), with nothing in the run folder or outside it changed."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import zlib
from pathlib import Path

import pytest

from sacpipe.checkpoint import (
    CheckpointLoadError,
    checkpoints_in,
    find_checkpoint,
    read_json_component,
    read_tensors,
    trust,
    verify_checkpoint,
)
from sacpipe.checkpoint import main as checkpoint_main
from sacpipe.integrity import INTEGRITY_FILE, KEY_ENV, SIGNATURE_KEY
from sacpipe.rundir import RunLock

from ..conftest import TINY, run_module, train_inprocess


def tree(root: Path) -> dict[str, str]:
    """Every entry below ``root`` (links as links) with a digest of its content: what a test compares."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_symlink():
            out[rel] = "link->" + os.readlink(path)
        elif path.name == ".lock":
            out[rel] = "lock"  # it notes the pid of whoever took it last
        elif path.is_file():
            out[rel] = hashlib.sha1(path.read_bytes()).hexdigest()
        else:
            out[rel] = "dir"
    return out


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A tiny InvertedPendulum run with two checkpoints (120 and 240 env steps)."""
    run_dir = tmp_path_factory.mktemp("attacks") / "run"
    train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    assert len(checkpoints_in(run_dir / "checkpoints")) == 2
    return run_dir


@pytest.fixture
def run(pristine, tmp_path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(pristine, copy, symlinks=True)
    return copy


def component(checkpoint: Path, name: str) -> Path:
    return next((checkpoint / "components").glob(f"*-{name}"))


def rewrite_record(folder: Path, rel: str, target: Path | None = None) -> None:
    """Recompute the integrity record for ``rel`` (as an attacker can), from ``target``'s bytes."""
    record_file = folder / INTEGRITY_FILE
    record = json.loads(record_file.read_text())  # its signature left as it was: the key is not the attacker's
    data = (target or folder / rel).read_bytes()
    record[rel] = [len(data), zlib.crc32(data)]
    record_file.write_text(json.dumps(record))


def edit_config_recomputing_crc(run: Path) -> Path:
    """The newest checkpoint, its config's actor_lr set to 0.5 and that file's CRC recomputed."""
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    folder = component(checkpoint, "config")
    config = json.loads((folder / "value.json").read_text())
    config["optim"]["actor_lr"] = 0.5
    (folder / "value.json").write_text(json.dumps(config))
    rewrite_record(folder, "value.json")
    return checkpoint


def cli_resume(path: Path, *extra: str):
    return run_module("sacpipe.main", [f"resume={path}", "total_steps=480", "threads=1", *extra], timeout=120)


def cli_evaluate(path: Path):
    return run_module("sacpipe.evaluate", [f"checkpoint={path}", "episodes=1"], timeout=120)


# --------------------------------------------------------------------------- a second process


@pytest.mark.parametrize("target", ["run", "checkpoint"])
def test_a_second_resume_of_a_live_run_is_refused_and_changes_nothing(run, target):
    """Today's main removed the live run's staging folder and set its newer checkpoint aside
    before it waited for the lock."""
    older = checkpoints_in(run / "checkpoints")[0]
    (run / "checkpoints" / ".checkpoint-000000000360.stage-live").mkdir()  # the live run's save in progress
    before = tree(run)
    with RunLock(run):  # the live run
        proc = cli_resume(run if target == "run" else older)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "in use by another sacpipe process" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert tree(run) == before


# --------------------------------------------------------------------------- loading never writes


@pytest.mark.parametrize("record", ["rewritten", "deleted"])
def test_a_symlinked_tensor_file_is_refused_and_the_outside_file_untouched(run, tmp_path, record):
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    actor = component(checkpoint, "actor")
    victim = next((actor / "state").glob("tensor_*.memmap"))
    outside = tmp_path / "outside.bin"
    outside.write_bytes(b"precious")
    victim.unlink()
    victim.symlink_to(outside)
    rel = victim.relative_to(actor).as_posix()
    if record == "rewritten":
        rewrite_record(actor, rel, outside)
    else:
        (actor / INTEGRITY_FILE).unlink()
    for proc in (cli_evaluate(checkpoint), cli_resume(checkpoint)):
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
        assert f"{victim.name} is a symbolic link" in proc.stderr, proc.stderr[-2000:]
    assert outside.read_bytes() == b"precious"


def test_a_symlinked_component_folder_is_refused(run, tmp_path):
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    actor = component(checkpoint, "actor")
    elsewhere = tmp_path / "elsewhere"
    shutil.move(actor, elsewhere)
    actor.symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(CheckpointLoadError, match="symbolic link"):
        verify_checkpoint(checkpoint)


def test_a_file_grown_beyond_its_record_is_refused_without_reading_on(run):
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    buffer = component(checkpoint, "replay_buffer")
    victim = buffer / "transitions" / "observation.memmap"
    with victim.open("ab") as file:
        file.write(b"\0" * 4096)
    with pytest.raises(CheckpointLoadError, match=r"observation.memmap is .* bytes"):
        verify_checkpoint(checkpoint)


# --------------------------------------------------------------------------- every component checked


def test_an_edited_config_is_refused_by_resume_and_evaluate(run):
    """The config component's record was never compared: updates_per_step 9 trained in silence."""
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    value = component(checkpoint, "config") / "value.json"
    text = value.read_text()
    assert '"updates_per_step": 1' in text
    value.write_text(text.replace('"updates_per_step": 1', '"updates_per_step": 9'))  # same size
    with pytest.raises(CheckpointLoadError, match=r"value.json does not match its checksum"):
        read_json_component(checkpoint, "config")
    for proc in (cli_evaluate(checkpoint), cli_resume(checkpoint)):
        assert proc.returncode == 2 and "value.json" in proc.stderr, proc.stderr[-2000:]


def test_an_edit_with_its_crc_recomputed_is_refused_by_its_signature(run):
    """An attacker can recompute CRCs; without the user's key, not the record's signature."""
    checkpoint = edit_config_recomputing_crc(run)
    with pytest.raises(CheckpointLoadError, match=r"0002-config/sacpipe_integrity.json: its signature does not match"):
        verify_checkpoint(checkpoint)
    proc = cli_resume(checkpoint)
    assert proc.returncode == 2 and "signature does not match" in proc.stderr, proc.stderr[-2000:]


def key_file(path: Path) -> Path:
    """A key as sacpipe makes one: 32 random bytes, the owner's only."""
    path.write_bytes(os.urandom(32))
    path.chmod(0o600)
    return path


def test_a_checkpoint_needs_the_key_it_was_signed_with(run, tmp_path, monkeypatch):
    """No key here, or another key: not damage; the message leads with the trust command for the run."""
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    monkeypatch.setenv(KEY_ENV, str(tmp_path / "missing.key"))
    trust_run = f"python -m sacpipe.checkpoint trust {run}"
    with pytest.raises(CheckpointLoadError, match=r"no checkpoint key here \(.*missing.key\)") as no_key:
        verify_checkpoint(checkpoint)
    monkeypatch.setenv(KEY_ENV, str(key_file(tmp_path / "other.key")))
    with pytest.raises(CheckpointLoadError, match=r"is signed with another key than .*other\.key") as other:
        verify_checkpoint(checkpoint)
    for err in (no_key.value, other.value):
        assert "damaged" not in str(err) and "edited" not in str(err) and trust_run in str(err)
        proc = cli_resume(run)  # no fallback to an older checkpoint, which would meet the same
        assert proc.returncode == 2 and "damaged" not in proc.stderr and trust_run in proc.stderr, proc.stderr
        monkeypatch.setenv(KEY_ENV, str(tmp_path / "missing.key"))
    monkeypatch.delenv(KEY_ENV)
    verify_checkpoint(checkpoint)


def test_a_file_the_record_does_not_list_is_refused(run):
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    (component(checkpoint, "actor") / "state.pt").write_bytes(b"not a tensor")  # loaded first, if it were read
    with pytest.raises(CheckpointLoadError, match=r"state.pt is not in its integrity record"):
        verify_checkpoint(checkpoint)


# --------------------------------------------------------------------------- trusting a checkpoint


def trust_cli(capsys, *args: str):
    """``python -m sacpipe.checkpoint trust ARGS`` in this process: (exit status, stdout, stderr)."""
    code = checkpoint_main(["trust", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def unsign(run: Path) -> None:
    """Drop every record's signature, as in a checkpoint written before sacpipe signed them."""
    for record_file in run.rglob(INTEGRITY_FILE):
        record = json.loads(record_file.read_text())
        del record[SIGNATURE_KEY]
        record_file.write_text(json.dumps(record))


def test_an_unsigned_checkpoint_is_refused_until_its_user_trusts_it(run, capsys):
    checkpoints = checkpoints_in(run / "checkpoints")
    before = {c.name: read_tensors(c) for c in checkpoints}
    unsign(run)
    with pytest.raises(CheckpointLoadError, match=r"is not signed .*python -m sacpipe.checkpoint trust PATH"):
        verify_checkpoint(checkpoints[-1])
    proc = run_module("sacpipe.checkpoint", ["trust", str(run)], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count(": signed ") == len(checkpoints) == 2 and "config" in proc.stdout, proc.stdout
    for checkpoint in checkpoints:
        verify_checkpoint(checkpoint)
        after = read_tensors(checkpoint)
        assert after.keys() == before[checkpoint.name].keys()
        assert all((after[k] == before[checkpoint.name][k]).all() for k in after)
    assert find_checkpoint(run) == checkpoints[-1] and read_json_component(checkpoints[-1], "config")["seed"] == 0
    assert not [p for p in (run / "checkpoints").iterdir() if "trust" in p.name]  # nothing staged is left
    code, out, _ = trust_cli(capsys, str(checkpoints[-1]))
    assert code == 0 and "already verifies" in out, out


def test_trust_signs_a_checkpoint_written_with_another_key(run, tmp_path, monkeypatch):
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    monkeypatch.setenv(KEY_ENV, str(key_file(tmp_path / "other.key")))
    with pytest.raises(CheckpointLoadError, match=r"signed with another key.*sacpipe\.checkpoint trust"):
        verify_checkpoint(checkpoint)
    [(path, signed)] = trust(checkpoint)
    assert path == checkpoint and {"actor", "config", "replay_buffer"} <= set(signed)
    verify_checkpoint(checkpoint)
    monkeypatch.delenv(KEY_ENV)
    with pytest.raises(CheckpointLoadError, match="signed with another key"):  # now it is the other key's
        verify_checkpoint(checkpoint)


def test_trust_refuses_a_damaged_checkpoint_and_signs_nothing_of_it(run, capsys):
    older, newer = checkpoints_in(run / "checkpoints")
    unsign(run)
    state = next(p for p in component(newer, "actor").rglob("*") if p.is_file() and p.name != INTEGRITY_FILE)
    data = bytearray(state.read_bytes())
    data[-1] ^= 0xFF  # one bit pattern changed, its CRC not recomputed
    state.write_bytes(bytes(data))
    code, out, err = trust_cli(capsys, str(run))
    assert code == 2 and f"{newer}: not signed" in err and state.name in err, err
    assert f"{older}: signed" in out
    assert not any(SIGNATURE_KEY in json.loads(r.read_text()) for r in newer.rglob(INTEGRITY_FILE))
    with pytest.raises(CheckpointLoadError):
        verify_checkpoint(newer)
    assert find_checkpoint(run, warn=lambda message: None) == older


def test_trust_of_a_run_in_use_is_refused_and_changes_nothing(run, capsys):
    unsign(run)
    before = tree(run)
    with RunLock(run):
        code, _, err = trust_cli(capsys, str(run))
    assert code == 2 and "in use by another sacpipe process" in err, err
    assert tree(run) == before


def test_trust_finds_the_run_to_lock_through_a_relative_path_or_a_link(run, tmp_path, monkeypatch):
    from sacpipe.rundir import RunDirError

    unsign(run)
    checkpoint = checkpoints_in(run / "checkpoints")[-1]
    alias = tmp_path / "alias"
    alias.mkdir()
    (alias / "checkpoints").symlink_to(run / "checkpoints")
    before = tree(run)
    with RunLock(run):
        monkeypatch.chdir(run / "checkpoints")
        for path in (checkpoint.name, ".", f"{checkpoint.name}/components/..", alias):
            with pytest.raises(RunDirError, match="in use by another sacpipe process"):
                trust(path)
    assert tree(run) == before and not (alias / ".lock").exists()


def test_trust_refuses_a_checkpoint_edited_under_the_users_own_key_unless_forced(run, capsys):
    """Some components verify with this key, one does not: its bytes were edited and its CRC
    recomputed, which is what the signature is there to catch."""
    checkpoint = edit_config_recomputing_crc(run)
    code, _, err = trust_cli(capsys, str(checkpoint))
    assert code == 2 and "config no longer match(es) the signature" in err and "--force" in err, err
    with pytest.raises(CheckpointLoadError, match="signature does not match"):
        verify_checkpoint(checkpoint)
    [(_, signed)] = trust(checkpoint, force=True)
    assert signed == ["config"] and read_json_component(checkpoint, "config")["optim"]["actor_lr"] == 0.5


def test_trust_keeps_the_records_file_mode(run):
    unsign(run)
    records = sorted(run.rglob(INTEGRITY_FILE))
    for record in records:
        record.chmod(0o640)
    trust(run)
    assert {oct(r.stat().st_mode & 0o777) for r in records} == {"0o640"}
    assert all(SIGNATURE_KEY in json.loads(r.read_text()) for r in records)


def test_trust_reports_a_folder_it_cannot_lock_in_one_line(run, capsys):
    unsign(run)
    (run / ".lock").unlink(missing_ok=True)
    (run / ".lock").mkdir()
    code, _, err = trust_cli(capsys, str(run))
    assert code == 2 and err.startswith(f"sacpipe: {run}: Is a directory"), err


def test_a_key_file_too_short_to_sign_with_is_refused(run, tmp_path, monkeypatch):
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"")
    monkeypatch.setenv(KEY_ENV, str(empty))
    with pytest.raises(CheckpointLoadError, match=r"empty.key holds 0 bytes, a sacpipe key 32"):
        verify_checkpoint(checkpoints_in(run / "checkpoints")[-1])
    results = trust(run)
    assert results and all(isinstance(o, CheckpointLoadError) and "holds 0 bytes" in str(o) for _, o in results)


# --------------------------------------------------------------------------- a failed resume changes nothing


def test_a_failed_resume_of_a_damaged_checkpoint_leaves_the_run_as_it_was(run):
    """Today's main set the newer checkpoint aside before the damaged one failed its checksum."""
    older, newer = checkpoints_in(run / "checkpoints")
    victim = next((component(older, "loss") / "state").glob("tensor_*.memmap"))
    data = bytearray(victim.read_bytes())
    data[0] ^= 0xFF
    victim.write_bytes(bytes(data))
    (run / "checkpoints" / f".{newer.name}.stage-dead").mkdir()  # left by a killed save
    before = tree(run)
    proc = cli_resume(older)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert victim.name in proc.stderr and "checksum" in proc.stderr
    assert newer.name in proc.stderr  # the good one is named as an alternative
    assert tree(run) == before
    assert find_checkpoint(run) == newer


# --------------------------------------------------------------------------- damage is named


@pytest.mark.parametrize("damage", ["truncated", "edited step", "not JSON"])
def test_a_damaged_newest_manifest_is_named_and_the_older_checkpoint_used(run, damage):
    older, newer = checkpoints_in(run / "checkpoints")
    manifest = newer / "manifest.json"
    text = manifest.read_text()
    if damage == "truncated":
        manifest.write_text(text[: len(text) // 2])
    elif damage == "edited step":
        data = json.loads(text)
        data["metadata"]["step"] = 99
        manifest.write_text(json.dumps(data))
    else:
        manifest.write_bytes(b"\xff\xfe")
    warnings = []
    assert find_checkpoint(run, warn=warnings.append) == older
    assert len(warnings) == 1 and newer.name in warnings[0] and "manifest.json" in warnings[0]
    assert f"using the older {older.name}" in warnings[0]
    with pytest.raises(CheckpointLoadError, match=r"manifest.json"):
        find_checkpoint(newer)


# --------------------------------------------------------------------------- refused commands leave nothing


def test_a_refused_new_run_in_a_run_folder_changes_nothing(run):
    """Today's main rewrote the old run's .hydra/ record first, so the report relabelled it."""
    before = tree(run)
    proc = run_module("sacpipe.main", ["env=halfcheetah", "seed=7", f"hydra.run.dir={run}"], timeout=120)
    assert proc.returncode == 2 and "already holds a run" in proc.stderr, proc.stderr[-2000:]
    assert tree(run) == before


@pytest.mark.parametrize(
    "args",
    [
        ["resume={missing}"],
        ["total_steps=0", "hydra.run.dir={missing}"],
        ["env=gym", "env.id=NoSuchEnv-v0", "hydra.run.dir={missing}"],
        ["env=inverted_pendulum", "+env.kwargs.no_such_kwarg=1", "hydra.run.dir={missing}"],
    ],
    ids=["resume-nothing", "bad-value", "bad-env", "env-refuses-kwarg"],
)
def test_a_refused_command_leaves_no_folder(tmp_path, args):
    missing = tmp_path / "nothing" / "here"
    proc = run_module("sacpipe.main", [a.format(missing=missing) for a in args], timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "nothing").exists()


def test_a_refused_resume_leaves_no_resume_record(run):
    before = tree(run)
    proc = cli_resume(run, "loss.gamma=0.5")  # an experiment key: refused
    assert proc.returncode == 2 and "would change the experiment" in proc.stderr, proc.stderr[-2000:]
    assert tree(run) == before


@pytest.mark.parametrize("args", [[], ["trust"], ["trust", "--bogus", "RUN"], ["sign", "RUN"]])
def test_trust_refuses_wrong_arguments_in_one_line(args, capsys):
    with pytest.raises(SystemExit) as ended:
        checkpoint_main(args)
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert ended.value.code == 2 and line.startswith("python -m sacpipe.checkpoint") and "--help lists" in line
