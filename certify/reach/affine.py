"""Affine arithmetic (Comba & Stolfi 1993; the zonotopes of closed-loop reachability tools) with
float rounding accounted for: the over-approximation that does not lose the dependency between a
state and its own image, which interval arithmetic loses at every step (P + step(P) widens by
the whole step's width there, every step).

A value is  x = c + Σ_j G_j ε_j + [-d, d]  for noise symbols ε_j ∈ [-1, 1] shared by every value
of one computation (so x - x is exactly 0), with d an independent error (rounding and what a
reduction folds in). Arrays of any shape S = (rows,) + E: c (S), G (S + (n,)), d (S). The rows are
independent computations (one set each: no operation mixes rows), so symbol j may mean a
different noise in each row and the rows share the symbol indices: a fresh symbol is allocated
per element of a row (prod(E) of them, `Symbols`), not per element of the array, and an order
reduction keeps each row's own most important symbols.

Nonlinear functions use the mean-value form: f(x) = f(c) + f'(c)(x - c) + r, |r| <= max|f'(X) - f'(c)|·rad(x)
with f'(X) an interval enclosure over the value's range (certify.reach.interval); r becomes a
fresh symbol. max/min: exact where the operands' ranges do not overlap, else the zonotope ReLU
relaxation of max(a - b, 0) (Singh et al. 2018). Every float operation's rounding is added to d
(2u relative per operation, u = 2^-53, rounded up).

Interface: Interval's operators and set-value protocol; the verifier's domain for it is
certify/reach/domains/affine_forms.py.
"""

from __future__ import annotations

import numpy as np

from .affine_functions import AffineFunctions
from .interval import Interval, Unbounded
from .symbol_columns import positions, prefix, spread, union
from .symbols import ETA, Symbols, U, per_row  # noqa: F401 (Symbols: re-exported, the callers' import)


def _value(c, G, d0, sym: Symbols, cols, after=None) -> Aff:
    """Aff(c, G, d0 + the rounding of computing (c, G) by a few float operations per entry
    [+ after]); the sum of |G| it needs is the value's own for its radius."""
    S = np.abs(G).sum(axis=-1)
    d = d0 + (4.0 * U * (np.abs(c) + S) + ETA)
    return Aff(c, G, d if after is None else d + after, sym, cols, S)


