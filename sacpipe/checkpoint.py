"""Checkpoints: what a run saves, how it is written, and how it is read back safely.

A checkpoint is TorchRL's (:mod:`torchrl.checkpoint`): a directory
``checkpoints/checkpoint-<env steps>/`` with a ``manifest.json`` and one folder per component.
:class:`~torchrl.checkpoint.Checkpoint` stages it in a hidden folder and renames it into place
only once every component is written, and :class:`~torchrl.checkpoint.CheckpointRotation` keeps
the ``keep_last`` newest, deleting older ones only after the new one is in place. So a process
killed at any moment (``kill -9`` included, mid-write included) leaves the previous complete
checkpoint where it was, and a half-written one is never taken for a checkpoint: it is a hidden
``.checkpoint-*.stage-*`` folder, which :func:`remove_stale` clears on resume.

Every load path (resume, evaluate, the config a resume reads) first verifies the whole checkpoint
(:mod:`sacpipe.integrity`), and loads from a private copy of the checked bytes through the
pickle-free adapters of :mod:`sacpipe.adapters`.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import sys
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import tensordict
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.checkpoint import Checkpoint, CheckpointError, JSONCheckpointAdapter, RunCheckpointer
from torchrl.data import TensorDictReplayBuffer

from sacpipe.adapters import ReplayBufferAdapter, SafeJSONAdapter, SafeStateDictAdapter
from sacpipe.checkpoint_errors import NOT_DAMAGE, CheckpointLoadError, CheckpointMismatchError, UnsafeCheckpointError
from sacpipe.integrity import (
    KEY_ENV,
    MANIFEST_FILE,
    PREFIX,
    checkpoint_step,
    key_path,
    verified_copy,
    verify_checkpoint,
)
from sacpipe.rundir import CHECKPOINT_DIR, RunLock, read_run_id, run_dir_of
from sacpipe.trust import trust_checkpoint


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (unwritable directory, full disk); the previous one is intact."""


def make_checkpoint(components: Mapping[str, Any]) -> Checkpoint:
    """A TorchRL ``Checkpoint`` whose every component has an explicit, pickle-free adapter."""
    checkpoint = Checkpoint()
    state_dicts, json_values = SafeStateDictAdapter(), SafeJSONAdapter()
    for name, value in components.items():
        if isinstance(value, TensorDictReplayBuffer):
            adapter = ReplayBufferAdapter()
        elif callable(getattr(value, "state_dict", None)):
            adapter = state_dicts
        else:
            adapter = json_values
        checkpoint.register(name, value, adapter=adapter)
    return checkpoint


PAGE = 4096  # a file's last page is whole on disk (tmpfs, ext4)
SMALL_FILES = 128 * PAGE  # the manifest, JSON records and metadata files of one checkpoint (~60 files)


