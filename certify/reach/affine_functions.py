"""The nonlinear functions of affine values (certify.reach.affine.Aff inherits them): the
mean-value form f(x) = f(c) + f'(c)(x - c) + r, |r| <= max|f'(X) - f'(c)|·rad(x) with f'(X) an
interval enclosure over the value's range (certify.reach.interval), and, where f is convex or
concave on the range, the min-range (Chebyshev) form; the remainder becomes a fresh symbol."""

from __future__ import annotations

import numpy as np

from .interval import Interval, Unbounded
from .symbols import ETA, U


class AffineFunctions:
    """sqr, sqrt, exp, log, reciprocal, atan, tanh, sin, cos of an AffineFunctions (self), each sound for
    every value of its symbols."""

    def _unary(self, f, df_interval) -> AffineFunctions:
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
        d = np.abs(alpha) * self.d + 0.5 * (fc.hi - fc.lo)
        return self._made(c, G, d)._with_fresh(rem * (1 + 8 * U) + ETA)

    def _chebyshev(self, f, df, inv_df, convex: np.ndarray) -> AffineFunctions:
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
        out = self._made(c, G, np.abs(alpha) * self.d, after=4 * U * np.abs(g_hi - g_lo))
        return out._with_fresh(0.5 * (g_hi - g_lo) * (1 + 8 * U) + ETA)

    def sqr(self) -> AffineFunctions:
        r = self.rad
        c = self.c * self.c + 0.5 * r * r
        G = 2.0 * self.c[..., None] * self.G
        out = self._made(c, G, 2.0 * np.abs(self.c) * self.d, after=4 * U * r * r)
        out = out._with_fresh(0.5 * r * r * (1 + 8 * U))
        if np.any(out.lo < 0):  # x² >= 0, which the affine form loses when r > |c|/2
            out = out.intersect(0.0, np.inf)
        return out

    def _per_element(self, use_first: np.ndarray, first, second) -> AffineFunctions:
        """first(x) on the elements where use_first, second(x) on the others (each a sound form
        for its own elements; a mix of elements is sound, as in `narrower`). Decided element by
        element, so that a row's bound does not depend on the rows beside it. Each form runs on
        a copy whose other elements are the point 1 (so that it cannot fail or overflow there),
        and not at all where no element takes it."""
        if np.all(use_first):
            return first(self)
        if not np.any(use_first):
            return second(self)
        return type(self).where(use_first, first(self._point_at(~use_first)), second(self._point_at(use_first)))

    def _point_at(self, mask: np.ndarray) -> AffineFunctions:
        """self with the elements in mask replaced by the point 1."""
        return type(self)(np.where(mask, 1.0, self.c), np.where(mask[..., None], 0.0, self.G), np.where(mask, 0.0, self.d),
                   self.sym, self.cols)  # fmt: skip

    def sqrt(self) -> AffineFunctions:
        return self._per_element(self.lo <= 0, lambda x: type(x).from_interval(x.interval().sqrt(), x.sym),
                                 lambda x: x._chebyshev(lambda v: v.sqrt(), lambda v: v.sqrt().reciprocal() * 0.5,
                                                        lambda a, lo, hi: 0.25 / (a * a),
                                                        np.zeros(x.c.shape, bool)))  # fmt: skip

    def exp(self) -> AffineFunctions:
        return self._per_element(self.hi > 700, lambda x: x._unary(lambda v: v.exp(), lambda v: v.exp()),
                                 lambda x: x._chebyshev(lambda v: v.exp(), lambda v: v.exp(),
                                                        lambda a, lo, hi: np.log(a), np.ones(x.c.shape, bool)))  # fmt: skip

    def log(self) -> AffineFunctions:
        if np.any(bad := self.lo <= 0):
            raise Unbounded("log of a value that reaches 0", bad)
        return self._chebyshev(lambda x: x.log(), lambda x: x.reciprocal(), lambda a, lo, hi: 1.0 / a,
                               np.zeros(self.c.shape, bool))  # fmt: skip

    def reciprocal(self) -> AffineFunctions:
        lo, hi = self.lo, self.hi
        if np.any(bad := (lo <= 0) & (hi >= 0)):
            raise Unbounded("reciprocal of a value that contains 0", bad)
        return self._chebyshev(lambda x: x.reciprocal(), lambda x: -(x.sqr().reciprocal()),
                               lambda a, lo, hi: np.sign(lo) / np.sqrt(-a), lo > 0)  # convex for x > 0  # fmt: skip

    def atan(self) -> AffineFunctions:
        lo, hi = self.lo, self.hi
        out = self._per_element(  # an inflection inside: the mean-value form
            (lo < 0) & (hi > 0), lambda x: x._unary(lambda v: v.atan(), lambda v: (v.sqr() + 1.0).reciprocal()),
            lambda x: x._chebyshev(lambda v: v.atan(), lambda v: (v.sqr() + 1.0).reciprocal(),
                                   lambda a, lo, hi: np.sign(lo + hi) * np.sqrt(np.maximum(1.0 / a - 1.0, 0.0)),
                                   x.hi <= 0))  # convex for x < 0  # fmt: skip
        return self._within(out, self.interval().atan())

    def tanh(self) -> AffineFunctions:
        lo, hi = self.lo, self.hi
        out = self._per_element(
            (lo < 0) & (hi > 0), lambda x: x._unary(lambda v: v.tanh(), lambda v: 1.0 - v.tanh().sqr()),
            lambda x: x._chebyshev(lambda v: v.tanh(), lambda v: 1.0 - v.tanh().sqr(),
                                   lambda a, lo, hi: np.sign(lo + hi) * np.arctanh(np.sqrt(np.clip(1.0 - a, 0.0, 1.0 - 1e-16))),
                                   x.hi <= 0))  # convex for x < 0  # fmt: skip
        return self._within(out, self.interval().tanh())

    def sin(self) -> AffineFunctions:
        return self._within(self._unary(lambda x: x.sin(), lambda x: x.cos()), self.interval().sin())

    def cos(self) -> AffineFunctions:
        return self._within(self._unary(lambda x: x.cos(), lambda x: -x.sin()), self.interval().cos())

    @staticmethod
    def _within(out: AffineFunctions, exact: Interval) -> AffineFunctions:
        """A mean-value form whose range overshoots the function's own interval bound over the
        input's range (a bounded function of a wide input: atan within ±π/2, tanh, sin and cos
        within [-1, 1]) by more than 1.5x is replaced by that bound (as Aff.maximum does)."""
        return out.intersect(exact.lo, exact.hi, wider=1.5)
