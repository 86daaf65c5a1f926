"""Exact W1 between a sliding window of samples and a fixed reference law, updated incrementally.

W1(F_w, F_r) = ∫ |F_w(z) - F_r(z)| dz, F_w the window's empirical CDF (mass 1/n per sample),
F_r the reference's (R atoms, mass 1/R each). When the window is full, one step inserts x and
removes the oldest sample y, which changes F_w by ±1/W only on [min(x, y), max(x, y)); the
update walks the merged breakpoints of that interval alone:
    ΔW1 = ∫_{min}^{max} (|d(z) ± 1/W| - |d(z)|) dz,  d = F_w - F_r before the step,
so its cost is O(log W + number of breakpoints between x and y) plus the O(W) memmove that keeps
the window sorted (compiled with numba: a few µs at W = 4096). Every `W` steps the value is
recomputed from scratch by a merge, so rounding cannot accumulate, and so is every step that
inserts or removes a sample beyond OUTLIER_FACTOR times the reference's scale. While the window is filling,
every sample changes the masses (1/n), and each step is a full O(n + R) merge.
"""

from __future__ import annotations

import numpy as np
from numba import njit

MAX_WINDOW = 10_000_000  # 160 MB of window state at most
MAX_REF_POINTS = 1_000_000
# a pushed or removed sample beyond this many times the reference's largest magnitude makes the
# step a full recompute (exact), not an increment (whose rounding grows with the sample's size)
OUTLIER_FACTOR = 1e3


@njit(cache=True)
def _full_w1(win, n, ref):
    R = ref.size
    i = 0
    j = 0
    total = 0.0
    fw = 0.0
    fr = 0.0
    prev = win[0] if win[0] < ref[0] else ref[0]
    while i < n or j < R:
        if j >= R or (i < n and win[i] <= ref[j]):
            z = win[i]
        else:
            z = ref[j]
        total += abs(fw - fr) * (z - prev)
        prev = z
        while i < n and win[i] == z:
            i += 1
        while j < R and ref[j] == z:
            j += 1
        fw = i / n
        fr = j / R
    return total


@njit(cache=True)
def _search_right(a, n, v):
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] <= v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _search_left(a, n, v):
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _piece_sum(win, length, refv, rank, lo, hi):
    """Σ over pieces lo..hi-1 of length·|win[rank] - ref| (no data-dependent branch)."""
    t = 0.0
    for p in range(lo, hi):
        t += length[p] * abs(win[rank[p]] - refv[p])
    return t


@njit(cache=True)
def _piece_change(win, length, refv, rank, lo, hi, shift):
    """Σ over pieces lo..hi-1 of length·(|win[rank + shift] - ref| - |win[rank] - ref|)."""
    t = 0.0
    for p in range(lo, hi):
        k = rank[p]
        r = refv[p]
        t += length[p] * (abs(win[k + shift] - r) - abs(win[k] - r))
    return t


@njit(cache=True)
def _piece_sum_at(v, length, refv, lo, hi):
    t = 0.0
    for p in range(lo, hi):
        t += length[p] * abs(v - refv[p])
    return t


@njit(cache=True)
def _delta(win, pieces_len, pieces_ref, pieces_rank, offsets, x, p, q):
    """ΔW1 for removing y (index p of the sorted full window) and inserting x (insertion index q
    in the window before the removal), in the quantile form W1 = Σ_pieces len·|Q_w - Q_r|: only
    the ranks between p and q change their sample, each to its neighbour's."""
    if q > p:  # ranks p..q-2 take their right neighbour's sample, rank q-1 takes x
        a, b = offsets[p], offsets[q - 1]
        d = _piece_change(win, pieces_len, pieces_ref, pieces_rank, a, b, 1)
        d += _piece_sum_at(x, pieces_len, pieces_ref, b, offsets[q])
        d -= _piece_sum(win, pieces_len, pieces_ref, pieces_rank, b, offsets[q])
    else:  # rank q takes x, ranks q+1..p take their left neighbour's sample
        a, b = offsets[q], offsets[q + 1]
        d = _piece_sum_at(x, pieces_len, pieces_ref, a, b)
        d -= _piece_sum(win, pieces_len, pieces_ref, pieces_rank, a, b)
        d += _piece_change(win, pieces_len, pieces_ref, pieces_rank, b, offsets[p + 1], -1)
    return d


