"""Torch, and numpy's BLAS and OpenMP pools, on one thread for a block of library work, the
caller's thread counts restored after.

Same numbers whatever the machine's core count (a matrix product's summation order depends on the
thread count), no global state left changed by a library call, and worker processes that do not
oversubscribe the cores: with numpy's OpenBLAS at one thread per core in each of two workers,
`certify verify --jobs 2` ran 1.20x faster than one process on this project's 2-core machine,
and 1.74x with this limit (bench/verify_jobs.py, 2026-12-15). The BLAS limit needs threadpoolctl (a dependency); without it only torch
is limited.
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
        with _blas_limited():
            yield
    finally:
        torch.set_num_threads(threads)


def _blas_limited():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)
