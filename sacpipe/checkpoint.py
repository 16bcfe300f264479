"""Checkpoints: what a run saves, how it is written, and how it is read back safely.

A checkpoint is TorchRL's (:mod:`torchrl.checkpoint`): a directory
``checkpoints/checkpoint-<env steps>/`` with a ``manifest.json`` and one folder per component.
:class:`~torchrl.checkpoint.Checkpoint` stages it in a hidden folder and renames it into place
only once every component is written, and :class:`~torchrl.checkpoint.CheckpointRotation` keeps
the ``keep_last`` newest, deleting older ones only after the new one is in place. So a process
killed at any moment (``kill -9`` included, mid-write included) leaves the previous complete
checkpoint where it was, and a half-written one is never taken for a checkpoint: it is a hidden
``.checkpoint-*.stage-*`` folder, which :func:`remove_stale` clears on resume.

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

import json
import pickle
import shutil
import zlib
from collections.abc import Mapping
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
    resolve_checkpoint_path,
)
from torchrl.checkpoint._checkpoint import _decode_state_dict_value  # the inverse of the adapter's encoder
from torchrl.data import TensorDictReplayBuffer

CHECKPOINT_DIR = "checkpoints"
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


def _crc32(path: Path) -> int:
    crc = 0
    with path.open("rb") as file:
        while chunk := file.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
    return crc


class Verified:
    """Adapter mixin: ``save`` records each file's size and CRC-32 in the component's folder
    (inside the staged checkpoint, so atomically with it); ``load`` checks them before reading
    anything. A memory-mapped tensor file cut short would otherwise load as silently wrong data.
    CRC-32 of a full 1M-transition buffer (167 MB) costs ~0.05 s here."""

    def save(self, component, path: Path, *, args, kwargs):
        result = super().save(component, path, args=args, kwargs=kwargs)
        files = sorted(p for p in path.rglob("*") if p.is_file() and p.name != INTEGRITY_FILE)
        record = {p.relative_to(path).as_posix(): [p.stat().st_size, _crc32(p)] for p in files}
        (path / INTEGRITY_FILE).write_text(json.dumps(record))
        return result

    def load(self, component, path: Path, **kwargs):
        record_file = path / INTEGRITY_FILE
        if record_file.exists():  # checkpoints written before sacpipe recorded it load unchecked
            for name, (size, crc) in json.loads(record_file.read_text()).items():
                file = path / name
                if not file.is_file():
                    raise CheckpointLoadError(f"{file} is missing")
                if file.stat().st_size != size:
                    raise CheckpointLoadError(f"{file} is {file.stat().st_size} bytes, {size} were written (truncated)")
                if _crc32(file) != crc:
                    raise CheckpointLoadError(f"{file} does not match its checksum (corrupted)")
        return super().load(component, path, **kwargs)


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
        """Load every component but ``config`` from ``path``, the RNG states last."""
        self.resume_path = path
        try:
            self.restore(map_location=map_location)
        except (CheckpointError, OSError, ValueError, KeyError, TypeError, RuntimeError) as err:
            raise load_error(path, err) from None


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


# --------------------------------------------------------------------------- finding and reading


def checkpoints_in(directory: Path) -> list[Path]:
    """The complete checkpoints of a rotation folder, oldest first."""
    if not directory.is_dir():
        return []
    found = [p for p in directory.iterdir() if p.name.startswith(PREFIX) and p.name[len(PREFIX) :].isdigit()]
    return sorted(found, key=lambda p: int(p.name[len(PREFIX) :]))


def checkpoint_step(path: Path) -> int:
    return int(path.name[len(PREFIX) :])


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint itself, a ``checkpoints/`` folder (its newest) or a run directory (its newest).

    Raises:
        CheckpointLoadError: if there is no checkpoint there.
    """
    candidate = Path(path).expanduser()
    if (candidate / CHECKPOINT_DIR).is_dir():
        candidate = candidate / CHECKPOINT_DIR
    try:
        return resolve_checkpoint_path(candidate)
    except FileNotFoundError:
        if candidate.is_dir() and (candidate / "manifest.json").exists():
            raise CheckpointLoadError(f"{candidate}: its manifest.json is damaged") from None
        raise CheckpointLoadError(
            f"no checkpoint at {path} (give a run directory, its checkpoints/ folder or one checkpoint)"
        ) from None


def run_dir_of(path: str | Path) -> Path:
    """The run directory of ``RUN``, ``RUN/checkpoints`` or ``RUN/checkpoints/checkpoint-N``
    (by the names alone: the path need not exist)."""
    path = Path(path).expanduser()
    if path.parent.name == CHECKPOINT_DIR:
        return path.parent.parent
    return path.parent if path.name == CHECKPOINT_DIR else path


def read_json_component(path: Path, name: str) -> Any:
    """A JSON component (``config``, ``run_state``) read as JSON only, whatever the manifest claims."""
    try:
        manifest = Checkpoint.manifest(path)
        record = manifest["components"][name]
        if record["adapter"] != JSONCheckpointAdapter.adapter_id:
            raise CheckpointLoadError(f"checkpoint {path}: component {name!r} is not stored as JSON")
        return json.loads((path / record["path"] / JSONCheckpointAdapter.state_filename).read_text())
    except CheckpointLoadError:
        raise
    except KeyError:
        raise CheckpointLoadError(f"checkpoint {path} has no {name!r} (not a sacpipe checkpoint?)") from None
    except (OSError, ValueError, CheckpointError) as err:
        raise CheckpointLoadError(damaged(path, err)) from None


def load_components(path: Path, components: Mapping[str, Any], *, map_location=None) -> None:
    """Load some components (e.g. the actor, for evaluation) safely, with clear errors."""
    checkpoint = make_checkpoint(components)
    try:
        checkpoint.load(path, components=set(components), map_location=map_location)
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
