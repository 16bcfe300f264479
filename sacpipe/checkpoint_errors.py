"""What can go wrong reading a checkpoint, by kind: damaged or not sacpipe's (:class:`CheckpointLoadError`),
unsafe to load, not fitting the networks, and the matters of this machine that say nothing against a
checkpoint (its key, a key of another machine, no room for the verified copy: :data:`NOT_DAMAGE`)."""

from __future__ import annotations

import tempfile


class CheckpointLoadError(RuntimeError):
    """A checkpoint that cannot be read: missing, damaged, incomplete or not sacpipe's."""


class UnsafeCheckpointError(CheckpointLoadError):
    """A checkpoint whose payload would need unpickling (arbitrary code) to load."""


class CheckpointMismatchError(CheckpointLoadError):
    """A checkpoint whose tensors do not fit the networks built for this env and config."""


class KeyFileError(CheckpointLoadError):
    """The checkpoint key cannot be used (missing where it must exist, not a private regular file
    of this user's, of the wrong length, unreadable): a matter of this machine, not of a checkpoint."""


class NoKeyError(KeyFileError):
    """No key here: a checkpoint from elsewhere (or an older sacpipe's) cannot be verified as signed."""


class SignedElsewhereError(CheckpointLoadError):
    """Every component verifies but for its signature: written with another key (another machine
    or user), not damaged."""


class CopyError(CheckpointLoadError):
    """The verified private copy of a checkpoint could not be made (TMPDIR full, missing or
    read-only): a matter of this machine, not of the checkpoint."""

    def __init__(self, err: OSError, needed: int) -> None:
        super().__init__(
            f"cannot make the verified copy of the checkpoint in {tempfile.gettempdir()}: {err.strerror or err} "
            f"({needed / 1e6:.1f} MB needed); the checkpoint itself is not at fault: set TMPDIR to a folder "
            "with room, then run the command again"
        )


# Errors that say nothing against a checkpoint: a reader never calls it damaged for them, nor
# falls back to an older one (which would meet the same).
NOT_DAMAGE = (KeyFileError, SignedElsewhereError, CopyError)
