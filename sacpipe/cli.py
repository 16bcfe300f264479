"""Command-line helpers shared by the entry points."""

from __future__ import annotations

import sys
from typing import NoReturn


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one clear line to stderr and exit (no traceback): status 2 for what the user asked
    (a bad value, a bad path), 1 for a run that failed (divergence, a checkpoint not written)."""
    print(f"sacpipe: {message}", file=sys.stderr)
    sys.exit(code)
