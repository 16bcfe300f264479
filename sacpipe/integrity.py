"""Checkpoint integrity: every file recorded with its size and CRC-32, each record signed with this
user's key (HMAC-SHA256), and every load path reading a checkpoint only through
:func:`verify_checkpoint` / :func:`verified_copy`.

Reading a checkpoint verifies it whole first: read-only, no symbolic links, nothing read past a
file's recorded size, every file against its component's integrity record, every record against
its signature, so that a file edited with its CRC recomputed is refused too; the adapters then
load from a private copy of the checked bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import re
import stat
import tempfile
import zlib
from collections.abc import Iterator, Mapping
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from sacpipe.checkpoint_errors import (  # also re-exported: a checkpoint's errors, by kind
    CheckpointLoadError,
    CopyError,
    KeyFileError,
    NoKeyError,
    SignedElsewhereError,
)

PREFIX = "checkpoint-"  # checkpoints/checkpoint-<env steps>


def checkpoint_step(path: Path) -> int:
    """The env step a checkpoint folder's name records."""
    return int(path.name[len(PREFIX) :])


# --------------------------------------------------------------------------- signed records

INTEGRITY_FILE = "sacpipe_integrity.json"


SIGNATURE_KEY = "_signature"  # the integrity record's own entry: HMAC-SHA256 of the rest
KEY_ENV = "SACPIPE_KEY"  # a key file to sign and check with, instead of the default
TRUST_COMMAND = "python -m sacpipe.checkpoint trust PATH"  # signs a checkpoint its user vouches for


def trust_command(checkpoint: Path) -> str:
    """The command that signs ``checkpoint``'s run (or the checkpoint itself, outside a run)."""
    import shlex

    folder = Path(checkpoint).parent
    target = folder.parent if folder.name == "checkpoints" else Path(checkpoint)
    return TRUST_COMMAND.replace("PATH", shlex.quote(str(target)))


DEFAULT_KEY = "~/.config/sacpipe/checkpoint.key"  # made on first use; SACPIPE_KEY names another


def key_path() -> Path:
    """The file holding this user's checkpoint key: ``$SACPIPE_KEY`` (a relative one was made absolute
    where the command started, by :func:`absolute_key_env`), else :data:`DEFAULT_KEY`."""
    return Path(os.environ.get(KEY_ENV) or DEFAULT_KEY).expanduser()


def absolute_key_env() -> None:
    """A relative ``SACPIPE_KEY`` as the path it names from where the command started: a job's own
    folder (``hydra.job.chdir=true``, a sweep's worker) would otherwise find, or make, another key.
    ``sacpipe/__init__.py`` calls it as the package loads."""
    env = os.environ.get(KEY_ENV)
    if env and not os.path.isabs(os.path.expanduser(env)):
        os.environ[KEY_ENV] = os.path.abspath(env)


KEY_BYTES = 32  # what sacpipe makes: 32 random bytes


def _key_problem(path: Path, info: os.stat_result) -> str | None:
    """What makes the key file at ``path`` unfit to sign with, as ssh holds a private key, or None."""
    if os.environ.get(KEY_ENV):  # a file the user named: never advise removing it
        how = f"set {KEY_ENV} to a key file of your own (head -c {KEY_BYTES} /dev/urandom > FILE; chmod 600 FILE)"
    else:
        how = (
            f"remove {path} to make a new key (checkpoints it signed then need trust), or set {KEY_ENV}=<your key file>"
        )
    if stat.S_ISLNK(info.st_mode):
        return f"the checkpoint key {path} is a symbolic link, which sacpipe does not follow: {how}"
    if not stat.S_ISREG(info.st_mode):
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
        return f"the checkpoint key {path} is {kind}: {how}"
    if info.st_uid != os.geteuid():
        return f"the checkpoint key {path} belongs to uid {info.st_uid}, not to you (uid {os.geteuid()}): {how}"
    if info.st_size != KEY_BYTES:  # before the mode: chmod is no advice for a file that is no key
        return f"the checkpoint key {path} holds {info.st_size} bytes, a sacpipe key {KEY_BYTES} random ones: {how}"
    if info.st_mode & 0o077:
        mode = stat.S_IMODE(info.st_mode)
        return f"the checkpoint key {path} is open to others (mode {mode:04o}): chmod 600 {path}"
    return None


def _key(*, create: bool) -> bytes:
    """The checkpoint key (32 random bytes), made on first use with owner-only permissions.

    Raises:
        KeyFileError: naming the key file and how to fix it (:func:`_key_problem`); NoKeyError
            when there is none and ``create`` is false.
    """
    path = key_path()
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        if not create:
            raise NoKeyError(f"no checkpoint key here ({path})") from None
        if os.environ.get(KEY_ENV):  # a file the user named, not there (a typo?): never made in its place
            raise KeyFileError(
                f"{KEY_ENV}={os.environ[KEY_ENV]} names no file: give the path of your key file, or make one "
                f"there (head -c {KEY_BYTES} /dev/urandom > FILE; chmod 600 FILE), or unset {KEY_ENV} to use "
                f"{DEFAULT_KEY}"
            ) from None
        _make_key(path)
        return _key(create=False)
    except OSError as err:
        raise KeyFileError(f"cannot read the checkpoint key {path}: {err.strerror or err}") from None
    problem = _key_problem(path, info)
    if problem:
        raise KeyFileError(problem)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
        try:
            key = os.read(fd, KEY_BYTES + 1)
        finally:
            os.close(fd)
    except OSError as err:
        raise KeyFileError(f"cannot read the checkpoint key {path}: {err.strerror or err}") from None
    if len(key) != KEY_BYTES:  # changed under us
        raise KeyFileError(f"the checkpoint key {path} holds {len(key)} bytes, a sacpipe key {KEY_BYTES}")
    return key


