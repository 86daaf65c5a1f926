"""Atomic file writes: a temp file in the target's folder, fsync, then rename.

A crash mid-write leaves the previous file (or nothing), never half a file.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

# mkstemp's names: the prefix below, 8 characters of its alphabet, the suffix
_UMASK = os.umask(0o022)
os.umask(_UMASK)  # read once at import: the only way to learn the umask is to set it
_TMP_NAME = re.compile(r"^\.(.+)\.[a-z0-9_]{8}\.tmp$")


def temp_file_target(name: str) -> str | None:
    """The file whose atomic write left a temp file called `name`, or None if `name` is not one."""
    m = _TMP_NAME.match(name)
    return m.group(1) if m else None


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the mode open() would
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def clean_stale_tmp(directory: str | os.PathLike) -> list[Path]:
    """Delete temp files that a killed atomic write left in `directory` (only names of the form this
    module creates). Call it only while holding the folder's lock, so no live writer is hit."""
    removed = []
    d = Path(directory)
    if not d.is_dir():
        return removed
    for p in d.iterdir():
        if _TMP_NAME.match(p.name) and p.is_file() and not p.is_symlink():
            p.unlink()
            removed.append(p)
    return removed