@njit(cache=True)
def _push(win, fifo, state, ref, pl, pr, pk, offsets, values, out, recompute_every):
    """Push `values` one by one; out[k] = W1 after the k-th push (nan while n < min_samples).
    state = [n, head, steps_since_full_recompute, current_w1, min_samples, scale] (float64 array;
    scale = OUTLIER_FACTOR · the reference's largest magnitude);
    (pl, pr, pk, offsets): the quantile pieces of the full window (see `_quantile_pieces`)."""
    W = win.size
    for k in range(values.size):
        x = values[k]
        n = int(state[0])
        head = int(state[1])
        if n < W:
            pos = _search_right(win, n, x)
            for t in range(n, pos, -1):
                win[t] = win[t - 1]
            win[pos] = x
            fifo[(head + n) % W] = x
            n += 1
            state[0] = n
            state[3] = _full_w1(win, n, ref)
            state[2] = 0
        else:
            y = fifo[head]
            # remove y, then insert x, keeping win sorted
            p = _search_left(win, W, y)
            q = _search_right(win, W, x)
            w1 = state[3] + _delta(win, pl, pr, pk, offsets, x, p, q)
            if q > p:  # x lands right of y: shift the block (p, q) left
                for t in range(p, q - 1):
                    win[t] = win[t + 1]
                win[q - 1] = x
            else:  # x lands left of (or at) y: shift [q, p) right
                for t in range(p, q, -1):
                    win[t] = win[t - 1]
                win[q] = x
            fifo[head] = x
            state[1] = (head + 1) % W
            state[2] += 1
            # an increment with a sample far outside the reference's scale is a difference of
            # large numbers (a 1e9 outlier left an error of 1e-3 for up to W steps): recompute
            if state[2] >= recompute_every or abs(x) > state[5] or abs(y) > state[5]:
                w1 = _full_w1(win, W, ref)
                state[2] = 0
            state[3] = w1 if w1 > 0.0 else 0.0
        out[k] = state[3] if state[0] >= state[4] else np.nan


def _quantile_pieces(W: int, ref: np.ndarray):
    """The u-axis cut at every k/W and j/R: on each piece both quantile functions are constant.
    Returns lengths, the reference's value, the window rank, and each rank's first piece."""
    R = ref.size
    cuts = np.union1d(np.arange(W + 1) / W, np.arange(R + 1) / R)
    mids = 0.5 * (cuts[:-1] + cuts[1:])
    rank = np.minimum((mids * W).astype(np.int64), W - 1)
    refv = ref[np.minimum((mids * R).astype(np.int64), R - 1)]
    offsets = np.searchsorted(rank, np.arange(W + 1)).astype(np.int64)
    return np.diff(cuts), refv, rank, offsets


def count(name: str, v, hi: int) -> int:
    """An integer in 1..hi (not a bool, not a float), else ValueError naming it."""
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 1 <= v <= hi:
        raise ValueError(f"{name} must be an integer in 1..{hi}, got {v!r}")
    return int(v)


class SlidingW1:
    """W1(window of the last `window` samples, reference law), exact, updated per sample.

    `push(x)` / `push_many(xs)` return the value after each sample (nan while fewer than
    `min_samples` are in). The reference is used as given (sorted; atoms of equal mass)."""

    def __init__(self, reference: np.ndarray, window: int, min_samples: int = 1, recompute_every: int | None = None):
        ref = np.sort(np.asarray(reference, dtype=np.float64).reshape(-1))
        if ref.size == 0 or not np.all(np.isfinite(ref)):
            raise ValueError("the reference sample must be non-empty and finite")
        if ref.size > MAX_REF_POINTS:
            raise ValueError(f"the reference may hold at most {MAX_REF_POINTS} points, got {ref.size}")
        window = count("window", window, MAX_WINDOW)
        min_samples = count("min_samples", min_samples, window)
        self.reference = ref
        self.window, self.min_samples = int(window), int(min_samples)
        self.recompute_every = int(recompute_every or window)
        self._pieces = _quantile_pieces(self.window, ref)
        self.reset()

    def reset(self) -> None:
        self._win = np.zeros(self.window)
        self._fifo = np.zeros(self.window)
        scale = OUTLIER_FACTOR * max(float(np.max(np.abs(self.reference))), 1e-300)
        self._state = np.array([0.0, 0.0, 0.0, 0.0, float(self.min_samples), scale])

    @property
    def count(self) -> int:
        return int(self._state[0])

    def samples(self) -> np.ndarray:
        """The window's samples, sorted."""
        return self._win[: self.count].copy()

    def push_many(self, values) -> np.ndarray:
        v = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)):
            raise ValueError("samples must be finite")
        out = np.empty(v.size)
        _push(self._win, self._fifo, self._state, self.reference, *self._pieces, v, out, self.recompute_every)
        return out

    def push(self, x: float) -> float:
        return float(self.push_many(np.array([x]))[0])