def tensor_bytes(value: Any) -> int:
    """Bytes of the tensors a component saves (state dicts, nested containers, a replay buffer's
    filled rows), each rounded up to whole pages as its own file."""
    if isinstance(value, TensorDictReplayBuffer):
        size = len(value._storage)
        return tensor_bytes(value._storage[:size]) if size else 0
    if isinstance(value, TensorDictBase):
        return sum(tensor_bytes(leaf) for leaf in value.values(True, True))
    if isinstance(value, torch.Tensor):
        return -(-value.numel() * value.element_size() // PAGE) * PAGE
    if callable(getattr(value, "state_dict", None)):
        return tensor_bytes(value.state_dict())
    if isinstance(value, Mapping):
        return sum(tensor_bytes(v) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(tensor_bytes(v) for v in value)
    return 0


def reserve_space(directory: Path, nbytes: int) -> None:
    """Make sure ``nbytes`` fit in ``directory``'s file system before a checkpoint is written.

    Checkpoint tensors are written through memory-mapped files; on a disk with too little space
    a write to a mapped page faults and the kernel ends the process with SIGBUS, which no code can
    catch. Allocating the space for real first (``posix_fallocate``) turns that into an ``OSError``
    (ENOSPC) here; the space is freed again just before the checkpoint takes it.
    """
    reservation = directory / f".reserve-{os.getpid()}"
    fd = os.open(reservation, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    try:
        os.posix_fallocate(fd, 0, nbytes)
    except OSError as err:
        # a file system that cannot tell, or a limit on one file's size (RLIMIT_FSIZE), which the
        # checkpoint's smaller files may pass: the write itself then says what fails
        if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.EFBIG):
            raise OSError(err.errno, f"{err.strerror} ({nbytes / 1e6:.1f} MB needed for the checkpoint)") from None
    finally:
        os.close(fd)
        reservation.unlink()


class RunCheckpoints(RunCheckpointer):
    """TorchRL's ``RunCheckpointer`` (interval, rotation, RNG restored last) with sacpipe's rules:
    :meth:`due` says when the interval has passed and :meth:`save` always writes (so a final
    save at the step of the last scheduled one still records the final evaluation), and
    failures are turned into the errors above.
    """

    def __init__(self, components: Mapping[str, Any], directory: Path, *, every: int, keep_last: int) -> None:
        super().__init__(make_checkpoint(components), directory=directory, interval=every, keep_last=keep_last)
        self.directory = Path(directory)
        self.components = dict(components)  # what a save writes, to size it beforehand

    def latest(self) -> Path | None:
        return self.rotation.latest() if self.directory.is_dir() else None

    def due(self, step: int) -> bool:
        """Whether ``checkpoint.every`` env steps have passed since the last save (or resume)."""
        return step - self._last_step >= self.interval

    def save(self, step: int) -> Path:  # always writes: RunCheckpointer's force= has no use here
        """Write a checkpoint at ``step`` now."""
        previous = self.latest()
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            reserve_space(self.directory, sum(tensor_bytes(c) for c in self.components.values()) + SMALL_FILES)
            path = self.rotation.save(
                self.checkpoint, step=step, components=set(self.checkpoint.components), metadata={"step": step}
            )
        except (OSError, RuntimeError) as err:
            # torch reports a memory-mapped file it cannot grow as a RuntimeError ("unable to resize file")
            if isinstance(err, RuntimeError) and "file" not in str(err).lower():
                raise
            reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0]
            kept = f"the previous checkpoint {previous} is intact" if previous else "no earlier checkpoint exists"
            raise CheckpointWriteError(f"cannot write a checkpoint in {self.directory}: {reason}; {kept}") from err
        self._last_step = step
        return path

    def restore_from(self, path: Path, *, map_location=None) -> None:
        """Load every component but ``config`` from a verified copy of ``path``, the RNG states
        last (as ``RunCheckpointer.restore`` does)."""
        self.resume_path = path
        try:
            with verified_copy(path) as (copy, manifest):
                saved = set(manifest["components"])
                names = {n for n in self.checkpoint.components if n not in ("config", "rng")}
                if names - saved:
                    raise CheckpointLoadError(f"{path} has no {', '.join(sorted(names - saved))} component")
                self.checkpoint.load(copy, components=names, map_location=map_location)
                if "rng" in self.checkpoint.components and "rng" in saved:
                    self.checkpoint.load(copy, components={"rng"})
        except (CheckpointError, OSError, ValueError, KeyError, TypeError, RuntimeError) as err:
            raise load_error(path, err) from None
        self._last_step = int(manifest["metadata"]["step"])


def load_error(path: Path, err: BaseException) -> CheckpointLoadError:
    """One clear error for a checkpoint that failed to load (TorchRL wraps adapter errors)."""
    cause = err.__cause__ if isinstance(err, CheckpointError) and err.__cause__ is not None else err
    if isinstance(cause, NOT_DAMAGE):
        return cause
    if isinstance(cause, UnsafeCheckpointError | CheckpointMismatchError):
        return type(cause)(str(cause))
    return CheckpointLoadError(damaged(path, cause))


def damaged(path: Path, err: BaseException) -> str:
    """The message for a checkpoint that fails to load, naming the others that could be tried."""
    others = [p for p in checkpoints_in(path.parent) if p != path]
    hint = f"; other checkpoints here: {', '.join(p.name for p in others)} (pass one as the path)" if others else ""
    reason = str(err).splitlines()[0] if str(err) else type(err).__name__
    if not isinstance(err, CheckpointLoadError):
        reason = f"{type(err).__name__}: {reason}"
    return f"checkpoint {path} is damaged or incomplete ({reason}){hint}"


def missing(path: Path) -> str:
    """The message for a checkpoint named that is not there: a path that never was one, or one a live
    run removed as it wrote newer ones (it keeps ``checkpoint.keep_last``)."""
    others = checkpoints_in(path.parent)
    if not others:
        return f"no checkpoint at {path} (give a run directory, its checkpoints/ folder or one checkpoint)"
    return (
        f"no checkpoint at {path}: {path.parent} holds {', '.join(p.name for p in others)} (a run keeps its "
        f"newest checkpoint.keep_last); name one of them, or the run's folder for its newest"
    )


# --------------------------------------------------------------------------- finding and reading


def checkpoints_in(directory: Path) -> list[Path]:
    """The complete checkpoints of a rotation folder, oldest first."""
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if _is_checkpoint_name(p)]
    return sorted(found, key=lambda p: int(p.name[len(PREFIX) :]))


