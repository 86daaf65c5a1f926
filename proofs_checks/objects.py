"""Concrete objects the checks are stated on: 1-D empirical distributions and Lipschitz functions.

A `LipFn` is a function on the real line with a KNOWN Lipschitz constant (a sum of scaled,
shifted hinge, |·| and sine pieces: the constant is the sum of |slopes|, an upper bound that is
tight for a single piece). States live on the line, so W1 between state distributions is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LipFn:
    """f(x) = b + Σ_i a_i · g_i(x - c_i), g_i ∈ {abs, relu, sin}; Lipschitz constant <= Σ |a_i|."""

    pieces: tuple[tuple[str, float, float], ...]  # (kind, a, c)
    offset: float = 0.0

    def __call__(self, x):
        x = np.asarray(x, dtype=np.float64)
        out = np.full_like(x, self.offset)
        for kind, a, c in self.pieces:
            z = x - c
            out = out + a * (np.abs(z) if kind == "abs" else np.maximum(z, 0.0) if kind == "relu" else np.sin(z))
        return out

    @property
    def lipschitz(self) -> float:
        return float(sum(abs(a) for _, a, _ in self.pieces))

    def shifted(self, b: float) -> LipFn:
        return LipFn(self.pieces, self.offset + b)

    def __str__(self) -> str:
        terms = " + ".join(f"{a:g}·{k}(x - {c:g})" for k, a, c in self.pieces) or "0"
        return f"{self.offset:g} + {terms}"


def fmt_samples(x) -> str:
    x = np.asarray(x)
    return "[" + ", ".join(f"{v:g}" for v in x[:6]) + (", ..." if x.size > 6 else "") + "]"