class Aff(AffineFunctions):
    __array_ufunc__ = None  # ndarray (op) Aff defers to Aff's reflected operators

    def __init__(self, c, G, d, sym: Symbols, cols=None, absum=None) -> None:
        """G[..., k] is the coefficient of symbol cols[k] (cols sorted; None: 0..m-1, the dense
        layout); absum: Σ_k |G[..., k]| if the caller has it (summed in any order)."""
        self.c, self.G, self.d, self.sym = np.asarray(c, np.float64), np.asarray(G, np.float64), np.asarray(d, np.float64), sym
        self.cols = prefix(self.G.shape[-1]) if cols is None else cols
        self._abs, self._rad = absum, None  # computed once: a value's arrays are never written after construction

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def from_interval(iv: Interval, sym: Symbols) -> Aff:
        """Each element of the box gets its own fresh symbol."""
        lo, hi = np.asarray(iv.lo, np.float64), np.asarray(iv.hi, np.float64)
        c = 0.5 * (lo + hi)
        r = np.maximum(hi - c, c - lo)
        r = r * (1 + 4 * U) + ETA
        per = per_row(c.shape)
        idx = sym.fresh(per)
        G = np.zeros(c.shape + (per,))
        G.reshape(c.size, per)[np.arange(c.size), np.arange(c.size) % per] = r.reshape(-1)
        return Aff(c, G, np.zeros(c.shape), sym, idx)

    @staticmethod
    def point(x, sym: Symbols) -> Aff:
        x = np.asarray(x, np.float64)
        return Aff(x, np.zeros(x.shape + (0,)), np.zeros(x.shape), sym)

    def _pad(self, n: int) -> np.ndarray:
        """G on the dense layout of n columns (symbols 0..n-1, n above every symbol the value has):
        G itself where it is that layout already (read-only), else a new array."""
        G, m = self.G, self.cols.size
        if m == 0 or self.cols[-1] == m - 1:  # the dense prefix 0..m-1
            if m >= n:
                return G
            out = np.zeros(G.shape[:-1] + (n,))
            out[..., :m] = G
            return out
        out = np.zeros(G.shape[:-1] + (n,))
        out[..., self.cols] = G
        return out

    def coefficients(self, idx: np.ndarray) -> np.ndarray:
        """The coefficients (S + (len(idx),)) of the symbols idx (0 for those the value lacks)."""
        pos, has = positions(self.cols, np.asarray(idx))
        return np.where(has, self.G[..., pos], 0.0) if self.cols.size else np.zeros(self.c.shape + (len(idx),))

    def _made(self, c, G, d0, after=None) -> Aff:
        """A value on this one's columns and Symbols (see _value)."""
        return _value(c, G, d0, self.sym, self.cols, after)

    def _absum(self) -> np.ndarray:
        if self._abs is None:
            self._abs = np.abs(self.G).sum(axis=-1)
        return self._abs

    def _aligned(self, o: Aff) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Both values' G on the union of their columns."""
        cols = union([self.cols, o.cols])
        return cols, spread(self.G, self.cols, cols), spread(o.G, o.cols, cols)

    def _lift(self, o) -> Aff:
        if isinstance(o, Aff):
            return o
        if isinstance(o, Interval):
            if np.array_equal(o.lo, o.hi):
                return Aff.point(o.lo, self.sym)
            return Aff.from_interval(o, self.sym)
        # a number takes this value's shape: a result that is the other operand whole (a
        # maximum or minimum wholly on one side of a bound) must keep the rows' shape
        return Aff.point(np.broadcast_to(np.asarray(o, np.float64), np.broadcast_shapes(np.shape(o), self.c.shape)),
                         self.sym)  # fmt: skip

    # -- views ----------------------------------------------------------------------------------
    @property
    def rad(self) -> np.ndarray:
        """A bound on |x - c| (read-only: it is cached)."""
        if self._rad is None:
            n = self.G.shape[-1]  # the terms summed (in any order: (n - 1)u covers it)
            self._rad = (self._absum() + self.d) * (1 + (n + 4) * U) + ETA
        return self._rad

    @property
    def lo(self) -> np.ndarray:
        r = self.rad
        return np.nextafter(self.c - r, -np.inf)

    @property
    def hi(self) -> np.ndarray:
        r = self.rad
        return np.nextafter(self.c + r, np.inf)

    @property
    def mid(self) -> np.ndarray:
        return self.c

    @property
    def width(self) -> np.ndarray:
        return self.hi - self.lo

    def interval(self) -> Interval:
        return Interval(self.lo, self.hi)

    def __getitem__(self, k) -> Aff:
        k = k if isinstance(k, tuple) else (k,)
        return Aff(self.c[k], self.G[k + (slice(None),)], self.d[k], self.sym, self.cols,
                   None if self._abs is None else self._abs[k])  # fmt: skip

    # -- linear operations ------------------------------------------------------------------------
    def __add__(self, o) -> Aff:
        o = self._lift(o)
        c = self.c + o.c
        if not o.cols.size or not self.cols.size:  # a constant operand adds no coefficient
            cols, G = (self.cols, self.G) if not o.cols.size else (o.cols, o.G)
            if G.shape[:-1] != c.shape:
                G = np.broadcast_to(G, c.shape + G.shape[-1:])
        else:
            cols, Ga, Gb = self._aligned(o)
            G = Ga + Gb
        return _value(c, G, self.d + o.d, self.sym, cols)

    __radd__ = __add__

    def __neg__(self) -> Aff:
        return Aff(-self.c, -self.G, self.d, self.sym, self.cols, self._abs)

    def __sub__(self, o) -> Aff:
        return self + (-self._lift(o))

    def __rsub__(self, o) -> Aff:
        return self._lift(o) + (-self)

    def scale(self, s) -> Aff:
        """x·s for a constant s (float or array broadcastable to the value's shape)."""
        s = np.asarray(s, np.float64)
        c = self.c * s
        G = self.G * s[..., None]
        return _value(c, G, self.d * np.abs(s), self.sym, self.cols)

    def __mul__(self, o) -> Aff:
        if not isinstance(o, Aff | Interval):
            return self.scale(o)
        if isinstance(o, Interval) and np.array_equal(o.lo, o.hi):
            return self.scale(o.lo)
        o = self._lift(o)
        cols, Ga, Gb = self._aligned(o)
        ra, rb = self.rad, o.rad  # bounds on |x - c| with their own summation's rounding
        c = self.c * o.c
        G = Ga * o.c[..., None] + Gb * self.c[..., None]
        d = np.abs(self.c) * o.d + np.abs(o.c) * self.d
        return _value(c, G, d, self.sym, cols)._with_fresh(ra * rb * (1 + 8 * U))

    __rmul__ = __mul__

    def _with_fresh(self, coef: np.ndarray) -> Aff:
        """self + coef·ε_new, one fresh symbol per element of a row."""
        coef = np.broadcast_to(np.asarray(coef, np.float64), self.c.shape)
        per = per_row(self.c.shape)
        idx = self.sym.fresh(per)
        if self.cols.size and self.cols[-1] >= idx[0]:  # a value from another computation's symbols
            raise ValueError("affine values of different Symbols mixed")
        m, size = self.cols.size, self.c.size
        G = np.zeros(self.c.shape + (m + per,))  # one copy: the old columns, then the fresh ones
        G[..., :m] = self.G
        G.reshape(size, m + per)[np.arange(size), m + np.arange(size) % per] = coef.reshape(-1)
        cols = np.concatenate([self.cols, idx])
        return Aff(self.c, G, self.d, self.sym, cols, self._absum() + np.abs(coef))

    def __truediv__(self, o) -> Aff:
        if isinstance(o, Aff | Interval):
            return self * self._lift(o).reciprocal()
        return self * Interval.point(o).reciprocal()

    def __rtruediv__(self, o) -> Aff:
        return self._lift(o) * self.reciprocal()

    @staticmethod
    def where(mask: np.ndarray, a: Aff, b: Aff) -> Aff:
        """a's elements where mask, b's elsewhere (both on one Symbols)."""
        cols, Ga, Gb = a._aligned(b)
        out = Aff(np.where(mask, a.c, b.c), np.where(mask[..., None], Ga, Gb), np.where(mask, a.d, b.d), b.sym, cols,
                  np.where(mask, a._absum(), b._absum()))  # fmt: skip
        out._rad = np.where(mask, a.rad, b.rad)  # each element's own bound holds for it (the same c, d and terms)
        return out



    def maximum(self, o) -> Aff:
        o = self._lift(o)
        lo_a, hi_a, lo_b, hi_b = self.lo, self.hi, o.lo, o.hi
        if np.all(lo_a >= hi_b):
            return self
        if np.all(hi_a <= lo_b):
            return o
        diff = self - o  # max(a, b) = b + relu(a - b)
        l, u = diff.lo, diff.hi
        pos, neg = l >= 0, u <= 0
        amb = ~pos & ~neg
        lam = np.where(pos, 1.0, np.where(neg, 0.0, u / np.where(amb, u - l, 1.0)))
        mu = np.where(amb, -lam * l * 0.5, 0.0)  # relu(x) ∈ λx + μ ± μ on [l, u]
        r = diff.scale(lam) + mu
        out = (o + r)._with_fresh(mu * (1 + 8 * U) + np.where(amb, 4 * U * (np.abs(u) + np.abs(l)), 0.0))
        # max(a, b) lies in [max(lo_a, lo_b), max(hi_a, hi_b)], which the relaxation can overshoot
        return out.intersect(np.maximum(lo_a, lo_b), np.maximum(hi_a, hi_b), wider=1.5)

    def intersect(self, lo, hi, wider: float = 0.0) -> Aff:
        """For a value known to lie in [lo, hi] (scalars or arrays): elements whose affine range
        leaves [lo, hi] are replaced by their range ∩ [lo, hi] on a fresh symbol (their
        dependency is given up); the others are kept as they are. Sound either way. With
        wider > 0 an element is replaced only when its affine range is more than `wider` times
        as wide as [lo, hi] (a dependency is worth more than a slightly narrower range: giving it
        up at every step is the wrapping effect again)."""
        L, H = self.lo, self.hi
        lo, hi = np.broadcast_to(lo, L.shape), np.broadcast_to(hi, L.shape)
        bad = (L < lo) | (H > hi)
        if wider > 0:
            bad &= (H - L) > wider * (hi - lo)
        if not np.any(bad):
            return self
        return self.replaced(bad, np.minimum(np.maximum(L, lo), hi), np.maximum(np.minimum(H, hi), lo))

    def replaced(self, mask: np.ndarray, lo, hi) -> Aff:
        """The value with its elements in mask replaced by [lo, hi] (a range known to hold them) on
        a fresh symbol each: their dependency is given up, the other elements keep theirs (an empty
        mask: the value itself, no symbols added)."""
        if not np.any(mask):
            return self
        lo, hi = np.broadcast_to(lo, self.c.shape), np.broadcast_to(hi, self.c.shape)
        c = np.where(mask, 0.5 * (lo + hi), self.c)
        r = np.where(mask, np.maximum(hi - c, c - lo) * (1 + 4 * U) + ETA, 0.0)
        G = np.where(mask[..., None], 0.0, self.G)
        d = np.where(mask, 0.0, self.d)
        return Aff(c, G, d, self.sym, self.cols)._with_fresh(r)

    def minimum(self, o) -> Aff:
        return -((-self).maximum(-self._lift(o)))

    def clip(self, lo, hi) -> Aff:
        return self.maximum(lo).minimum(hi)

    @staticmethod
    def stacked(parts: list[Aff], axis: int = -1) -> Aff:
        return stack(parts, axis)

    # -- the set-value protocol (certify.reach.interval.Interval has the same methods) ------------
    def widened(self, by) -> Aff:
        """The value with [-by, by] added to its independent error."""
        return Aff(self.c, self.G, self.d + by, self.sym, self.cols, self._abs)

    def angle_near(self, y: Aff, ref: np.ndarray) -> Aff:
        """atan2(y, self) within π of `ref`: ref' + atan(y'/x') with (x', y') the value rotated by
        -ref (a linear map, kept exact) and ref' the angle of the rotation's float (cos, sin)."""
        cr, sr = np.cos(ref), np.sin(ref)
        xr, yr = self.scale(cr) + y.scale(sr), y.scale(cr) - self.scale(sr)
        if np.any(bad := xr.lo <= 0):
            raise Unbounded("a heading interval is wider than π or a displacement is zero", bad)
        ang = (yr / xr).atan() + np.arctan2(sr, cr)
        return Aff(ang.c, ang.G, ang.d + 1e-15 + 4e-16 * np.abs(ang.c), ang.sym, ang.cols, ang._abs)

    @staticmethod
    def gathered(parts: list, B: int, nv: int) -> list[Aff]:
        """nv values of B rows (B, 3) from parts [(rows, (v_1, ..., v_nv))], each part order-reduced on its own
        Symbols (a row's symbols its own: rows of parts can share the columns of one new Symbols)."""
        sym = Symbols()
        sym.n = n = max(vals[0].sym.n for _, vals in parts)
        c, G, d = np.zeros((nv, B, 3)), np.zeros((nv, B, 3, n)), np.zeros((nv, B, 3))
        for rows, vals in parts:
            for j, v in enumerate(vals):
                c[j, rows], G[j, rows], d[j, rows] = v.c, v._pad(n), v.d
        return [Aff(c[j], G[j], d[j], sym) for j in range(nv)]

    def lift(self, box: Interval) -> Aff:
        """A box as an affine value on this computation's symbols (a fresh symbol per element)."""
        return Aff.from_interval(box, self.sym)

    def with_rows(self, rows: np.ndarray, part: Aff) -> Aff:
        """The value with its rows `rows` replaced by part's (both on one Symbols)."""
        cols = union([self.cols, part.cols])
        G = spread(self.G, self.cols, cols)
        c, G, d = self.c.copy(), (G.copy() if G is self.G else G), self.d.copy()
        c[rows], G[rows], d[rows] = part.c, spread(part.G, part.cols, cols), part.d
        return Aff(c, G, d, part.sym, cols)


def stack(parts: list[Aff], axis: int = -1) -> Aff:
    cols = union([p.cols for p in parts])
    G = np.stack([spread(p.G, p.cols, cols) for p in parts], axis=axis - 1 if axis < 0 else axis)
    return Aff(np.stack([p.c for p in parts], axis=axis), G, np.stack([p.d for p in parts], axis=axis), parts[0].sym, cols)
