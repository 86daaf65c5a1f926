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

from .interval import Interval, Unbounded
from .symbols import ETA, Symbols, U, _fresh, _rnd  # noqa: F401 (Symbols: re-exported, the callers' import)


class Aff:
    __array_ufunc__ = None  # ndarray (op) Aff defers to Aff's reflected operators

    def __init__(self, c, G, d, sym: Symbols) -> None:
        self.c, self.G, self.d, self.sym = np.asarray(c, np.float64), np.asarray(G, np.float64), np.asarray(d, np.float64), sym
        self._rad = None  # rad, computed once: a value's arrays are never written after construction

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def from_interval(iv: Interval, sym: Symbols) -> Aff:
        """Each element of the box gets its own fresh symbol."""
        lo, hi = np.asarray(iv.lo, np.float64), np.asarray(iv.hi, np.float64)
        c = 0.5 * (lo + hi)
        r = np.maximum(hi - c, c - lo)
        r = r * (1 + 4 * U) + ETA
        idx = _fresh(sym, c.shape)
        G = np.zeros(c.shape + (sym.n,))
        G.reshape(c.size, sym.n)[np.arange(c.size), idx] = r.reshape(-1)
        return Aff(c, G, np.zeros(c.shape), sym)

    @staticmethod
    def point(x, sym: Symbols) -> Aff:
        x = np.asarray(x, np.float64)
        return Aff(x, np.zeros(x.shape + (sym.n,)), np.zeros(x.shape), sym)

    def _pad(self, n: int) -> np.ndarray:
        """G on n columns (new ones zero): G itself where it has them (read-only), else a new array."""
        G = self.G
        if G.shape[-1] < n:
            out = np.zeros(G.shape[:-1] + (n,))
            out[..., : G.shape[-1]] = G
            return out
        return G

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
            n = self.G.shape[-1]
            self._rad = (np.abs(self.G).sum(axis=-1) + self.d) * (1 + (n + 4) * U) + ETA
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
        return Aff(self.c[k], self.G[k + (slice(None),)], self.d[k], self.sym)

    # -- linear operations ------------------------------------------------------------------------
    def __add__(self, o) -> Aff:
        o = self._lift(o)
        n = max(self.G.shape[-1], o.G.shape[-1])
        c = self.c + o.c
        G = self._pad(n) + o._pad(n)
        return Aff(c, G, self.d + o.d + _rnd(c, G), self.sym)

    __radd__ = __add__

    def __neg__(self) -> Aff:
        return Aff(-self.c, -self.G, self.d, self.sym)

    def __sub__(self, o) -> Aff:
        return self + (-self._lift(o))

    def __rsub__(self, o) -> Aff:
        return self._lift(o) + (-self)

    def scale(self, s) -> Aff:
        """x·s for a constant s (float or array broadcastable to the value's shape)."""
        s = np.asarray(s, np.float64)
        c = self.c * s
        G = self.G * s[..., None]
        return Aff(c, G, self.d * np.abs(s) + _rnd(c, G), self.sym)

    def __mul__(self, o) -> Aff:
        if not isinstance(o, Aff | Interval):
            return self.scale(o)
        if isinstance(o, Interval) and np.array_equal(o.lo, o.hi):
            return self.scale(o.lo)
        o = self._lift(o)
        n = max(self.G.shape[-1], o.G.shape[-1])
        Ga, Gb = self._pad(n), o._pad(n)
        ra, rb = np.abs(Ga).sum(-1) + self.d, np.abs(Gb).sum(-1) + o.d
        c = self.c * o.c
        G = Ga * o.c[..., None] + Gb * self.c[..., None]
        d = np.abs(self.c) * o.d + np.abs(o.c) * self.d
        out = Aff(c, G, d + _rnd(c, G), self.sym)
        return out._with_fresh(ra * rb * (1 + 8 * U))

    __rmul__ = __mul__

    def _with_fresh(self, coef: np.ndarray) -> Aff:
        """self + coef·ε_new, one fresh symbol per element of a row."""
        coef = np.broadcast_to(np.asarray(coef, np.float64), self.c.shape)
        idx = _fresh(self.sym, self.c.shape)
        n, m = self.sym.n, self.G.shape[-1]
        G = np.zeros(self.c.shape + (n,))  # one copy: the old columns, the fresh ones, zeros between
        G[..., :m] = self.G
        G.reshape(self.c.size, n)[np.arange(self.c.size), idx] = coef.reshape(-1)
        return Aff(self.c, G, self.d, self.sym)

    def __truediv__(self, o) -> Aff:
        if isinstance(o, Aff | Interval):
            return self * self._lift(o).reciprocal()
        return self * Interval.point(o).reciprocal()

    def __rtruediv__(self, o) -> Aff:
        return self._lift(o) * self.reciprocal()

    # -- nonlinear functions ----------------------------------------------------------------------
    def _unary(self, f, df_interval) -> Aff:
        """Mean-value linearisation at the centre: f(c) (as an interval, for libm's error),
        slope α = mid f'(c), remainder bound max|f'(X) - α|·rad as a fresh symbol."""
        X = self.interval()
        fc = f(Interval.point(self.c))
        dc = df_interval(Interval.point(self.c))
        alpha = dc.mid
        dX = df_interval(X)
        rem = np.maximum(np.abs(dX.hi - alpha), np.abs(dX.lo - alpha)) * self.rad
        c = fc.mid
        G = self.G * alpha[..., None]
        d = np.abs(alpha) * self.d + 0.5 * (fc.hi - fc.lo) + _rnd(c, G)
        return Aff(c, G, d, self.sym)._with_fresh(rem * (1 + 8 * U) + ETA)

    def _chebyshev(self, f, df, inv_df, convex: np.ndarray) -> Aff:
        """Min-range-optimal (Chebyshev) linearisation of a function that is convex (convex
        True) or concave on each element's range [l, u]: slope α = the secant's; g = f - α·x is
        then convex (concave), its extreme on the far side is at an endpoint, and on the near
        side at ξ = (f')^-1(α), bounded by the tangent at the float ξ (so a rounded ξ still
        gives a sound bound). Half the deviation is a fresh symbol: about 1/4 of the mean-value
        form's remainder for wide ranges. f, df: interval functions; inv_df: float (f')^-1."""
        lo, hi = self.lo, self.hi
        flat = hi - lo <= 1e-300 * np.maximum(1.0, np.abs(lo))
        span = np.where(flat, 1.0, hi - lo)
        fl, fu = f(Interval.point(lo)), f(Interval.point(hi))
        alpha = np.where(flat, df(Interval.point(self.c)).mid, (fu.mid - fl.mid) / span)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            xi = np.clip(np.nan_to_num(inv_df(alpha, lo, hi), nan=0.5 * (lo + hi)), lo, hi)
        a_iv = Interval.point(alpha)

        def g(x):
            return f(Interval.point(x)) - a_iv * Interval.point(x)

        gl, gu, gx = g(lo), g(hi), g(xi)
        slope = df(Interval.point(xi)) - a_iv
        tang = np.maximum(np.abs(slope.lo), np.abs(slope.hi)) * (hi - lo)
        ends_hi, ends_lo = np.maximum(gl.hi, gu.hi), np.minimum(gl.lo, gu.lo)
        g_lo = np.where(convex, gx.lo - tang, ends_lo)
        g_hi = np.where(convex, ends_hi, gx.hi + tang)
        g_lo, g_hi = np.minimum(g_lo, g_hi), np.maximum(g_lo, g_hi)
        c = alpha * self.c + 0.5 * (g_lo + g_hi)
        G = self.G * alpha[..., None]
        d = np.abs(alpha) * self.d + _rnd(c, G) + 4 * U * np.abs(g_hi - g_lo)
        return Aff(c, G, d, self.sym)._with_fresh(0.5 * (g_hi - g_lo) * (1 + 8 * U) + ETA)

    def sqr(self) -> Aff:
        r = self.rad
        c = self.c * self.c + 0.5 * r * r
        G = 2.0 * self.c[..., None] * self.G
        d = 2.0 * np.abs(self.c) * self.d + _rnd(c, G) + 4 * U * r * r
        out = Aff(c, G, d, self.sym)._with_fresh(0.5 * r * r * (1 + 8 * U))
        if np.any(out.lo < 0):  # x² >= 0, which the affine form loses when r > |c|/2
            out = out.intersect(0.0, np.inf)
        return out

    def _per_element(self, use_first: np.ndarray, first, second) -> Aff:
        """first(x) on the elements where use_first, second(x) on the others (each a sound form
        for its own elements; a mix of elements is sound, as in `narrower`). Decided element by
        element, so that a row's bound does not depend on the rows beside it. Each form runs on
        a copy whose other elements are the point 1 (so that it cannot fail or overflow there),
        and not at all where no element takes it."""
        if np.all(use_first):
            return first(self)
        if not np.any(use_first):
            return second(self)
        a, b = first(self._point_at(~use_first)), second(self._point_at(use_first))
        n = self.sym.n
        return Aff(np.where(use_first, a.c, b.c), np.where(use_first[..., None], a._pad(n), b._pad(n)),
                   np.where(use_first, a.d, b.d), self.sym)  # fmt: skip

    def _point_at(self, mask: np.ndarray) -> Aff:
        """self with the elements in mask replaced by the point 1."""
        n = self.sym.n
        return Aff(np.where(mask, 1.0, self.c), np.where(mask[..., None], 0.0, self._pad(n)), np.where(mask, 0.0, self.d),
                   self.sym)  # fmt: skip

    def sqrt(self) -> Aff:
        return self._per_element(self.lo <= 0, lambda x: Aff.from_interval(x.interval().sqrt(), x.sym),
                                 lambda x: x._chebyshev(lambda v: v.sqrt(), lambda v: v.sqrt().reciprocal() * 0.5,
                                                        lambda a, lo, hi: 0.25 / (a * a),
                                                        np.zeros(x.c.shape, bool)))  # fmt: skip

    def exp(self) -> Aff:
        return self._per_element(self.hi > 700, lambda x: x._unary(lambda v: v.exp(), lambda v: v.exp()),
                                 lambda x: x._chebyshev(lambda v: v.exp(), lambda v: v.exp(),
                                                        lambda a, lo, hi: np.log(a), np.ones(x.c.shape, bool)))  # fmt: skip

    def log(self) -> Aff:
        if np.any(self.lo <= 0):
            raise Unbounded("log of a value that reaches 0")
        return self._chebyshev(lambda x: x.log(), lambda x: x.reciprocal(), lambda a, lo, hi: 1.0 / a,
                               np.zeros(self.c.shape, bool))  # fmt: skip

    def reciprocal(self) -> Aff:
        lo, hi = self.lo, self.hi
        if np.any((lo <= 0) & (hi >= 0)):
            raise Unbounded("reciprocal of a value that contains 0")
        return self._chebyshev(lambda x: x.reciprocal(), lambda x: -(x.sqr().reciprocal()),
                               lambda a, lo, hi: np.sign(lo) / np.sqrt(-a), lo > 0)  # convex for x > 0  # fmt: skip

    def atan(self) -> Aff:
        lo, hi = self.lo, self.hi
        out = self._per_element(  # an inflection inside: the mean-value form
            (lo < 0) & (hi > 0), lambda x: x._unary(lambda v: v.atan(), lambda v: (v.sqr() + 1.0).reciprocal()),
            lambda x: x._chebyshev(lambda v: v.atan(), lambda v: (v.sqr() + 1.0).reciprocal(),
                                   lambda a, lo, hi: np.sign(lo + hi) * np.sqrt(np.maximum(1.0 / a - 1.0, 0.0)),
                                   x.hi <= 0))  # convex for x < 0  # fmt: skip
        return self._within(out, self.interval().atan())

    def tanh(self) -> Aff:
        lo, hi = self.lo, self.hi
        out = self._per_element(
            (lo < 0) & (hi > 0), lambda x: x._unary(lambda v: v.tanh(), lambda v: 1.0 - v.tanh().sqr()),
            lambda x: x._chebyshev(lambda v: v.tanh(), lambda v: 1.0 - v.tanh().sqr(),
                                   lambda a, lo, hi: np.sign(lo + hi) * np.arctanh(np.sqrt(np.clip(1.0 - a, 0.0, 1.0 - 1e-16))),
                                   x.hi <= 0))  # convex for x < 0  # fmt: skip
        return self._within(out, self.interval().tanh())

    def sin(self) -> Aff:
        return self._within(self._unary(lambda x: x.sin(), lambda x: x.cos()), self.interval().sin())

    def cos(self) -> Aff:
        return self._within(self._unary(lambda x: x.cos(), lambda x: -x.sin()), self.interval().cos())

    @staticmethod
    def _within(out: Aff, exact: Interval) -> Aff:
        """A mean-value form whose range overshoots the function's own interval bound over the
        input's range (a bounded function of a wide input: atan within ±π/2, tanh, sin and cos
        within [-1, 1]) by more than 1.5x is replaced by that bound (as Aff.maximum does)."""
        return out.intersect(exact.lo, exact.hi, wider=1.5)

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
        nl, nh = np.minimum(np.maximum(L, lo), hi), np.maximum(np.minimum(H, hi), lo)
        c = np.where(bad, 0.5 * (nl + nh), self.c)
        r = np.where(bad, np.maximum(nh - c, c - nl) * (1 + 4 * U) + ETA, 0.0)
        G = np.where(bad[..., None], 0.0, self._pad(self.sym.n))
        d = np.where(bad, 0.0, self.d)
        return Aff(c, G, d, self.sym)._with_fresh(r)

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
        return Aff(self.c, self.G, self.d + by, self.sym)

    def angle_near(self, y: Aff, ref: np.ndarray) -> Aff:
        """atan2(y, self) within π of `ref`: ref' + atan(y'/x') with (x', y') the value rotated by
        -ref (a linear map, kept exact) and ref' the angle of the rotation's float (cos, sin)."""
        cr, sr = np.cos(ref), np.sin(ref)
        xr, yr = self.scale(cr) + y.scale(sr), y.scale(cr) - self.scale(sr)
        if np.any(xr.lo <= 0):
            raise Unbounded("a heading interval is wider than π or a displacement is zero")
        ang = (yr / xr).atan() + np.arctan2(sr, cr)
        return Aff(ang.c, ang.G, ang.d + 1e-15 + 4e-16 * np.abs(ang.c), ang.sym)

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
        n = part.sym.n
        c, G, d = self.c.copy(), self._pad(n).copy(), self.d.copy()
        c[rows], G[rows], d[rows] = part.c, part._pad(n), part.d
        return Aff(c, G, d, part.sym)


def stack(parts: list[Aff], axis: int = -1) -> Aff:
    sym = parts[0].sym
    n = max(p.G.shape[-1] for p in parts)
    return Aff(np.stack([p.c for p in parts], axis=axis), np.stack([p._pad(n) for p in parts], axis=axis - 1 if axis < 0 else axis),
               np.stack([p.d for p in parts], axis=axis), sym)  # fmt: skip