def _warn(message: str) -> None:
    print(f"sacpipe: {message}", file=sys.stderr)


def find_checkpoint(path: str | Path, *, warn: Callable[[str], None] = _warn) -> Path:
    """A verified checkpoint: ``path`` itself, or the newest that verifies in a ``checkpoints/``
    folder or a run directory. A newer checkpoint that fails verification is reported by name,
    with the reason, through ``warn`` before an older one is taken (nothing is renamed here).

    Raises:
        CheckpointLoadError: if there is no checkpoint there, the one named is damaged, or none verifies.
    """
    candidate, one = _named(path)
    if one:
        try:
            verify_checkpoint(candidate)
        except NOT_DAMAGE:
            raise
        except CheckpointLoadError as err:
            if not candidate.exists():  # never there, or rotated away by the run that wrote it
                raise CheckpointLoadError(missing(candidate)) from None
            raise CheckpointLoadError(damaged(candidate, err)) from None
        return candidate
    found = checkpoints_in(candidate)
    if not found:
        raise CheckpointLoadError(
            f"no checkpoint at {path} (give a run directory, its checkpoints/ folder or one checkpoint)"
        )
    skipped = []
    for checkpoint in reversed(found):
        try:
            verify_checkpoint(checkpoint)
        except NOT_DAMAGE:
            raise  # an older checkpoint would meet the same
        except CheckpointLoadError as err:
            skipped.append(f"{checkpoint.name} is damaged ({str(err).splitlines()[0]})")
            continue
        if (foreign := another_runs(checkpoint, run_dir_of(checkpoint))) is not None:
            skipped.append(f"{foreign}, never loaded here")
            continue
        for line in skipped:
            warn(f"{line}; using the older {checkpoint.name}")
        return checkpoint
    raise CheckpointLoadError(f"no checkpoint in {candidate} is this run's and verifies: " + "; ".join(skipped))


def checkpoint_run_id(path: Path) -> str | None:
    """The id of the run a verified checkpoint was written by (None: an older sacpipe's)."""
    state = read_json_component(path, "run_state")
    value = state.get("run_id") if isinstance(state, dict) else None
    return value if isinstance(value, str) and value else None


