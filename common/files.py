"""Reading user-supplied files safely: regular files only, bounded size, one-line errors.

A FIFO would block `open()` forever and a device or a symlink to a huge file would exhaust memory,
so the file's type and size are checked with `stat` (which follows symlinks) before it is opened.
"""

from __future__ import annotations

import errno
import json
import os
import re
import stat
from pathlib import Path

import numpy as np

MiB = 1 << 20


class UnreadableFile(ValueError):
    """A path that is not a readable regular file of acceptable size (message: one line)."""


def check_regular_file(path: str | os.PathLike, what: str, max_bytes: int) -> int:
    """Return the size of `path` if it is a regular file of at most `max_bytes`, else raise."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise UnreadableFile(f"{what} not found: {p}") from None
    except OSError as e:
        raise UnreadableFile(f"cannot read {what} {p}: {e.strerror or e}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a directory" if stat.S_ISDIR(st.st_mode) else \
            "a device or socket"  # fmt: skip
        raise UnreadableFile(f"{what} {p} is {kind}, not a regular file")
    if st.st_size > max_bytes:
        raise UnreadableFile(f"{what} {p} is {st.st_size} bytes, more than the {max_bytes // MiB} MiB allowed")
    return st.st_size


def read_bytes_checked(path: str | os.PathLike, what: str, max_bytes: int) -> bytes:
    """The contents of a regular file of at most `max_bytes` (the bound is enforced on the read too,
    since the file may grow between stat and read)."""
    check_regular_file(path, what, max_bytes)
    try:
        # O_NONBLOCK: if the path was swapped for a FIFO after the check, open() still returns
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            st = os.fstat(f.fileno())
            if not stat.S_ISREG(st.st_mode):
                raise UnreadableFile(f"{what} {path} is not a regular file")
            # read(n) allocates n bytes up front: ask for the size the file has, not the limit
            data = f.read(min(st.st_size, max_bytes) + 1)
            while len(data) <= max_bytes and (more := f.read(min(1 << 24, max_bytes + 1 - len(data)))):
                data += more
    except OSError as e:
        raise UnreadableFile(f"cannot read {what} {path}: {e.strerror or e}") from None
    if len(data) > max_bytes:
        raise UnreadableFile(f"{what} {path} is more than the {max_bytes // MiB} MiB allowed")
    return data


def open_own_file(path: str | os.PathLike, flags: int = os.O_RDWR | os.O_CREAT, mode: int = 0o644) -> int:
    """A descriptor of a file certify creates or reopens in a user-named folder (a lock file): never
    through a symbolic link (O_NOFOLLOW: a planted link to /etc/X would make a root run create or
    truncate /etc/X), and only a regular file (a FIFO or device is refused without blocking)."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0), mode)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise UnreadableFile(f"{path} is a symbolic link; certify does not write through links") from None
        if e.errno == errno.ENXIO:  # a FIFO with no reader, opened for writing
            raise UnreadableFile(f"{path} is a FIFO, not a regular file") from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise UnreadableFile(f"{path} is not a regular file")
    return fd


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)


def json_depth(text: str) -> int:
    """Deepest nesting of [ and { in a JSON text (brackets inside strings do not count). O(len)."""
    stripped = _JSON_STRING.sub('""', text).encode("utf-8", "replace")
    b = np.frombuffer(stripped, dtype=np.uint8)
    if b.size == 0:
        return 0
    step = ((b == 0x5B) | (b == 0x7B)).astype(np.int64) - ((b == 0x5D) | (b == 0x7D)).astype(np.int64)
    return int(np.cumsum(step).max())


def loads_bounded(text: str, what: str, max_depth: int = 64):
    """json.loads, refusing text nested deeper than `max_depth` before parsing: the C decoder
    recurses per level, and where the recursion limit has been raised (some libraries do) a deep
    enough document overflows the C stack and kills the process instead of raising."""
    if json_depth(text) > max_depth:
        raise UnreadableFile(f"{what} is nested more than {max_depth} levels deep")
    return json.loads(text)
