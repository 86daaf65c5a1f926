"""Interval arithmetic on numpy arrays with outward rounding: the sound over-approximation of one
closed-loop step (certify.reach.step_interval).

An `Interval` holds elementwise bounds lo <= hi (float64 arrays of one shape). Every operation
returns bounds that contain the exact real result for every choice of points in its operands:
the four arithmetic operations and sqrt are correctly rounded in IEEE 754, so one ulp outward
covers them; exp, log, atan, tanh, sin and cos come from the C library, whose error is below one
ulp on glibc's x86_64 double implementations; they are widened by LIBM_ULPS ulps (an assumption
on the C library, stated in the README; tests check containment of sampled points). Dependency
between operands is not tracked (the classic wrapping effect): x - x is [lo - hi, hi - lo].

Costs: every operation is O(size) numpy work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LIBM_ULPS = 4


class Unbounded(ValueError):
    """A bound that this arithmetic cannot give on this set (1/x with 0 inside, log at 0, a
    piece of the step outside its handled cases); the message says which. The verifier then
    splits or reports "unknown", never a wrong bound. `rows`: where the raising test knows them,
    the rows (first axis of its operand) that fail it, else None; a hint for finding the rows
    to bound another way (certify.reach.step_interval), never needed for soundness."""

    def __init__(self, message: str, where=None) -> None:
        super().__init__(message)
        w = None if where is None else np.asarray(where, dtype=bool)
        self.rows = None if w is None or w.ndim == 0 else w.reshape(w.shape[0], -1).any(axis=1)

    def at(self, rows: np.ndarray, n: int) -> Unbounded:
        """This error raised on the rows `rows` of an n-row batch, its rows mapped onto the batch."""
        out = Unbounded(str(self))
        if self.rows is not None and self.rows.shape == (len(rows),):
            out.rows = np.zeros(n, dtype=bool)
            out.rows[rows] = self.rows
        return out


def round_down(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, -np.inf)
    return x


def round_up(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, np.inf)
    return x


@dataclass(frozen=True)
class Interval:
    lo: np.ndarray
    hi: np.ndarray
    __array_ufunc__ = None  # ndarray (op) Interval defers to Interval's reflected operators

    @staticmethod
    def point(x) -> Interval:
        x = np.asarray(x, dtype=np.float64)
        return Interval(x, x)

    @staticmethod
    def stacked(parts: list[Interval], axis: int = -1) -> Interval:
        return Interval(np.stack([p.lo for p in parts], axis=axis), np.stack([p.hi for p in parts], axis=axis))

    @staticmethod
    def of(lo, hi) -> Interval:
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        lo, hi = np.broadcast_arrays(lo, hi)
        if np.any(~(lo <= hi)):
            raise ValueError("an interval needs lo <= hi (and no NaN)")
        return Interval(lo.copy(), hi.copy())

    # -- the set-value protocol: what the step's code asks of any representation (certify.reach.
    # affine has the same methods); on intervals each is the plain interval operation
    def interval(self) -> Interval:
        """The value's box: itself."""
        return self

    def scale(self, s) -> Interval:
        """x·s for a constant s (float or array)."""
        return self * s

    def widened(self, by) -> Interval:
        """The value with [-by, by] added (an error bound the operation did not carry)."""
        return Interval(self.lo - by, self.hi + by)

    def intersect(self, lo, hi, wider: float = 0.0) -> Interval:
        """For a value known to lie in [lo, hi]: its range ∩ [lo, hi] (`wider` is the affine
        form's trade-off between a dependency and a narrower range; an interval has none to keep)."""
        return Interval(np.maximum(self.lo, lo), np.minimum(self.hi, hi))

    def replaced(self, mask: np.ndarray, lo, hi) -> Interval:
        """The value with its elements in mask replaced by [lo, hi] (a range known to hold them)."""
        return Interval(np.where(mask, lo, self.lo), np.where(mask, hi, self.hi))

    def angle_near(self, y: Interval, ref: np.ndarray) -> Interval:
        """atan2(y, self) over boxes that miss the origin, as angles within π of `ref` (B,): the
        corners' angles (a box that misses the origin spans an arc shorter than π, with ends at
        corners), rounded outward."""
        x = self
        if np.any(bad := (x.lo <= 0) & (x.hi >= 0) & (y.lo <= 0) & (y.hi >= 0)):
            raise Unbounded("a horizontal displacement box contains zero", bad)
        corners = [(a, b) for a in (x.lo, x.hi) for b in (y.lo, y.hi)]
        ang = np.stack([np.arctan2(b, a) for a, b in corners])
        ang = ref + np.remainder(ang - ref + np.pi, 2.0 * np.pi) - np.pi
        lo, hi = ang.min(axis=0), ang.max(axis=0)
        if np.any(bad := hi - lo >= np.pi * (1 - 1e-9)):
            raise Unbounded("a heading interval is wider than π", bad)
        margin = 1e-15 + 4e-16 * np.abs(ang).max(axis=0)  # arctan2's and the unwrapping's rounding
        return Interval(round_down(lo - margin, LIBM_ULPS), round_up(hi + margin, LIBM_ULPS))

    @staticmethod
    def gathered(parts: list, B: int, nv: int) -> list[Interval]:
        """nv values of B rows (B, 3) from parts [(rows, (v_1, ..., v_nv))]; rows no part names are
        zero-width at 0."""
        lo, hi = np.zeros((nv, B, 3)), np.zeros((nv, B, 3))
        for rows, vals in parts:
            for j, v in enumerate(vals):
                lo[j, rows], hi[j, rows] = v.lo, v.hi
        return [Interval(lo[j], hi[j]) for j in range(nv)]

    def lift(self, box: Interval) -> Interval:
        """A box as a value of this representation (for an interval: the box)."""
        return box

    def with_rows(self, rows: np.ndarray, part: Interval) -> Interval:
        """The value with its rows `rows` replaced by part's."""
        lo, hi = self.lo.copy(), self.hi.copy()
        lo[rows], hi[rows] = part.lo, part.hi
        return Interval(lo, hi)

    @property
    def width(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    def __getitem__(self, k) -> Interval:
        return Interval(self.lo[k], self.hi[k])

    def contains(self, x, tol: float = 0.0) -> np.ndarray:
        x = np.asarray(x)
        return (self.lo - tol <= x) & (x <= self.hi + tol)

    # -- arithmetic ---------------------------------------------------------------------------
    def __add__(self, o) -> Interval:
        o = _as(o)
        return Interval(round_down(self.lo + o.lo), round_up(self.hi + o.hi))

    __radd__ = __add__

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __sub__(self, o) -> Interval:
        o = _as(o)
        return Interval(round_down(self.lo - o.hi), round_up(self.hi - o.lo))

    def __rsub__(self, o) -> Interval:
        return _as(o) - self

    def __mul__(self, o) -> Interval:
        o = _as(o)
        c = np.stack(np.broadcast_arrays(self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi))
        return Interval(round_down(c.min(axis=0)), round_up(c.max(axis=0)))

    __rmul__ = __mul__

    def reciprocal(self) -> Interval:
        """1/x for intervals that do not contain 0 (ValueError otherwise)."""
        if np.any(bad := (self.lo <= 0) & (self.hi >= 0)):
            raise Unbounded("reciprocal of an interval that contains 0", bad)
        return Interval(round_down(1.0 / self.hi), round_up(1.0 / self.lo))

    def __truediv__(self, o) -> Interval:
        return self * _as(o).reciprocal()

    def __rtruediv__(self, o) -> Interval:
        return _as(o) * self.reciprocal()

    def sqr(self) -> Interval:
        """x², exact range (0 when the interval straddles 0)."""
        a, b = self.lo * self.lo, self.hi * self.hi
        lo = np.where((self.lo <= 0) & (self.hi >= 0), 0.0, round_down(np.minimum(a, b)))
        return Interval(np.maximum(lo, 0.0), round_up(np.maximum(a, b)))

    def sqrt(self) -> Interval:
        lo = np.maximum(self.lo, 0.0)
        if np.any(bad := self.hi < 0):
            raise Unbounded("sqrt of a negative interval", bad)
        return Interval(np.maximum(round_down(np.sqrt(lo)), 0.0), round_up(np.sqrt(self.hi)))

    # -- monotone functions ---------------------------------------------------------------------
    def exp(self) -> Interval:
        with np.errstate(over="ignore", under="ignore"):
            return Interval(np.maximum(round_down(np.exp(self.lo), LIBM_ULPS), 0.0), round_up(np.exp(self.hi), LIBM_ULPS))

    def log(self) -> Interval:
        if np.any(bad := self.lo <= 0):
            raise Unbounded("log of an interval that reaches 0", bad)
        return Interval(round_down(np.log(self.lo), LIBM_ULPS), round_up(np.log(self.hi), LIBM_ULPS))

    def atan(self) -> Interval:
        return Interval(np.maximum(round_down(np.arctan(self.lo), LIBM_ULPS), -np.pi / 2 - 1e-15),
                        np.minimum(round_up(np.arctan(self.hi), LIBM_ULPS), np.pi / 2 + 1e-15))  # fmt: skip

    def tanh(self) -> Interval:
        return Interval(np.maximum(round_down(np.tanh(self.lo), LIBM_ULPS), -1.0),
                        np.minimum(round_up(np.tanh(self.hi), LIBM_ULPS), 1.0))  # fmt: skip

    def maximum(self, o) -> Interval:
        o = _as(o)
        return Interval(np.maximum(self.lo, o.lo), np.maximum(self.hi, o.hi))

    def minimum(self, o) -> Interval:
        o = _as(o)
        return Interval(np.minimum(self.lo, o.lo), np.minimum(self.hi, o.hi))

    def clip(self, lo, hi) -> Interval:
        """min(max(x, lo), hi) with interval (or scalar) lo, hi: monotone in all three."""
        return self.maximum(lo).minimum(hi)

    # -- periodic functions ---------------------------------------------------------------------
    def sin(self) -> Interval:
        c = (self - np.pi / 2).cos()  # float(π/2) is off by < 1e-16: an absolute margin covers it
        return Interval(np.maximum(c.lo - 2e-16, -1.0), np.minimum(c.hi + 2e-16, 1.0))

    def cos(self) -> Interval:
        """cos over each interval: the endpoint values, and ±1 where a multiple of π lies inside
        (intervals wider than 2π give [-1, 1])."""
        lo, hi = self.lo, self.hi
        a, b = np.cos(lo), np.cos(hi)
        out_lo = round_down(np.minimum(a, b), LIBM_ULPS)
        out_hi = round_up(np.maximum(a, b), LIBM_ULPS)
        # k·π inside [lo, hi]: cos = +1 for even k, -1 for odd k (with a margin on the test: the
        # check itself rounds, so include extrema a hair outside too)
        k_lo = np.ceil(lo / np.pi - 1e-12)
        k_hi = np.floor(hi / np.pi + 1e-12)
        wide = (hi - lo) >= 2 * np.pi
        has_max = wide | np.where(k_lo % 2 == 0, k_lo <= k_hi, k_lo + 1 <= k_hi)
        has_min = wide | np.where(k_lo % 2 == 1, k_lo <= k_hi, k_lo + 1 <= k_hi)
        out_hi = np.where(has_max, 1.0, np.minimum(out_hi, 1.0))
        out_lo = np.where(has_min, -1.0, np.maximum(out_lo, -1.0))
        return Interval(out_lo, out_hi)


def _as(x) -> Interval:
    return x if isinstance(x, Interval) else Interval.point(x)


def hull(a: Interval, b: Interval) -> Interval:
    return Interval(np.minimum(a.lo, b.lo), np.maximum(a.hi, b.hi))


def norm3(x: Interval) -> Interval:
    """Euclidean norm over the last axis (size 3) of boxes: exact range up to rounding (the
    squares' ranges are exact and the sum of independent coordinates' squares attains both
    extremes at box points)."""
    s = x[..., 0].sqr() + x[..., 1].sqr() + x[..., 2].sqr()
    return s.sqrt()


def stack(parts: list, axis: int = -1):
    """Stack values of one kind along a new axis: intervals here, affine values by their own
    `stacked` (certify.reach.affine), so this module needs nothing from that one."""
    return type(parts[0]).stacked(parts, axis)
