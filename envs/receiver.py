"""The GNSS receiver's own noise, the environment's (EnvConfig.receiver_sigma): i.i.d. N(0, σ²)
per coordinate on the perceived position, one draw per row and step, so that every condition of a
run (clean, each attack, a monitor's calibration) flies the same receiver. An attacker's budget
counts its own bias only; the receiver's noise lies outside it.

Each row has its own stream, seeded from the row's reset seed with a tag of its own (apart from the
env's scenario stream and from any attack's), so turning the noise on changes no scenario, and row
i of a vector env draws what a single env seeded s + i draws. Draws come in blocks per row at the
start of an episode, so a step needs no Python loop over rows.
"""

from __future__ import annotations

import numpy as np

RECEIVER_TAG = 0x2EC01  # separates the receiver's stream from the env's and from an attack's (0x5F00F)
NOISE_BLOCK = 512  # draws per row and block (a block covers a default episode)


def receiver_stream(seed: int | None) -> np.random.Generator:
    return np.random.default_rng() if seed is None else np.random.default_rng([int(seed), RECEIVER_TAG])


class ReceiverNoise:
    """The receiver noise of B rows: `current` (B, 3) is each row's draw at its current step.
    `seed` at a seeded reset, `restart(rows)` where an episode starts, `advance(rows)` after a step."""

    def __init__(self, num_rows: int, sigma: float) -> None:
        self.sigma = float(sigma)
        self.rngs = [receiver_stream(None) for _ in range(num_rows)] if self.sigma > 0 else []
        self.block = np.zeros((num_rows if self.sigma > 0 else 0, NOISE_BLOCK, 3))
        self.t = np.zeros(num_rows, dtype=np.int64)
        self.current = np.zeros((num_rows, 3))

    @property
    def on(self) -> bool:
        return self.sigma > 0

    def seed(self, seeds: list[int | None]) -> None:
        if self.on:
            self.rngs = [receiver_stream(s) for s in seeds]

    def restart(self, rows: np.ndarray) -> None:
        if not self.on:
            return
        for r in rows:  # once per episode and row, from that row's own stream
            self.block[r] = self.rngs[r].standard_normal((NOISE_BLOCK, 3))
        self.t[rows] = 0
        self.current[rows] = self.sigma * self.block[rows, 0]

    def advance(self, rows: np.ndarray) -> None:
        """The rows (a bool mask or indices) that took a step within their episode."""
        if not self.on:
            return
        self.t[rows] += 1
        for r in np.flatnonzero(self.t >= NOISE_BLOCK):  # longer than a block: the stream continues
            self.block[r] = self.rngs[r].standard_normal((NOISE_BLOCK, 3))
            self.t[r] = 0
        self.current = self.sigma * self.block[np.arange(len(self.t)), self.t]

    def copy_rows(self, pick: np.ndarray) -> ReceiverNoise:
        """The rows `pick` with their current draws but fresh streams (seeded 0) for every later
        step: a planner that copies the env sees today's noise, never the receiver's future."""
        out = ReceiverNoise(len(pick), self.sigma)
        if self.on:
            out.seed([0] * len(pick))
            out.restart(np.arange(len(pick)))
            out.current = self.current[pick].copy()
        return out