def another_runs(checkpoint: Path, run_dir: Path) -> str | None:
    """Why ``checkpoint`` is not the run's in ``run_dir`` (a checkpoint of another run, copied in), or
    None where it is, or where either has no id to tell (a run of an older sacpipe)."""
    own, theirs = read_run_id(run_dir), checkpoint_run_id(checkpoint)
    if own is None or theirs is None or own == theirs:
        return None
    return f"{checkpoint.name} is a checkpoint of another run (run id {theirs}; {run_dir} is run {own})"


def _named(path: str | Path) -> tuple[Path, bool]:
    """What ``path`` names: ``(checkpoint, True)`` for one checkpoint, else ``(folder, False)``
    for the rotation folder of a ``checkpoints/`` folder or a run directory."""
    candidate = Path(path).expanduser()
    if (candidate / CHECKPOINT_DIR).is_dir():
        candidate = candidate / CHECKPOINT_DIR
    return candidate, (candidate / MANIFEST_FILE).exists() or _is_checkpoint_name(candidate)


def trust(path: str | Path, *, force: bool = False) -> list[tuple[Path, list[str] | CheckpointLoadError]]:
    """Sign with this user's key the checkpoints ``path`` names (:func:`~sacpipe.trust.trust_checkpoint`),
    under the run's lock when they are in a run folder. Returns, per checkpoint, the components
    signed or why it was refused.

    Raises:
        CheckpointLoadError: if there is no checkpoint there.
        RunDirError: if a run is using the folder.
    """
    candidate, one = _named(path)
    candidate = candidate.resolve()  # the run to lock is the real one, whatever links or ".." the path holds
    found = [candidate] if one else checkpoints_in(candidate)
    if not found:
        raise CheckpointLoadError(
            f"no checkpoint at {path} (give a run directory, its checkpoints/ folder or one checkpoint)"
        )
    folder = found[0].parent
    run_dir = folder.parent if folder.name == CHECKPOINT_DIR else None  # a bare checkpoint has no run to lock
    results: list[tuple[Path, list[str] | CheckpointLoadError]] = []
    with RunLock(run_dir) if run_dir is not None else nullcontext():
        if run_dir is not None:
            RunLock.claim(run_dir)
        for checkpoint in found:
            try:
                results.append((checkpoint, trust_checkpoint(checkpoint, force=force)))
            except CheckpointLoadError as err:
                results.append((checkpoint, err))
    return results


def main(argv: list[str] | None = None) -> int:
    """``python -m sacpipe.checkpoint trust PATH``: see :func:`trust`."""

    from sacpipe.cli import Parser
    from sacpipe.rundir import RunDirError

    parser = Parser(
        prog="python -m sacpipe.checkpoint",
        description="Sign checkpoints you trust with your key, so that resume= and sacpipe.evaluate load them: "
        "checkpoints written before sacpipe signed them, or on another machine. Everything but the "
        "signature is checked first (manifest, sizes, CRCs); a damaged checkpoint stays refused.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    trusting = commands.add_parser(
        "trust",
        help="sign the checkpoints of a run, its checkpoints/ folder, or one",
        description=f"Sign with your key ({key_path()}; {KEY_ENV}=FILE names another) every checkpoint PATH "
        "names, under the run's lock (a run in use is refused). This vouches for where the files came from: "
        "a tampered checkpoint you sign loads. Damage (a size, a CRC, a stray or missing file) is still refused.",
    )
    trusting.add_argument(
        "path", nargs="+", type=Path, help="a run directory, its checkpoints/ folder, or a checkpoint"
    )
    trusting.add_argument(
        "--force",
        action="store_true",
        help="also sign a checkpoint some of whose components verify with your key and others not",
    )
    args = parser.parse_args(argv)
    refused = False
    for path in args.path:
        try:
            results = trust(path, force=args.force)
        except (CheckpointLoadError, RunDirError, OSError) as err:
            system = isinstance(err, OSError) and err.strerror  # the others name the path themselves
            print(f"sacpipe: {path}: {err.strerror} ({err.filename})" if system else f"sacpipe: {err}", file=sys.stderr)
            refused = True
            continue
        for checkpoint, outcome in results:
            if isinstance(outcome, CheckpointLoadError):
                print(f"sacpipe: {checkpoint}: not signed, {str(outcome).splitlines()[0]}", file=sys.stderr)
                refused = True
            elif outcome:
                print(f"{checkpoint}: signed {', '.join(outcome)} with {key_path()}")
            else:
                print(f"{checkpoint}: already verifies with {key_path()}")
    return 2 if refused else 0


