"""Torch on one thread for a block of library work, the caller's thread count restored after.

Same numbers whatever the machine's core count (a matrix product's summation order depends on the
thread count), and no global state left changed by a library call.
"""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def single_threaded():
    """`with single_threaded(): ...` or `@single_threaded()` on a function."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
