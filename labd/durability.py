"""Making file-system changes durable: what a crash or a power cut cannot undo."""

from __future__ import annotations

import os
from pathlib import Path


def fsync_directory(directory: Path) -> None:
    """Sync `directory` itself, so that files created or renamed in it survive a crash: a file's
    own fsync makes its contents durable, but its name lives in the directory."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