def _is_checkpoint_name(path: Path) -> bool:
    return path.name.startswith(PREFIX) and path.name[len(PREFIX) :].isdigit()


def read_json_component(path: Path, name: str) -> Any:
    """A JSON component (``config``, ``run_state``) of a verified checkpoint, read as JSON only."""
    try:
        with verified_copy(path, only={name}) as (copy, manifest):
            record = manifest["components"].get(name)
            if record is None:
                raise CheckpointLoadError(f"checkpoint {path} has no {name!r} (not a sacpipe checkpoint?)")
            if record["adapter"] != JSONCheckpointAdapter.adapter_id:
                raise CheckpointLoadError(f"checkpoint {path}: component {name!r} is not stored as JSON")
            return json.loads((copy / record["path"] / JSONCheckpointAdapter.state_filename).read_text())
    except CheckpointLoadError as err:
        raise CheckpointLoadError(damaged(path, err)) from None
    except (OSError, ValueError, CheckpointError) as err:
        raise CheckpointLoadError(damaged(path, err)) from None


def load_components(path: Path, components: Mapping[str, Any], *, map_location=None) -> None:
    """Load some components (e.g. the actor, for evaluation) safely, with clear errors."""
    checkpoint = make_checkpoint(components)
    try:
        with verified_copy(path, only=set(components)) as (copy, _):
            checkpoint.load(copy, components=set(components), map_location=map_location)
    except (CheckpointError, OSError, ValueError, KeyError, TypeError, RuntimeError) as err:
        raise load_error(path, err) from None


def read_tensors(checkpoint: Path) -> dict[str, TensorDict]:
    """Every tensor a checkpoint holds, by component name (state dicts and the replay buffer's
    rows), read without pickle: for inspecting a checkpoint or comparing two runs."""
    tensors = {}
    for component in sorted((checkpoint / "components").iterdir()):
        name = component.name.split("-", 1)[1]
        if (component / "state").is_dir():
            tensors[name] = tensordict.load(component / "state", allow_pickle=False)
        elif (component / "transitions").is_dir():
            tensors[name] = TensorDict.load_memmap(component / "transitions", allow_pickle=False)
    return tensors


def remove_stale(directory: Path, *, after_step: int | None = None) -> list[str]:
    """Clear what an interrupted save leaves (hidden staging, backup and tombstone folders), and
    set aside checkpoints newer than the one a run resumes from (``after_step``) as
    ``*.abandoned`` so that the rotation never takes them for the newest. Returns what it did."""
    done = []
    if not directory.is_dir():
        return done
    for entry in directory.iterdir():
        if entry.name.startswith(f".{PREFIX}"):
            shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(missing_ok=True)
            done.append(f"removed {entry.name}")
    if after_step is not None:
        for entry in checkpoints_in(directory):
            if checkpoint_step(entry) > after_step:
                entry.rename(entry.with_name(entry.name + ".abandoned"))
                done.append(f"set aside {entry.name} (newer than the checkpoint resumed from)")
    return done


if __name__ == "__main__":
    from sacpipe.cli import command
    from sacpipe.signals import exit_with

    def sign_main() -> int:
        try:
            return main()
        except KeyboardInterrupt:  # each record is replaced whole: what was signed stays signed
            exit_with(130)

    command(sign_main)
