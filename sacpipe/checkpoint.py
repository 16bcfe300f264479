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
(:func:`verify_checkpoint`): read-only, no symbolic links, nothing read past a file's recorded
size, every file against its component's integrity record (size and CRC-32), every record against
its HMAC-SHA256 signature with this user's key (:func:`key_path`), so that a file edited with its
CRC recomputed is refused too; the adapters then load from a private copy of the checked bytes.

Reading never runs code from the file. Tensors are stored as raw memory-mapped arrays with JSON
metadata (TensorDict's directory format), and loaded with ``allow_pickle=False``; a ``state.pt``
payload is read with ``torch.load(weights_only=True)``. A checkpoint that holds pickled objects
is refused with :class:`UnsafeCheckpointError` before anything is unpickled. TorchRL's own
replay-buffer ``loads`` unpickles a prefetch queue when it finds one, so the buffer has its own
adapter here (:class:`ReplayBufferAdapter`: the filled rows as memory-mapped tensors, the
writer's cursor as JSON). Before a state is loaded into a module, its tensor shapes are compared
with the module's and a mismatch is reported by name (:class:`CheckpointMismatchError`).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import pickle
import re
import shutil
import stat
import sys
import tempfile
import zlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import tensordict
import torch
from tensordict import TensorDict
from torchrl.checkpoint import (
    Checkpoint,
    CheckpointAdapter,
    CheckpointError,
    JSONCheckpointAdapter,
    RunCheckpointer,
    StateDictCheckpointAdapter,
)
from torchrl.checkpoint._checkpoint import _decode_state_dict_value  # the inverse of the adapter's encoder
from torchrl.data import TensorDictReplayBuffer

from sacpipe.rundir import CHECKPOINT_DIR

PREFIX = "checkpoint-"


class CheckpointLoadError(RuntimeError):
    """A checkpoint that cannot be read: missing, damaged, incomplete or not sacpipe's."""


class UnsafeCheckpointError(CheckpointLoadError):
    """A checkpoint whose payload would need unpickling (arbitrary code) to load."""


class CheckpointMismatchError(CheckpointLoadError):
    """A checkpoint whose tensors do not fit the networks built for this env and config."""


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (unwritable directory, full disk); the previous one is intact."""


# --------------------------------------------------------------------------- shape checks


def _tensor_shapes(state: Any, prefix: str = "") -> dict[str, tuple[int, ...]]:
    """``name -> shape`` of every tensor in a (nested) state dict."""
    if isinstance(state, torch.Tensor):
        return {prefix: tuple(state.shape)}
    if isinstance(state, Mapping):
        items = state.items()
    elif isinstance(state, list | tuple):
        items = enumerate(state)
    else:
        return {}
    shapes = {}
    for key, value in items:
        shapes.update(_tensor_shapes(value, f"{prefix}.{key}" if prefix else str(key)))
    return shapes


def check_shapes(name: str, component: Any, state: Mapping) -> None:
    """Raise :class:`CheckpointMismatchError` when ``state``'s tensors do not fit ``component``'s.

    Only modules are compared (an optimizer's state follows its parameters, which the loss
    module's check has already covered).
    """
    if not isinstance(component, torch.nn.Module):
        return
    here, saved = _tensor_shapes(component.state_dict()), _tensor_shapes(state)
    wrong = [key for key in here if key in saved and here[key] != saved[key]]
    missing = sorted(set(here) - set(saved))
    if wrong or missing:
        details = [f"{key} is {list(saved[key])} in the checkpoint, {list(here[key])} here" for key in wrong[:3]]
        details += [f"{key} is not in the checkpoint" for key in missing[:3]]
        raise CheckpointMismatchError(
            f"the checkpoint's {name} does not fit the networks built for this env and config: "
            + "; ".join(details)
            + " (was it trained on another env, or with other network sizes?)"
        )


# --------------------------------------------------------------------------- adapters

INTEGRITY_FILE = "sacpipe_integrity.json"


SIGNATURE_KEY = "_signature"  # the integrity record's own entry: HMAC-SHA256 of the rest
KEY_ENV = "SACPIPE_KEY"  # a key file to sign and check with, instead of the default


def key_path() -> Path:
    """The file holding this user's checkpoint key: ``$SACPIPE_KEY``, else ``~/.config/sacpipe/checkpoint.key``."""
    env = os.environ.get(KEY_ENV)
    return Path(env).expanduser() if env else Path.home() / ".config" / "sacpipe" / "checkpoint.key"


def _key(*, create: bool) -> bytes:
    """The checkpoint key (32 random bytes), made on the first save with owner-only permissions."""
    path = key_path()
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        if not create:
            raise CheckpointLoadError(
                f"no checkpoint key at {path}, so no checkpoint can be verified here; a checkpoint written "
                f"on another machine loads with {KEY_ENV}=<that machine's key file>"
            ) from None
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        os.write(fd, os.urandom(32))
        os.close(fd)
        try:
            os.link(tmp, path)  # appears whole, once: a run starting beside this one reads the same key
        except FileExistsError:
            pass
        finally:
            tmp.unlink()
        return _key(create=False)
    try:
        return os.read(fd, 4096)
    finally:
        os.close(fd)


def sign_record(record: Mapping[str, Any], component: str, key: bytes) -> str:
    """HMAC-SHA256 of a component's name and file records, with this user's key: someone who can
    rewrite a checkpoint's files and recompute their CRCs cannot recompute this without the key."""
    files = {k: v for k, v in record.items() if k != SIGNATURE_KEY}
    message = json.dumps({"component": component, "files": files}, sort_keys=True).encode()
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def _crc32(path: Path) -> int:
    crc = 0
    with path.open("rb") as file:
        while chunk := file.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
    return crc


class Verified:
    """Adapter mixin: ``save`` records each file's size and CRC-32 in the component's folder
    (inside the staged checkpoint, so atomically with it). Every load path checks them, for every
    component, before anything is read (:func:`verify_copy`). CRC-32 of a full 1M-transition
    buffer (167 MB) costs ~0.05 s here."""

    def save(self, component, path: Path, *, args, kwargs):
        result = super().save(component, path, args=args, kwargs=kwargs)
        files = sorted(p for p in path.rglob("*") if p.is_file() and p.name != INTEGRITY_FILE)
        record = {p.relative_to(path).as_posix(): [p.stat().st_size, _crc32(p)] for p in files}
        record[SIGNATURE_KEY] = sign_record(record, path.name.split("-", 1)[-1], _key(create=True))
        (path / INTEGRITY_FILE).write_text(json.dumps(record))
        return result

    # Loading reads a private copy that verify_copy() made from checked bytes (see below).

class SafeJSONAdapter(Verified, JSONCheckpointAdapter):
    """TorchRL's JSON adapter, verified."""


class _PickleFreeStateDictAdapter(StateDictCheckpointAdapter):
    """TorchRL's state-dict adapter (same files, same ``adapter_id``), loading without pickle and
    checking tensor shapes before ``load_state_dict``."""

    def load(self, component, path, *, map_location, tensor_load_kwargs, args, kwargs):
        torch_file, directory = path / self.state_torch, path / self.state_directory
        if torch_file.exists():
            try:
                state = torch.load(torch_file, map_location=map_location, weights_only=True)
            except pickle.UnpicklingError as err:
                raise UnsafeCheckpointError(
                    f"{torch_file} holds pickled objects that weights-only loading refuses "
                    f"(loading them could run code): {str(err).splitlines()[0]}"
                ) from None
        elif directory.is_dir():
            try:
                tensors = tensordict.load(directory, allow_pickle=False)
            except RuntimeError as err:
                if "pickle" in str(err).lower():
                    raise UnsafeCheckpointError(
                        f"{directory} holds pickled data, which sacpipe never loads (it could run code)"
                    ) from None
                raise
            with (path / self.schema_filename).open(encoding="utf-8") as file:
                state = _decode_state_dict_value(json.load(file), tensors, map_location)
        else:
            raise FileNotFoundError(f"no state payload in {path} (only directory and weights-only torch files load)")
        check_shapes(path.name.split("-", 1)[-1], component, state)
        component.load_state_dict(state, *args, **kwargs)
        return None


class SafeStateDictAdapter(Verified, _PickleFreeStateDictAdapter):
    """State dicts: verified, pickle-free, shape-checked."""


class _ReplayBufferFiles(CheckpointAdapter):
    """A ``TensorDictReplayBuffer``'s contents and write position, without pickle.

    Saves the filled rows (in storage order) as memory-mapped tensors and the writer's cursor
    and write count through the writer's own ``dumps`` (JSON); restoring refills the storage in
    the same order and sets the cursor back, so sampling and overwriting continue exactly.
    Measured for a full 1M-transition HalfCheetah buffer in docs/BENCHMARKS.md.
    """

    adapter_id = "sacpipe.replay_buffer"

    def save(self, component: TensorDictReplayBuffer, path: Path, *, args, kwargs) -> None:
        path.mkdir(parents=True, exist_ok=True)
        storage = component._storage
        size = len(storage)
        if size:
            storage[:size].memmap(path / "transitions")
        component._writer.dumps(path / "writer")
        (path / "buffer.json").write_text(json.dumps({"len": size, "max_size": storage.max_size}))

    def load(self, component: TensorDictReplayBuffer, path: Path, *, map_location, tensor_load_kwargs, args, kwargs):
        meta = json.loads((path / "buffer.json").read_text())
        if meta["max_size"] != component._storage.max_size:
            raise CheckpointMismatchError(
                f"the checkpoint's replay buffer holds up to {meta['max_size']} transitions, "
                f"this run's {component._storage.max_size} (buffer.size)"
            )
        component.empty()
        if meta["len"]:
            try:
                rows = TensorDict.load_memmap(path / "transitions", allow_pickle=False)
            except RuntimeError as err:
                if "pickle" in str(err).lower():
                    raise UnsafeCheckpointError(f"{path} holds pickled data, which sacpipe never loads") from None
                raise
            if rows.shape[0] != meta["len"]:
                raise CheckpointLoadError(f"{path}: {rows.shape[0]} rows stored, {meta['len']} expected")
            component.extend(rows.to(component._storage.device))
            del rows
        component._writer.loads(path / "writer")
        return None


class ReplayBufferAdapter(Verified, _ReplayBufferFiles):
    """The replay buffer, verified."""


class StateHolder:
    """A checkpoint component backed by two callables (``get() -> state``, ``set(state)``), for
    state that lives in objects made after the checkpoint is (the collector) or in plain
    attributes (the loss window)."""

    def __init__(self, get, set_) -> None:
        self._get, self._set = get, set_

    def state_dict(self) -> dict:
        return self._get()

    def load_state_dict(self, state: dict) -> None:
        self._set(state)


# --------------------------------------------------------------------------- the run's checkpoints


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


class RunCheckpoints(RunCheckpointer):
    """TorchRL's ``RunCheckpointer`` (interval, rotation, RNG restored last) with sacpipe's rules:
    :meth:`due` says when the interval has passed and :meth:`save` always writes (so a final
    save at the step of the last scheduled one still records the final evaluation), and
    failures are turned into the errors above.
    """

    def __init__(self, components: Mapping[str, Any], directory: Path, *, every: int, keep_last: int) -> None:
        super().__init__(make_checkpoint(components), directory=directory, interval=every, keep_last=keep_last)
        self.directory = Path(directory)

    def latest(self) -> Path | None:
        return self.rotation.latest() if self.directory.is_dir() else None

    def due(self, step: int) -> bool:
        """Whether ``checkpoint.every`` env steps have passed since the last save (or resume)."""
        return step - self._last_step >= self.interval

    def save(self, step: int, *, force: bool = True) -> Path:
        """Write a checkpoint at ``step`` now (``force`` is kept for ``RunCheckpointer``'s signature)."""
        previous = self.latest()
        try:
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


# --------------------------------------------------------------------------- verified reading
#
# A checkpoint is read once, before anything of it is used: every file is opened read-only,
# without following a symbolic link (at any depth: each folder is opened relative to its parent
# with O_NOFOLLOW), read up to its recorded size and no further, and checked against its
# component's integrity record; the checked bytes go into a private copy, from which the adapters
# load. So nothing is ever opened for writing in the run folder (memory-mapped loading would open
# the tensor files read-write), nothing outside the checkpoint is reached, and the file that was
# checked is the file that is loaded. Files the records do not list, components the manifest does
# not describe as sacpipe writes them, and checkpoints without records are refused by name.

MANIFEST_FILE = "manifest.json"
MAX_JSON_BYTES = 64 << 20  # manifest and integrity records; a real one is a few KB
ADAPTER_IDS = frozenset({"torchrl.state_dict", "torchrl.json", _ReplayBufferFiles.adapter_id})
_COMPONENT_PATH = re.compile(r"components/\d{4}-(?P<name>[A-Za-z0-9_]+)")
_OPEN_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)


class _Refused(CheckpointLoadError):
    """A checkpoint file that fails verification (the message names it)."""


def _open_dir(parent_fd: int | None, name: str, shown: Path) -> int:
    try:
        fd = os.open(name, _OPEN_FLAGS | os.O_DIRECTORY, dir_fd=parent_fd)
    except OSError as err:
        if os.path.islink(shown):
            raise _Refused(f"{shown} is a symbolic link (checkpoints hold none)") from None
        raise _Refused(f"{shown} cannot be opened: {err.strerror}") from None
    return fd


def _open_file(dir_fd: int, name: str, shown: Path) -> tuple[int, int]:
    """``(fd, size)`` of a regular file ``name`` in ``dir_fd``, opened read-only, never through a link."""
    try:
        fd = os.open(name, _OPEN_FLAGS, dir_fd=dir_fd)
    except FileNotFoundError:
        raise _Refused(f"{shown} is missing") from None
    except OSError as err:
        if os.path.islink(shown):
            raise _Refused(f"{shown} is a symbolic link (checkpoints hold none)") from None
        raise _Refused(f"{shown} cannot be opened: {err.strerror}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise _Refused(f"{shown} is not a regular file")
    return fd, info.st_size


def _read_bounded(fd: int, limit: int, shown: Path) -> bytes:
    chunks, left = [], limit + 1
    while left > 0 and (chunk := os.read(fd, min(left, 1 << 22))):
        chunks.append(chunk)
        left -= len(chunk)
    data = b"".join(chunks)
    if len(data) > limit:
        raise _Refused(f"{shown} is larger than {limit} bytes")
    return data


def _read_json(dir_fd: int, name: str, shown: Path) -> Any:
    fd, _ = _open_file(dir_fd, name, shown)
    try:
        data = _read_bounded(fd, MAX_JSON_BYTES, shown)
    finally:
        os.close(fd)
    try:
        return json.loads(data)
    except (UnicodeDecodeError, ValueError):
        raise _Refused(f"{shown} is not valid JSON (truncated or edited)") from None


def _tree(dir_fd: int, shown: Path, prefix: str = "") -> Iterator[str]:
    """Every regular file below ``dir_fd`` (relative paths); refuses links and special files."""
    with os.scandir(dir_fd) as entries:
        for entry in sorted(entries, key=lambda e: e.name):
            rel = f"{prefix}{entry.name}"
            if entry.is_symlink():
                raise _Refused(f"{shown / rel} is a symbolic link (checkpoints hold none)")
            if entry.is_dir(follow_symlinks=False):
                sub = _open_dir(dir_fd, entry.name, shown / rel)
                try:
                    yield from _tree(sub, shown, rel + "/")
                finally:
                    os.close(sub)
            elif entry.is_file(follow_symlinks=False):
                yield rel
            else:
                raise _Refused(f"{shown / rel} is not a regular file")


def _check_manifest(path: Path, manifest: Any) -> dict[str, dict]:
    """The manifest's components, checked against what sacpipe writes."""
    shown = path / MANIFEST_FILE
    try:
        components = manifest["components"]
        step = manifest["metadata"]["step"]
        assert isinstance(components, dict) and components
        for name, record in components.items():
            match = _COMPONENT_PATH.fullmatch(record["path"])
            assert match and match["name"] == name, f"component {name!r} at {record['path']!r}"
            assert record["adapter"] in ADAPTER_IDS, f"adapter {record['adapter']!r} of {name!r}"
            assert isinstance(record["files"], list), f"files of {name!r}"
    except (AssertionError, KeyError, TypeError) as err:
        raise _Refused(f"{shown} does not describe a sacpipe checkpoint ({err or 'malformed'})") from None
    if PREFIX in path.name and path.name[len(PREFIX) :].isdigit() and step != checkpoint_step(path):
        raise _Refused(f"{shown} says step {step!r} for {path.name} (edited?)")
    return components


def _verify_component(root_fd: int, path: Path, name: str, record: dict, sink: Path | None, key: bytes) -> int:
    """Check one component's files against its integrity record (copying them to ``sink``); returns bytes read."""
    folder = path / record["path"]
    comp_fd, fds, shown = root_fd, [], path
    try:
        for part in record["path"].split("/"):
            shown = shown / part
            comp_fd = _open_dir(comp_fd, part, shown)
            fds.append(comp_fd)
        present = set(_tree(comp_fd, folder))
        if INTEGRITY_FILE not in present:
            raise _Refused(f"{folder / INTEGRITY_FILE} is missing (the component cannot be verified)")
        integrity = _read_json(comp_fd, INTEGRITY_FILE, folder / INTEGRITY_FILE)
        signature = integrity.pop(SIGNATURE_KEY, None) if isinstance(integrity, dict) else None
        if not isinstance(integrity, dict) or not all(
            isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) for x in v) for v in integrity.values()
        ):
            raise _Refused(f"{folder / INTEGRITY_FILE} is malformed")
        if not isinstance(signature, str):
            raise _Refused(
                f"{folder / INTEGRITY_FILE} is not signed (edited, or written before sacpipe signed checkpoints)"
            )
        if not hmac.compare_digest(signature, sign_record(integrity, name, key)):
            raise _Refused(
                f"{folder / INTEGRITY_FILE}: its signature does not match (a file of {name!r} was edited and its "
                f"record rewritten, or the checkpoint was written with another key than {key_path()}: "
                f"{KEY_ENV}=<key file> selects another)"
            )
        listed = set(integrity) | {INTEGRITY_FILE}
        if present != listed:
            extra, missing = sorted(present - listed), sorted(listed - present)
            what = [f"{folder / e} is not in its integrity record" for e in extra[:3]]
            what += [f"{folder / m} is missing" for m in missing[:3]]
            raise _Refused("; ".join(what))
        if set(record["files"]) != listed:
            raise _Refused(f"{path / MANIFEST_FILE} lists other files for {name!r} than {folder} holds (edited?)")
        total = 0
        for rel, (size, crc) in sorted(integrity.items()):
            *dirs, base = rel.split("/")
            dir_fd, opened = comp_fd, []
            try:
                for part in dirs:
                    dir_fd = _open_dir(dir_fd, part, folder / part)
                    opened.append(dir_fd)
                fd, actual = _open_file(dir_fd, base, folder / rel)
            finally:
                for fd_ in opened:
                    os.close(fd_)
            try:
                if actual != size:
                    raise _Refused(f"{folder / rel} is {actual} bytes, {size} were written (truncated or grown)")
                target = None
                if sink is not None:
                    target = sink / record["path"] / rel
                    target.parent.mkdir(parents=True, exist_ok=True)
                    out = target.open("wb")
                value, left = 0, size
                while left > 0 and (chunk := os.read(fd, min(left, 1 << 22))):
                    value = zlib.crc32(chunk, value)
                    left -= len(chunk)
                    if target is not None:
                        out.write(chunk)
                if target is not None:
                    out.close()
                if left or value != crc:
                    raise _Refused(f"{folder / rel} does not match its checksum (corrupted or edited)")
                total += size
            finally:
                os.close(fd)
        if sink is not None:
            record_copy = sink / record["path"] / INTEGRITY_FILE
            record_copy.write_text(json.dumps({**integrity, SIGNATURE_KEY: signature}))
        return total
    finally:
        for fd in reversed(fds):
            os.close(fd)


def verify_checkpoint(path: Path, *, sink: Path | None = None, only: set[str] | None = None) -> dict[str, Any]:
    """Check every file of every component of the checkpoint at ``path`` (see above); with
    ``sink``, write the checked bytes there as a private copy (of the components in ``only``, or
    all). Returns the manifest.

    Raises:
        CheckpointLoadError: naming the first file that fails, and why.
    """
    path = Path(path)
    try:
        root_fd = _open_dir(None, str(path), path)
    except _Refused:
        if not path.exists() and not path.is_symlink():
            raise CheckpointLoadError(f"no checkpoint at {path}") from None
        raise
    try:
        names = set(_tree_top(root_fd))
        if MANIFEST_FILE not in names:
            raise _Refused(f"{path / MANIFEST_FILE} is missing")
        manifest = _read_json(root_fd, MANIFEST_FILE, path / MANIFEST_FILE)
        components = _check_manifest(path, manifest)
        expected_top = {MANIFEST_FILE, "components"}
        if names - expected_top:
            raise _Refused(f"{path / sorted(names - expected_top)[0]} is not part of a sacpipe checkpoint")
        on_disk = set()
        comp_root = _open_dir(root_fd, "components", path / "components")
        try:
            with os.scandir(comp_root) as entries:
                on_disk = {f"components/{e.name}" for e in entries}
        finally:
            os.close(comp_root)
        described = {record["path"] for record in components.values()}
        if on_disk != described:
            odd = sorted(on_disk ^ described)[0]
            where = "is not in" if odd in on_disk else "is missing from"
            raise _Refused(f"{path / odd} {where} the manifest's components")
        if sink is not None:
            (sink / MANIFEST_FILE).write_text(json.dumps(manifest))
        key = _key(create=False)
        for name, record in sorted(components.items()):
            _verify_component(root_fd, path, name, record, sink if only is None or name in only else None, key)
        return manifest
    finally:
        os.close(root_fd)


def _tree_top(dir_fd: int) -> list[str]:
    with os.scandir(dir_fd) as entries:
        return [e.name for e in entries]


@contextmanager
def verified_copy(path: Path, only: set[str] | None = None) -> Iterator[tuple[Path, dict[str, Any]]]:
    """``(private copy, manifest)`` of a checkpoint whose every file was verified (the copy holds
    the components in ``only``, or all); the copy is removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="sacpipe-load-") as tmp:
        copy = Path(tmp) / Path(path).name
        copy.mkdir()
        manifest = verify_checkpoint(path, sink=copy, only=only)
        yield copy, manifest


# --------------------------------------------------------------------------- finding and reading


def checkpoints_in(directory: Path) -> list[Path]:
    """The complete checkpoints of a rotation folder, oldest first."""
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if _is_checkpoint_name(p)]
    return sorted(found, key=lambda p: int(p.name[len(PREFIX) :]))


def checkpoint_step(path: Path) -> int:
    return int(path.name[len(PREFIX) :])


def _warn(message: str) -> None:
    print(f"sacpipe: {message}", file=sys.stderr)


def find_checkpoint(path: str | Path, *, warn: Callable[[str], None] = _warn) -> Path:
    """A verified checkpoint: ``path`` itself, or the newest that verifies in a ``checkpoints/``
    folder or a run directory. A newer checkpoint that fails verification is reported by name,
    with the reason, through ``warn`` before an older one is taken (nothing is renamed here).

    Raises:
        CheckpointLoadError: if there is no checkpoint there, the one named is damaged, or none verifies.
    """
    candidate = Path(path).expanduser()
    if (candidate / CHECKPOINT_DIR).is_dir():
        candidate = candidate / CHECKPOINT_DIR
    if (candidate / MANIFEST_FILE).exists() or _is_checkpoint_name(candidate):
        try:
            verify_checkpoint(candidate)
        except CheckpointLoadError as err:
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
        except CheckpointLoadError as err:
            skipped.append(f"{checkpoint.name} is damaged ({str(err).splitlines()[0]})")
            continue
        for line in skipped:
            warn(f"{line}; using the older {checkpoint.name}")
        return checkpoint
    raise CheckpointLoadError(f"no checkpoint in {candidate} verifies: " + "; ".join(skipped))


def _is_checkpoint_name(path: Path) -> bool:
    return path.name.startswith(PREFIX) and path.name[len(PREFIX) :].isdigit()


def run_dir_of(path: str | Path) -> Path:
    """The run directory of ``RUN``, ``RUN/checkpoints`` or ``RUN/checkpoints/checkpoint-N``
    (by the names alone: the path need not exist)."""
    path = Path(path).expanduser()
    if path.parent.name == CHECKPOINT_DIR:
        return path.parent.parent
    return path.parent if path.name == CHECKPOINT_DIR else path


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
