"""Trusting a checkpoint: signing with this user's key one whose every file verifies but whose
integrity records are unsigned (an older sacpipe's) or signed with another key (another machine's),
for ``python -m sacpipe.checkpoint trust``."""

from __future__ import annotations

import hmac
import json
import os
import stat
import tempfile
from pathlib import Path

from sacpipe.checkpoint_errors import CheckpointLoadError
from sacpipe.integrity import INTEGRITY_FILE, PREFIX, SIGNATURE_KEY, _key, key_path, sign_record, verify_checkpoint


def trust_checkpoint(path: Path, *, force: bool = False) -> list[str]:
    """Sign, with this user's key, the components of a checkpoint that are unsigned or signed
    with another key (written before sacpipe signed checkpoints, or on another machine), after
    checking everything else: the manifest, every file's size and CRC, no stray or missing file.
    The user vouches for the files' origin; a damaged checkpoint is still refused. Each record is
    replaced atomically, keeping its file mode. Returns the names of the components signed
    (none: it already verified).

    A checkpoint some of whose components verify with this key and others not was edited after
    this key signed it (its CRCs recomputed), which is what signing is there to catch: refused
    unless ``force`` (for a trust that was interrupted between components).

    Raises:
        CheckpointLoadError: naming the first file that fails its checks, and why, or the
            components that no longer match this key's signature.
    """
    path = Path(path)
    manifest = verify_checkpoint(path, signed=False)
    key = _key(create=True)
    records, foreign = {}, []
    for name, record in sorted(manifest["components"].items()):
        record_path = path / record["path"] / INTEGRITY_FILE
        integrity = json.loads(record_path.read_text())
        signature = integrity.pop(SIGNATURE_KEY, None)
        expected = sign_record(integrity, name, key)
        if isinstance(signature, str) and hmac.compare_digest(signature, expected):
            continue
        if isinstance(signature, str):
            foreign.append(name)
        records[name] = (record_path, integrity, expected)
    if foreign and len(records) < len(manifest["components"]) and not force:
        raise CheckpointLoadError(
            f"{path}: {', '.join(foreign)} no longer match(es) the signature of {key_path()}, which the "
            "other components still verify with: edited after it was written (not signed; --force signs "
            "anyway, e.g. after a trust was interrupted)"
        )
    for record_path, integrity, expected in records.values():
        # staged beside the checkpoint, not in it: a leftover file would fail the next verification
        fd, tmp = tempfile.mkstemp(prefix=f".{PREFIX}trust-", dir=path.parent)  # cleared by remove_stale
        try:
            os.fchmod(fd, stat.S_IMODE(os.stat(record_path).st_mode))
            with os.fdopen(fd, "w") as out:
                json.dump({**integrity, SIGNATURE_KEY: expected}, out)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, record_path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return list(records)  # not verified again: the files were just checked, only the records changed
