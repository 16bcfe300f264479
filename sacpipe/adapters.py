"""How each checkpoint component is stored: TorchRL's adapters, verified (an integrity record per
component), pickle-free and shape-checked, and a replay-buffer adapter of sacpipe's own.

Reading never runs code from the file. Tensors are stored as raw memory-mapped arrays with JSON
metadata (TensorDict's directory format), and loaded with ``allow_pickle=False``; a ``state.pt``
payload is read with ``torch.load(weights_only=True)``. A checkpoint that holds pickled objects
is refused with :class:`~sacpipe.integrity.UnsafeCheckpointError` before anything is unpickled.
TorchRL's own replay-buffer ``loads`` unpickles a prefetch queue when it finds one, so the buffer
has its own adapter here (:class:`ReplayBufferAdapter`: the filled rows as memory-mapped tensors,
the writer's cursor as JSON). Before a state is loaded into a module, its tensor shapes are
compared with the module's and a mismatch is reported by name.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tensordict
import torch
from tensordict import TensorDict
from torchrl.checkpoint import CheckpointAdapter, JSONCheckpointAdapter, StateDictCheckpointAdapter
from torchrl.checkpoint._checkpoint import _decode_state_dict_value  # the inverse of the adapter's encoder
from torchrl.data import TensorDictReplayBuffer

from sacpipe.checkpoint_errors import CheckpointLoadError, CheckpointMismatchError, UnsafeCheckpointError
from sacpipe.integrity import INTEGRITY_FILE, REPLAY_BUFFER_ADAPTER, SIGNATURE_KEY, _crc32, _key, sign_record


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

    adapter_id = REPLAY_BUFFER_ADAPTER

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
