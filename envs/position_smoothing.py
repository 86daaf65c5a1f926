"""Randomised smoothing of the perceived position: one Gaussian offset per episode, on top of any
attack model (the defence that certify/smoothing/bounds.py certifies against constant GNSS biases),
or with `per_step=True` a fresh offset at reset and after every step (the defence against bias
sequences, adaptive ones included: Kumar et al. 2022's setting, the noise drawn anew for every
observation the policy acts on).

The offset η ~ N(0, σ² I_3) is drawn once per episode from the row's own stream, after the inner
attack's own draws at that reset, so the inner attack's numbers are those it would have without
smoothing. The perceived position is true + inner offset + η; in the faithful mode the flow field
runs on it too, so navigation and policy are smoothed together. Since the attack's constant bias
b and η add, the episode depends on η + b only (plus the env's own randomness).
"""

from __future__ import annotations

import numpy as np

NOISE_BLOCK = 512  # per-step draws per row and block (a block covers a default episode)


class PositionSmoothing:
    """Attack-model protocol (reset / step / offset / extra_info) wrapping `inner` (or nothing)."""

    def __init__(self, sigma: float, inner=None, per_step: bool = False, noise_seeds=None) -> None:
        """noise_seeds: None (the noise from each row's env stream, as above), or one integer per
        row: row r's noise from a stream of its own seeded noise_seeds[r] at every reset, so one
        episode (its env seed) can fly under many noise draws, and one draw under many attacks (a
        search scoring candidates on the same noise)."""
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"smoothing sigma must be finite and >= 0, got {sigma!r}")
        self.sigma = float(sigma)
        self.noise_seeds = None if noise_seeds is None else np.asarray(noise_seeds, dtype=np.int64)
        self._own: list[np.random.Generator | None] = []  # with noise_seeds: each row's stream
        self.inner = inner
        self.per_step = bool(per_step)
        self.name = f"smoothed({inner.name if inner is not None else 'clean'})"
        self.eta = np.zeros((0, 3))
        self._noise = _RowNoise()  # per_step: each row's own stream, drawn in blocks

    def reset(self, rows: np.ndarray, info: dict, rngs: list[np.random.Generator], num_rows: int) -> None:
        if self.inner is not None:
            self.inner.reset(rows, info, rngs, num_rows)
        if self.noise_seeds is not None:
            if len(self.noise_seeds) != num_rows:
                raise ValueError(f"PositionSmoothing holds {len(self.noise_seeds)} noise seeds for {num_rows} rows")
            if len(self._own) != num_rows:
                self._own = [None] * num_rows
            for r in rows:
                self._own[r] = np.random.default_rng([int(self.noise_seeds[r]), 0x5E0])
            rngs = self._own
        if self.eta.shape[0] != num_rows:
            self.eta = np.zeros((num_rows, 3))
        if self.per_step:
            self._noise.reset(rows, rngs, num_rows, True)
            self.eta[rows] = self.sigma * self._noise.block[rows, 0]
            self._noise.t[rows] = 1
            return
        for r in rows:
            self.eta[r] = self.sigma * rngs[r].standard_normal(3)

    def step(self, info: dict) -> None:
        if self.inner is not None:
            self.inner.step(info)
        if self.per_step:  # each row's next draw from its own stream: a row's noise does not depend on its batch
            self.eta = self.sigma * self._noise.draw()

    def offset(self) -> np.ndarray:
        return self.eta if self.inner is None else self.inner.offset() + self.eta

    def extra_info(self) -> dict:
        out = self.inner.extra_info() if self.inner is not None else {"attack_bias": np.zeros_like(self.eta)}
        out["smoothing_offset"] = self.eta.copy()
        return out


class _RowNoise:
    """Standard normal 3-vectors per row from each row's own stream (the wrapper's), drawn in blocks at reset."""

    def __init__(self) -> None:
        self.block = np.zeros((0, NOISE_BLOCK, 3))
        self.t = np.zeros(0, dtype=np.int64)
        self.rngs: list[np.random.Generator] = []

    @property
    def rows(self) -> int:
        return len(self.t)

    def reset(self, rows, rngs, num_rows: int, draw: bool) -> None:
        if len(self.t) != num_rows:
            self.block = np.zeros((num_rows, NOISE_BLOCK, 3))
            self.t = np.zeros(num_rows, dtype=np.int64)
        self.rngs = rngs
        self.t[rows] = 0
        if draw:
            for r in rows:
                self.block[r] = rngs[r].standard_normal((NOISE_BLOCK, 3))

    def draw(self) -> np.ndarray:
        for r in np.flatnonzero(self.t >= NOISE_BLOCK):  # longer than a block: the stream continues
            self.block[r] = self.rngs[r].standard_normal((NOISE_BLOCK, 3))
            self.t[r] = 0
        out = self.block[np.arange(len(self.t)), self.t]
        self.t += 1
        return out