def _make_key(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, os.urandom(KEY_BYTES))
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)  # appears whole, once: a run starting beside this one reads the same key
        except FileExistsError:
            pass
        finally:
            tmp.unlink()
    except OSError as err:
        raise KeyFileError(
            f"cannot make the checkpoint key {path}: {err.strerror or err}; set {KEY_ENV}=<a file of yours "
            f"(head -c {KEY_BYTES} /dev/urandom > FILE; chmod 600 FILE)>"
        ) from None


def check_key() -> None:
    """Make sure a run can sign its checkpoints before it trains (else its first save, by default
    after 50k env steps, would fail): the key is made if there is none, else checked."""
    _key(create=True)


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
REPLAY_BUFFER_ADAPTER = "sacpipe.replay_buffer"  # sacpipe.adapters.ReplayBufferAdapter
ADAPTER_IDS = frozenset({"torchrl.state_dict", "torchrl.json", REPLAY_BUFFER_ADAPTER})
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


def _verify_component(root_fd: int, path: Path, name: str, record: dict, sink: Path | None, key: bytes | None) -> bool:
    """Check one component's files against its integrity record (copying them to ``sink``), and
    the record against its signature unless ``key`` is None; returns whether the signature matches
    (True without a key)."""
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
        if key is not None and not isinstance(signature, str):
            raise _Refused(
                f"{folder / INTEGRITY_FILE} is not signed (edited, or written before sacpipe signed checkpoints; "
                f"if you trust it: {TRUST_COMMAND})"
            )
        # a signature that does not match is judged once every component is checked (verify_checkpoint)
        signed_here = key is None or hmac.compare_digest(signature, sign_record(integrity, name, key))
        listed = set(integrity) | {INTEGRITY_FILE}
        if present != listed:
            extra, missing = sorted(present - listed), sorted(listed - present)
            what = [f"{folder / e} is not in its integrity record" for e in extra[:3]]
            what += [f"{folder / m} is missing" for m in missing[:3]]
            raise _Refused("; ".join(what))
        if set(record["files"]) != listed:
            raise _Refused(f"{path / MANIFEST_FILE} lists other files for {name!r} than {folder} holds (edited?)")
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
            finally:
                os.close(fd)
        if sink is not None:
            record_copy = sink / record["path"] / INTEGRITY_FILE
            record_copy.write_text(json.dumps({**integrity, SIGNATURE_KEY: signature}))
        return signed_here
    finally:
        for fd in reversed(fds):
            os.close(fd)


def verify_checkpoint(
    path: Path, *, sink: Path | None = None, only: set[str] | None = None, signed: bool = True
) -> dict[str, Any]:
    """Check every file of every component of the checkpoint at ``path`` (see above); with
    ``sink``, write the checked bytes there as a private copy (of the components in ``only``, or
    all); ``signed=False`` checks everything but the signatures (for :func:`sacpipe.trust.trust_checkpoint`).
    Returns the manifest.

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
        try:
            key = _key(create=False) if signed else None
        except NoKeyError as err:
            raise NoKeyError(
                f"{err}, so {path} cannot be verified as signed by you: if you trust it, run "
                f"{trust_command(path)} (it makes a key and signs the checkpoints); "
                f"or {KEY_ENV}=<the key file that signed it>"
            ) from None
        foreign = []
        for name, record in sorted(components.items()):
            copy_to = sink if only is None or name in only else None
            if not _verify_component(root_fd, path, name, record, copy_to, key):
                foreign.append(name)
        if foreign and len(foreign) == len(components):  # every file intact, no record signed by this key
            raise SignedElsewhereError(
                f"{path} is signed with another key than {key_path()} (on another machine, or by another user; its "
                f"files are intact): if you trust it, run {trust_command(path)}; "
                f"or {KEY_ENV}=<the key file that signed it>"
            )
        if foreign:  # some records verify with this key and others not: edited after it was signed
            record = path / components[foreign[0]]["path"] / INTEGRITY_FILE
            raise _Refused(
                f"{record}: its signature does not match, while other components' do: a file of {foreign[0]!r} "
                "was edited and its record rewritten"
            )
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
    held = ExitStack()
    try:
        copy = Path(held.enter_context(tempfile.TemporaryDirectory(prefix="sacpipe-load-"))) / Path(path).name
        copy.mkdir()
        manifest = verify_checkpoint(path, sink=copy, only=only)
    except OSError as err:  # TMPDIR missing, unwritable, or too small for the copy
        held.close()
        raise CopyError(err, _size(Path(path))) from None
    except BaseException:
        held.close()
        raise
    with held:
        yield copy, manifest


def _size(path: Path) -> int:
    """Bytes of the regular files below ``path`` (links not followed)."""
    total = 0
    for root, _, files in os.walk(path):
        for name in files:
            info = os.lstat(os.path.join(root, name))
            total += info.st_size if stat.S_ISREG(info.st_mode) else 0
    return total
