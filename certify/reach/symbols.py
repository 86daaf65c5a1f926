"""The noise symbols of affine arithmetic (certify.reach.affine): one counter per computation,
and how many fresh symbols a row takes (one per element of the row); the unit roundoff and the
underflow floor."""

from __future__ import annotations

import numpy as np

U = 2.0**-53
ETA = 1e-290  # absolute floor of a rounding error (underflow)


class Symbols:
    """Allocates fresh noise symbols for one computation."""

    def __init__(self) -> None:
        self.n = 0

    def fresh(self, count: int) -> np.ndarray:
        idx = np.arange(self.n, self.n + count)
        self.n += count
        return idx


def per_row(shape: tuple) -> int:
    """The fresh symbols an array of `shape` takes: one per element of a row (the rows are
    independent computations, so every row uses the same indices)."""
    return int(np.prod(shape[1:])) if len(shape) > 1 else 1
