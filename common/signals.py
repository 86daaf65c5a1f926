"""SIGTERM as an exception, so that staging folders are removed on `kill` as on Ctrl-C.

`terminate_on_sigterm()` is for the command-line edge only (library calls never install
handlers). The handler records the signal before raising: an exception raised inside a finalizer
is swallowed by Python, so `StagedOutput` also checks `requested()` before it commits anything.
"""

from __future__ import annotations

import contextlib
import signal


class Terminated(BaseException):
    """The process received SIGTERM."""


_requested = False


def requested() -> bool:
    return _requested


def _handler(signum, frame):
    global _requested
    _requested = True
    raise Terminated()


@contextlib.contextmanager
def terminate_on_sigterm():
    previous = signal.signal(signal.SIGTERM, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
